"""detector.runtime.export: the ONNX export (export_onnx) and its int8 quantization (quantize_int8), the command
``python -m detector.runtime.export`` (--onnx with the shipped models, its option checks) and the model-only copy.
Oracles: the exported networks under ONNX Runtime equal the PyTorch networks (1e-4) on the golden scans, with the
golden and the shipped weights, and the golden outputs of the published implementation; the int8 model is close to
float32, not equal; the model-only copy holds the float16-rounded weights and loads into the Detector. Each test
exports its own model once (exports take seconds; no fixture shared across xdist workers); the ONNX runner (DR-SPAAM's
template streamed, batched streams): test_onnx.py."""
from __future__ import annotations

import numpy as np
import pytest

from detector.pretrained import pretrained_path
from detector.runtime import export
from detector.runtime.detector import Detector
from detector.runtime.export import quantize_int8
from detector.runtime.onnx import OnnxNetwork, describe, read_metadata
from onnx_checks import ATOL, assert_streams_agree, export_golden
from testpaths import GOLDEN

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_golden_drow3_onnx_equals_pytorch_and_the_golden_outputs(golden_io, tmp_path):
    src, path, pt, ort = export_golden("DROW3", golden_io, tmp_path)
    phi = golden_io["detector_scan_phi"]
    assert ort.backend == "onnxruntime" and ort.model_name == "DROW3" and isinstance(ort.net, OnnxNetwork)
    assert_streams_agree(pt, ort, golden_io["scans"])
    cls, reg = ort.net.run(golden_io["cutouts_per_frame"][:, 9:10])
    np.testing.assert_allclose(cls, golden_io["drow3_pred_cls"][:, 0], atol=ATOL)
    np.testing.assert_allclose(reg, golden_io["drow3_pred_reg"], atol=ATOL)
    d = describe(path)
    assert [i[0] for i in d["inputs"]] == ["cutout"] and [o[0] for o in d["outputs"]] == ["pred_cls", "pred_reg"]
    assert d["metadata"]["crowdsim.quantization"] == "none"
    # a bench row (--ckpt NAME=file.onnx): the model from the metadata; the runner's precision is left aside
    from benchmarks.bench.methods import method_from_checkpoint

    m = method_from_checkpoint("x", path)
    assert m.model == "DROW3"
    row = m.build("bfloat16", "cpu", phi, 0.08)
    assert row.det.backend == "onnxruntime" and len(row(golden_io["scans"][0])[0]) > 0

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
    c8, r8 = i8.predict(golden_io["scans"][9])
    c32, r32 = ort.predict(golden_io["scans"][9])
    assert np.abs(c8 - c32).max() < 0.1 and np.median(np.abs(r8 - r32)) < 0.05     # close, not equal
    assert not np.array_equal(c8, c32)


@pytest.mark.parametrize("name", ["DROW3", "DROW", "DR-SPAAM"])
def test_shipped_model_onnx_equals_pytorch(name, golden_io, tmp_path):
    """Through the export command, as a user runs it."""
    dst = tmp_path / f"{name}.onnx"
    assert export.main(["--onnx", str(pretrained_path(name)), str(dst)]) == 0
    ort = Detector(dst)
    pt = Detector(pretrained_path(name))
    assert (ort.model_name, ort.num_scans, ort.window_size) == (pt.model_name, pt.num_scans, pt.window_size)
    assert ort.name == pt.name == {"DROW": "DROW (T=5)"}.get(name, name)      # the run's name travels along
    assert_streams_agree(pt, ort, golden_io["scans"])
    xy1, cls1, _ = pt(golden_io["scans"][0])
    xy2, cls2, _ = ort(golden_io["scans"][0])
    top = np.argsort(-cls1)[:5]
    np.testing.assert_allclose(np.sort(cls2)[::-1][:5], cls1[top], atol=ATOL)


def test_export_command_checks_its_options(tmp_path, capsys):
    src = str(GOLDEN / "golden_drow3_state.pt")
    assert export.main(["--onnx", src, str(tmp_path / "x.pt")]) == 2
    assert "must be a file name ending in .onnx" in capsys.readouterr().err
    assert export.main(["--onnx", "--int8", src, str(tmp_path / "x.onnx")]) == 2
    assert "--int8 needs --onnx and --calib" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_export_model_only_half_copy(tmp_path):
    """``python -m detector.runtime.export``: model-only, float16, loads into the Detector, no trainer paths."""
    import torch

    from detector.runtime.checkpoint import load_checkpoint, save_checkpoint
    from detector.runtime.export import main as ckpt_main
    from detector.nets.models import DrowNet

    net = DrowNet()
    src = save_checkpoint(tmp_path / "train.pt", net.state_dict(), model="DROW3", model_config={"num_scans": 1},
                          optimizer_state={"state": {}, "param_groups": []}, global_step=7,
                          train_set={"root": str(tmp_path / "data"), "split": "train"},
                          extra={"supervised_scans": 168})
    dst = tmp_path / "ship.pt"
    assert ckpt_main([str(src), str(dst)]) == 0
    raw = torch.load(dst, weights_only=True)
    assert raw["half"] and raw["optimizer_state"] is None and raw["global_step"] == 7
    assert raw["supervised_scans"] == 168                     # the run's budget travels with the model
    assert raw["train_set"]["root"] == "data"
    assert all(v.dtype == torch.float16 for v in raw["model_state"].values() if v.is_floating_point())
    back = load_checkpoint(dst)["model_state"]
    for k, v in net.state_dict().items():
        torch.testing.assert_close(back[k], v.to(torch.float16).to(v.dtype))
    from detector.runtime.detector import Detector
    Detector(dst, model="DROW3")
    assert ckpt_main([str(tmp_path / "missing.pt"), str(dst)]) == 2
