"""detector.runtime.onnx: an exported DR-SPAAM run by ONNX Runtime, its template streamed over the 10 golden scans.
Oracles: the PyTorch network (1e-4), the published implementation's sequential outputs, the README's loop with
ONNX Runtime alone (numpy cutouts and grouping), and for batched streams each stream run alone (bit for bit). The
export itself (DROW3 against the golden outputs, int8, the shipped models, the command): test_export.py."""
from __future__ import annotations

import numpy as np
import pytest

from detector.runtime.detector import Detector
from detector.runtime.onnx import describe
from detector.runtime.protocol import CheckedDetector
from onnx_checks import ATOL, assert_streams_agree, export_golden


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_golden_dr_spaam_onnx_streams_its_template(golden_io, tmp_path):
    src, path, pt, ort = export_golden("DR-SPAAM", golden_io, tmp_path)
    phi = golden_io["detector_scan_phi"]
    assert ort.window_size == 17 and [i[0] for i in describe(path)["inputs"]] == ["cutout", "template",
                                                                                   "template_valid"]
    assert_streams_agree(pt, ort, golden_io["scans"])
    # the reference's own sequential outputs, template carried over all 10 frames
    ort.reset()
    for t in range(10):
        cls, reg = ort.net.run(golden_io["cutouts_per_frame"][:, t:t + 1])
        np.testing.assert_allclose(cls, golden_io["dr_spaam_w17_pred_cls"][t, :, 0], atol=ATOL, err_msg=f"frame {t}")
        np.testing.assert_allclose(reg, golden_io["dr_spaam_w17_pred_reg"][t], atol=ATOL, err_msg=f"frame {t}")
    assert ort.net.template.shape == (450, 256, 14)
    # the README's loop with ONNX Runtime alone (numpy cutouts and grouping) gives the Detector's detections
    import onnxruntime

    from detector.nets.cutout import CutoutConfig, scans_to_cutout
    from detector.nets.postprocess import postprocess

    sess = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    template, valid = np.zeros((450, 256, 14), np.float32), np.array([False])
    ort.reset()
    for scan in golden_io["scans"]:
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
    alone, scans, want = Detector(path, beam_angles=phi), golden_io["scans"], []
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
    np.testing.assert_allclose(ort.net.run(golden_io["cutouts_per_frame"][:, :1])[0], golden_io["dr_spaam_w17_pred_cls"][0, :, 0],
                               atol=ATOL)
    with pytest.raises(ValueError, match="window_size = 11"):
        Detector(path, window_size=11)
    with pytest.raises(ValueError, match="precision"):
        Detector(path, precision="bfloat16")
    with pytest.raises(ValueError, match="not an .onnx file"):
        Detector(src, backend="onnxruntime")


# --- issue 26: a file is never run as another network, and every failure names the file (and the scan) ---------
@pytest.fixture(scope="module")
def drow3_onnx(golden_io, tmp_path_factory):
    """The golden DROW3 weights exported once: the file the tampered copies below start from."""
    return export_golden("DROW3", golden_io, tmp_path_factory.mktemp("onnx"))[1]


def _tampered(src, dst, *, meta: dict | None = None, nan_weight: bool = False):
    """A copy of the exported model ``src`` at ``dst`` with metadata values replaced, or one weight made NaN."""
    import onnx
    from onnx import numpy_helper

    proto = onnx.load_model(str(src))
    for p in proto.metadata_props:
        if meta and p.key in meta:
            p.value = meta[p.key]
    if nan_weight:
        init = next(i for i in proto.graph.initializer if numpy_helper.to_array(i).size > 100)
        a = numpy_helper.to_array(init).copy()
        a.reshape(-1)[3] = np.nan
        init.CopyFrom(numpy_helper.from_array(a, init.name))
    onnx.save_model(proto, str(dst))
    return dst


@pytest.mark.parametrize("key, value, why", [
    ("crowdsim.num_scans", "abc", "must be a whole number from 1 to 100"),       # the case (class 10)
    ("crowdsim.num_scans", "0", "must be a whole number from 1 to 100"),
    ("crowdsim.window_size", "1e9", "must be a whole number from 1 to 1001"),
    ("crowdsim.model", "DROW7", "not one of DR-SPAAM, DROW3, DROW"),               # run today (class 11)
    ("crowdsim.model", "", "not one of"),
    ("crowdsim.model", "dr_spaam", "not one of"),                                # the exporter writes DR-SPAAM
    ("crowdsim.quantization", "int4", "must be none or int8"),
])
def test_onnx_metadata_is_checked_naming_the_file(drow3_onnx, tmp_path, key, value, why):
    """Issue 26 classes 10 and 11: metadata num_scans='abc' failed without the file's name; an unknown model ran."""
    from detector.runtime.modelfile import checkpoint_model
    from detector.runtime.protocol import DetectorError, DetectorSpec

    bad = _tampered(drow3_onnx, tmp_path / "bad.onnx", meta={key: value})
    want = f"{bad}: metadata {key} = {value!r}: {why}"
    for load in (lambda: Detector(bad), lambda: checkpoint_model(str(bad))):
        with pytest.raises(ValueError) as e:
            load()
        assert want in str(e.value)
    with pytest.raises(DetectorError) as e:                 # through the plug-in path: the detector named too
        DetectorSpec("x", f"ckpt:{bad}").build(np.linspace(-2, 2, 450), 0.08)
    assert "detector 'x'" in str(e.value) and want in str(e.value)


def test_the_exported_model_names_are_the_networks_names():
    from detector.runtime.modelfile import MODEL_NAMES
    from detector.runtime.onnx import EXPORTED_MODELS

    assert EXPORTED_MODELS == MODEL_NAMES


def test_nan_in_an_onnx_model_names_the_file_and_the_scan(drow3_onnx, tmp_path):
    """Issue 26 class 10: a NaN ONNX output came without the file or the scan. A NaN weight is refused at load;
    a NaN output (whatever made it) names the file, the output and the call, and through the protocol wrapper
    the detector and the scan of its stream."""
    bad = _tampered(drow3_onnx, tmp_path / "nan.onnx", nan_weight=True)
    with pytest.raises(ValueError, match=rf"{bad}: NaN weights in the graph: \S+ \(1 of \d+ values\)"):
        Detector(bad)
    det = Detector(drow3_onnx)
    scan = np.full(det.num_beams, 5.0)
    det(scan)
    run = det.net.session.run

    def nan_run(names, feeds):
        out = run(names, feeds)
        out[0] = out[0].copy()
        out[0][7] = np.nan
        return out

    det.net.session.run = nan_run
    with pytest.raises(ValueError, match=rf"{drow3_onnx}: output pred_cls has 1 non-finite value\(s\) on call 2 "
                                         "since the last reset"):
        det(scan)
    checked = CheckedDetector(det, "d", det.num_beams)
    checked.reset()
    with pytest.raises(Exception, match=rf"detector 'd' at scan 0 of its stream: __call__\(\) raised ValueError: "
                                        rf"{drow3_onnx}: output pred_cls"):
        checked(scan)
