"""The check shared by the ONNX tests (test_onnx.py, test_export.py): an exported model and the PyTorch Detector
it came from, fed the same stream, agree call by call."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from detector.runtime.detector import Detector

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
