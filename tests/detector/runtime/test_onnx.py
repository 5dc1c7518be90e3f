"""detector.runtime.onnx: the exported networks under ONNX Runtime equal the PyTorch networks (1e-4) on the golden scans,
with the golden and the shipped weights, DR-SPAAM's template streamed over the 10 scans; int8 quantization; the
export command. Each test exports its own model once (exports take seconds; no fixture shared across xdist workers)."""
from __future__ import annotations


import numpy as np
import pytest

from detector.runtime import export
from detector.runtime.detector import Detector
from detector.runtime.export import export_onnx, quantize_int8
from detector.runtime.onnx import OnnxNetwork, describe, read_metadata
from detector.pretrained import pretrained_path
from detector.runtime.protocol import CheckedDetector
from testpaths import GOLDEN

ATOL = 1e-4

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def g():
    with np.load(GOLDEN / "golden_io.npz") as d:
        return {k: d[k] for k in d.files}


def assert_streams_agree(pt: Detector, ort: Detector, scans) -> None:
    """Both fed the same stream from a reset; every call's per-point outputs agree to 1e-4."""
    pt.reset()
    ort.reset()
    for k, scan in enumerate(scans):
        c1, r1 = pt.predict(scan)
        c2, r2 = ort.predict(scan)
        assert c2.shape == c1.shape and r2.shape == r1.shape
        np.testing.assert_allclose(c2, c1, atol=ATOL, rtol=0, err_msg=f"pred_cls of call {k}")
        np.testing.assert_allclose(r2, r1, atol=ATOL, rtol=0, err_msg=f"pred_reg of call {k}")


def test_golden_drow3_onnx_equals_pytorch_and_the_golden_outputs(g, tmp_path):
    src = GOLDEN / "golden_drow3_state.pt"
    path = export_onnx(src, tmp_path / "drow3.onnx", model="DROW3")
    phi = g["detector_scan_phi"]
    ort = Detector(path, beam_angles=phi)
    assert ort.backend == "onnxruntime" and ort.model_name == "DROW3" and isinstance(ort.net, OnnxNetwork)
    assert_streams_agree(Detector(src, model="DROW3", beam_angles=phi), ort, g["scans"])
    cls, reg = ort.net.run(g["cutouts_per_frame"][:, 9:10])
    np.testing.assert_allclose(cls, g["drow3_pred_cls"][:, 0], atol=ATOL)
    np.testing.assert_allclose(reg, g["drow3_pred_reg"], atol=ATOL)
    d = describe(path)
    assert [i[0] for i in d["inputs"]] == ["cutout"] and [o[0] for o in d["outputs"]] == ["pred_cls", "pred_reg"]
    assert d["metadata"]["crowdsim.quantization"] == "none"
    # a bench row (--ckpt NAME=file.onnx): the model from the metadata; the runner's precision is left aside
    from benchmarks.bench.methods import method_from_checkpoint

    m = method_from_checkpoint("x", path)
    assert m.model == "DROW3"
    row = m.build("bfloat16", "cpu", phi, 0.08)
    assert row.det.backend == "onnxruntime" and len(row(g["scans"][0])[0]) > 0

    # int8, calibrated on generated scans (a crowdsim-generate split of its own, never the suite)
    from crowdsim.generate import GenerateConfig, generate
    from detector.runtime.export import stream_scans

    generate(tmp_path / "calib", GenerateConfig(recordings=1, scans=12, scenarios=("crossing",), split=(0, 1, 0),
                                                annotate="drow", seed=4), progress=False)
    q = quantize_int8(path, tmp_path / "drow3_int8.onnx", stream_scans(tmp_path / "calib", "val", max_scans=12))
    import onnx

    ops = {n.op_type for n in onnx.load_model(str(q)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    assert read_metadata(q)["crowdsim.quantization"] == "int8"
    i8 = Detector(q, beam_angles=phi)
    c8, r8 = i8.predict(g["scans"][9])
    c32, r32 = ort.predict(g["scans"][9])
    assert np.abs(c8 - c32).max() < 0.1 and np.median(np.abs(r8 - r32)) < 0.05     # close, not equal
    assert not np.array_equal(c8, c32)


def test_golden_dr_spaam_onnx_streams_its_template(g, tmp_path):
    src = GOLDEN / "golden_dr_spaam_state.pt"
    path = export_onnx(src, tmp_path / "dr_spaam.onnx", model="DR-SPAAM")
    phi = g["detector_scan_phi"]
    ort = Detector(path, beam_angles=phi)
    assert ort.window_size == 17 and [i[0] for i in describe(path)["inputs"]] == ["cutout", "template",
                                                                                   "template_valid"]
    assert_streams_agree(Detector(src, model="DR-SPAAM", beam_angles=phi), ort, g["scans"])
    # the reference's own sequential outputs, template carried over all 10 frames
    ort.reset()
    for t in range(10):
        cls, reg = ort.net.run(g["cutouts_per_frame"][:, t:t + 1])
        np.testing.assert_allclose(cls, g["dr_spaam_w17_pred_cls"][t, :, 0], atol=ATOL, err_msg=f"frame {t}")
        np.testing.assert_allclose(reg, g["dr_spaam_w17_pred_reg"][t], atol=ATOL, err_msg=f"frame {t}")
    assert ort.net.template.shape == (450, 256, 14)
    # the README's loop with ONNX Runtime alone (numpy cutouts and grouping) gives the Detector's detections
    import onnxruntime

    from detector.nets.cutout import CutoutConfig, scans_to_cutout
    from detector.nets.postprocess import postprocess

    sess = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    template, valid = np.zeros((450, 256, 14), np.float32), np.array([False])
    ort.reset()
    for scan in g["scans"]:
        scan = np.minimum(scan, 29.99).astype(np.float32)
        cutout = scans_to_cutout(scan[None], phi, CutoutConfig())
        cls, reg, template = sess.run(None, {"cutout": cutout, "template": template, "template_valid": valid})
        valid[:] = True
        xy, score, _ = postprocess(scan, phi, cls, reg)
        ref_xy, ref_score, _ = ort(scan)
        np.testing.assert_allclose(score, ref_score, atol=ATOL)
        np.testing.assert_allclose(xy, ref_xy, atol=ATOL)
    # batched streams: one row at a time with each slot's template, so bit for bit the one-stream calls; runners
    # are told that it gains nothing (batched = False) and use those
    assert ort.batched is False and CheckedDetector(ort, "x", 450).batched is False
    alone, scans, want = Detector(path, beam_angles=phi), g["scans"], []
    for k in (0, 4):
        alone.reset()
        want.append([alone(s) for s in scans[k:k + 3]])
    ort.reset()
    for t in range(3):
        got = ort.detect_streams(scans[[t, 4 + t]], np.array([3, 1]), np.full(2, t == 0), np.array([t != 1, True]))
        assert got[0] is None if t == 1 else all(np.array_equal(a, b) for a, b in zip(got[0], want[0][t]))
        assert all(np.array_equal(a, b) for a, b in zip(got[1], want[1][t]))
    assert ort.net.template is None                   # the one-stream template, untouched
    # a reset starts over: the first frame again
    ort.reset()
    np.testing.assert_allclose(ort.net.run(g["cutouts_per_frame"][:, :1])[0], g["dr_spaam_w17_pred_cls"][0, :, 0],
                               atol=ATOL)
    with pytest.raises(ValueError, match="window_size = 11"):
        Detector(path, window_size=11)
    with pytest.raises(ValueError, match="precision"):
        Detector(path, precision="bfloat16")
    with pytest.raises(ValueError, match="not an .onnx file"):
        Detector(src, backend="onnxruntime")


@pytest.mark.parametrize("name", ["DROW3", "DROW", "DR-SPAAM"])
def test_shipped_model_onnx_equals_pytorch(name, g, tmp_path):
    """Through the export command, as a user runs it."""
    dst = tmp_path / f"{name}.onnx"
    assert export.main(["--onnx", str(pretrained_path(name)), str(dst)]) == 0
    ort = Detector(dst)
    pt = Detector(pretrained_path(name))
    assert (ort.model_name, ort.num_scans, ort.window_size) == (pt.model_name, pt.num_scans, pt.window_size)
    assert ort.name == pt.name == {"DROW": "DROW (T=5)"}.get(name, name)      # the run's name travels along
    assert_streams_agree(pt, ort, g["scans"])
    xy1, cls1, _ = pt(g["scans"][0])
    xy2, cls2, _ = ort(g["scans"][0])
    top = np.argsort(-cls1)[:5]
    np.testing.assert_allclose(np.sort(cls2)[::-1][:5], cls1[top], atol=ATOL)


def test_export_command_checks_its_options(tmp_path, capsys):
    src = str(GOLDEN / "golden_drow3_state.pt")
    assert export.main(["--onnx", src, str(tmp_path / "x.pt")]) == 2
    assert "must be a file name ending in .onnx" in capsys.readouterr().err
    assert export.main(["--onnx", "--int8", src, str(tmp_path / "x.onnx")]) == 2
    assert "--int8 needs --onnx and --calib" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()
