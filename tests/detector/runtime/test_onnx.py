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
