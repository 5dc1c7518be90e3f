"""Transcendental functions whose float32 results are the same on every CPU (numpy only).

numpy's float32 ``arctan``, ``arctan2``, ``cos`` and ``sin`` are SIMD routines chosen at run time by the
CPU's instruction set: an AVX-512 machine and an AVX2 machine return different last bits for about 1 % of
inputs (measured on the golden scans: 36 of 4,500 half-angles). Computed in float64 and rounded once to
float32, the result is the correctly rounded float32 value on every machine (the float64 routines differ
by at most an ulp of float64, which survives the rounding only for inputs within 2^-29 of a float32
rounding boundary). Float64 inputs go straight to numpy. Plain arithmetic (``+ - * /``, ``sqrt``) is
IEEE-exact everywhere and needs none of this.
"""
from __future__ import annotations

import numpy as np

__all__ = ["arctan", "arctan2", "cos", "sin"]


def _rounded(fn, *args: np.ndarray) -> np.ndarray:
    arrs = [np.asarray(a) for a in args]
    dtype = np.result_type(*arrs)
    if dtype == np.float64 or not np.issubdtype(dtype, np.floating):
        return fn(*arrs)
    return fn(*(a.astype(np.float64) for a in arrs)).astype(dtype)


def arctan(x: np.ndarray) -> np.ndarray:
    """``np.arctan(x)`` in ``x``'s dtype, correctly rounded for float32 on any CPU."""
    return _rounded(np.arctan, x)


def arctan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.arctan2(y, x)`` in the inputs' result dtype, correctly rounded for float32 on any CPU."""
    return _rounded(np.arctan2, y, x)


def cos(x: np.ndarray) -> np.ndarray:
    """``np.cos(x)`` in ``x``'s dtype, correctly rounded for float32 on any CPU."""
    return _rounded(np.cos, x)


def sin(x: np.ndarray) -> np.ndarray:
    """``np.sin(x)`` in ``x``'s dtype, correctly rounded for float32 on any CPU."""
    return _rounded(np.sin, x)
