"""How close to the golden data a CPU can get: the allowances for float32 rounding that differs by machine.

The golden data were made on an AVX-512 machine whose float32 ``arctan`` (numpy's SIMD routine) rounds
about 1 % of the half-angles of the cutout windows one or two ulps away from the correctly rounded value
that ``detector.nets._fp`` computes on every CPU. An ulp of a half-angle moves that window's samples by up to
3e-6 beams, which is up to about 1e-4 in a cutout sample at a depth edge (``test_cutout.py`` proves that those
windows, and only those, are the ones that differ). Everything else is bit for bit.
"""
from __future__ import annotations

import numpy as np

CUTOUT_ATOL = 1e-6          # every sample of a window whose half-angle rounds the same
CUTOUT_EDGE_ATOL = 1e-4     # samples of a window whose half-angle the golden machine rounded differently (max 7.5e-5 measured)
CUTOUT_MAX_WINDOW_SHARE = 0.01   # measured: 30 of 4,500 windows (0.7 %) on an AVX2 machine
# regressed centres, m: the golden machine's float32 arctan2 / cos / sin are a few ulps off on some points
# (measured: up to 2.3e-7 m near the scanner, 1.9e-6 m at 28 m, one float32 ulp there)
XY_ATOL = 1e-6
XY_RTOL = 2.5e-7            # two float32 ulps, relative


def assert_cutouts_match_golden(got: np.ndarray, ref: np.ndarray) -> None:
    """``got`` equals ``ref`` (both ``(P, T, M)``) to 1e-6, except in a few windows (point, scan) that
    may differ by up to :data:`CUTOUT_EDGE_ATOL` (a half-angle rounded differently by the golden CPU)."""
    got, ref = np.asarray(got), np.asarray(ref)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    diff = np.abs(got.astype(np.float64) - ref.astype(np.float64)).max(axis=-1)     # (P, T)
    off = diff > CUTOUT_ATOL
    assert off.mean() <= CUTOUT_MAX_WINDOW_SHARE, f"{int(off.sum())} of {off.size} windows differ"
    assert diff.max() <= CUTOUT_EDGE_ATOL, f"max difference {diff.max():.3g} in window {np.unravel_index(diff.argmax(), diff.shape)}"


def differing_windows(got: np.ndarray, ref: np.ndarray) -> list[tuple[int, int]]:
    """The (point, scan) windows of two ``(P, T, M)`` cutouts that differ by more than 1e-6."""
    diff = np.abs(np.asarray(got, np.float64) - np.asarray(ref, np.float64)).max(axis=-1)
    return [(int(p), int(t)) for p, t in np.argwhere(diff > CUTOUT_ATOL)]
