"""The check shared by the ONNX tests (test_onnx.py, test_export.py): an exported model and the PyTorch Detector
it came from, fed the same stream, agree call by call."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from detector.runtime.detector import Detector
from detector.runtime.export import export_onnx
from testpaths import GOLDEN

ATOL = 1e-4          # float32 through two runtimes: the outputs are probabilities and offsets of about 1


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


def export_golden(model: str, g: dict, tmp_path: Path) -> tuple[Path, Path, Detector, Detector]:
    """The published implementation's golden weights of ``model`` ("DROW3" or "DR-SPAAM", window 17) exported to
    ONNX: ``(the weights, the .onnx path, the PyTorch Detector of those weights, the Detector running the export)``, both on
    the golden scans' beam angles."""
    src = GOLDEN / {"DROW3": "golden_drow3_state.pt", "DR-SPAAM": "golden_dr_spaam_state.pt"}[model]
    path = export_onnx(src, tmp_path / f"{model}.onnx", model=model)
    phi = g["detector_scan_phi"]
    return src, path, Detector(src, model=model, beam_angles=phi), Detector(path, beam_angles=phi)
