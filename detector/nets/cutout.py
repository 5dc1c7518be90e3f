"""Per-point cutouts of 2D range scans, the input of DROW3 and DR-SPAAM (SPEC section 6).

For every scan point ``n`` (range ``s_n``, angle ``phi_n``) a cutout is an angular window of width
``2 atan(0.5 W / s_n)`` around ``phi_n`` (so it always spans about ``W`` metres at the point's
distance), resampled to ``M`` ranges, padded with ``padding_value`` where the window leaves the scan,
clipped to ``s_n +- D``, and (``centered``) shifted by ``-s_n`` and divided by ``D``, so that the
values lie in ``[-1, 1]``.

Resampling is linear interpolation between neighbouring beams. When a window holds more beams than
``M`` (a close point, ``area_mode``), every cutout sample is instead the mean of ``s_area`` beams
picked by nearest-beam rounding, with one ``s_area`` for the whole call: ``ceil(max span / M)`` over
every window of every scan passed in. That is how the published implementation behaves (it makes a
scan's cutout depend on the scans it is cut together with), and the golden data pins it down.

The arithmetic follows the published implementation's dtypes step by step (float32 half-angles and
steps, float64 sample angles, indices and interpolation, float32 area means) so that the golden
cutouts are reproduced bit for bit, given the same float32 half-angles; the comments flag the places
where that matters. The half-angles' ``arctan`` is the correctly rounded one (:mod:`detector.nets._fp`), the
same on every CPU; the machine that made the golden data rounded 30 of its 4,500 half-angles one or two
ulps the other way, which moves those windows' samples by up to 3e-5 at depth edges.

This module imports numpy only; :func:`scans_to_cutout_torch` imports torch when it is called.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from detector.nets import _fp

__all__ = ["CutoutConfig", "scans_to_cutout", "scans_to_cutout_torch", "num_cutouts"]

# windows of points nearer than this are sized as if the point were this far (avoids atan(x/0))
_MIN_RANGE_FOR_WIDTH = 1e-2


@dataclass(frozen=True)
class CutoutConfig:
    """How a scan is cut into per-point windows. Lengths in metres.

    Attributes:
        window_width: ``W``, the window's width at the point's distance.
        window_depth: ``D``, ranges are clipped to ``s_n +- D`` (and divided by it when centred).
        num_points: ``M``, samples per cutout.
        padding_value: range given to samples outside the scan's field of view.
        area_mode: average ``s_area`` beams per sample where a window spans more than ``M`` beams.
        centered: subtract ``s_n`` and divide by ``D``; otherwise keep clipped ranges.
        fixed: size and place each scan's windows by that scan's own ranges (DR-SPAAM, DROW3 T=1);
            ``False``: by the newest (last) scan's ranges at each beam (DROW T=5 baseline).
        stride: cut around every ``stride``-th point only (``ceil(N / stride)`` cutouts).
    """

    window_width: float = 1.0
    window_depth: float = 0.5
    num_points: int = 56
    padding_value: float = 29.99
    area_mode: bool = True
    centered: bool = True
    fixed: bool = True
    stride: int = 1

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> None:
            raise ValueError(f"CutoutConfig: field {field!r} = {getattr(self, field)!r}: {why}")

        for name in ("window_width", "window_depth", "padding_value"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                bad(name, "must be a finite number")
        for name in ("window_width", "window_depth"):
            if not getattr(self, name) > 0:
                bad(name, "must be positive")
        for name, low in (("num_points", 2), ("stride", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                bad(name, f"must be an integer >= {low}")
        for name in ("area_mode", "centered", "fixed"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(name, "must be a bool")


def _resolve(config: CutoutConfig | None, overrides: dict[str, Any]) -> CutoutConfig:
    cfg = CutoutConfig() if config is None else config
    if not isinstance(cfg, CutoutConfig):
        raise ValueError(f"scans_to_cutout: config must be a CutoutConfig, got {type(cfg).__name__}")
    if overrides:
        names = {f.name for f in dataclasses.fields(CutoutConfig)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"scans_to_cutout: unknown option(s) {unknown}; known: {sorted(names)}")
        cfg = dataclasses.replace(cfg, **overrides)
    return cfg


def num_cutouts(num_beams: int, stride: int = 1) -> int:
    """Number of cutouts of a ``num_beams`` scan at ``stride``: ``ceil(num_beams / stride)``."""
    return -(-int(num_beams) // int(stride))


def _check_inputs(scans: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if scans.ndim != 2 or scans.shape[0] < 1 or scans.shape[1] < 2:
        raise ValueError(f"scans_to_cutout: scans must have shape (T>=1, N>=2), got {scans.shape}")
    if phi.shape != (scans.shape[1],):
        raise ValueError(f"scans_to_cutout: phi must have shape ({scans.shape[1]},) like scans' beams, got {phi.shape}")
    if not np.issubdtype(scans.dtype, np.floating):
        scans = scans.astype(np.float64)
    if not np.issubdtype(phi.dtype, np.floating):
        phi = phi.astype(np.float64)
    for name, a in (("scans", scans), ("phi", phi)):
        if not np.isfinite(a).all():
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise ValueError(f"scans_to_cutout: {name}{list(bad)} = {float(a[bad])} is not finite")
    if not phi[1] > phi[0]:
        raise ValueError(f"scans_to_cutout: phi must increase, got phi[0] = {float(phi[0])}, phi[1] = {float(phi[1])}")
    return scans, phi


def _wrap(angle: np.ndarray) -> np.ndarray:
    """``(angle + pi) mod 2 pi - pi``, in place; the last axis must be increasing.

    The shift by pi is applied even where nothing wraps, because it rounds the last bits like the
    reference does. ``np.mod`` is slow (about 14 ns per element), and it returns its argument
    exactly when that lies in ``[0, 2 pi)``, so it runs only where the shifted angle leaves that range.
    """
    shifted = angle
    shifted += np.pi
    two_pi = 2.0 * np.pi
    if shifted[..., 0].min() < 0.0 or shifted[..., -1].max() >= two_pi:
        bad = (shifted < 0.0) | (shifted >= two_pi)
        shifted[bad] = np.mod(shifted[bad], two_pi)
    shifted -= np.pi
    return shifted


def scans_to_cutout(scans: np.ndarray, phi: np.ndarray, config: CutoutConfig | None = None,
                    **overrides: Any) -> np.ndarray:
    """Cut every (``stride``-th) point of ``T`` scans into an ``M``-sample window.

    Args:
        scans: ``(T, N)`` ranges in metres, oldest scan first, newest last.
        phi: ``(N,)`` beam angles in radians, evenly spaced and increasing (float64 or float32: the
            dtype takes part in the arithmetic, as in the published implementation).
        config: a :class:`CutoutConfig`; ``overrides`` replace single fields of it
            (e.g. ``stride=2``).

    Returns:
        ``(ceil(N / stride), T, M)`` float32 cutouts, C-contiguous.
    """
    cfg = _resolve(config, overrides)
    scans, phi = _check_inputs(np.asarray(scans), np.asarray(phi))
    T, N = scans.shape
    M, D = int(cfg.num_points), cfg.window_depth

    phi_c = phi[:: cfg.stride]                                          # (P,)
    r_c = scans[:, :: cfg.stride]                                       # (T, P) ranges sizing the windows
    if not cfg.fixed:
        r_c = np.broadcast_to(r_c[-1], r_c.shape)
    half = _fp.arctan(0.5 * cfg.window_width / np.maximum(r_c, _MIN_RANGE_FOR_WIDTH))  # scans' dtype
    start = phi_c - half                                               # (T, P), float32 when phi is
    flat = scans.reshape(-1)
    row = np.arange(T)[:, None] * N                                    # offset of each scan in `flat`

    # Mixed float32/float64 ufuncs are several times slower than same-dtype ones, so every (T, P)
    # quantity is cast to float64 once, after it was computed in the dtype the reference uses;
    # numpy would cast it the same way inside the mixed operation, so the bits do not change.
    idx = _sample_index(start, half, M, phi)                           # (T, P, M) float64
    outside = (idx < 0) | (idx > N - 1)
    i0f = np.floor(idx)
    # the reference clips this weight to [0, 1]; it already lies in [0, 1) wherever the sample is
    # inside the scan, and samples outside get the padding value below, so no clip is needed
    frac = idx - i0f
    i0 = np.clip(i0f, 0, N - 1, out=i0f).astype(np.intp)
    i0 += row[..., None]
    # forward differences in the scans' dtype: v[i+1] - v[i], and 0 at each scan's last beam, where
    # the reference's clipped right neighbour is the beam itself
    step = np.zeros_like(scans)
    np.subtract(scans[:, 1:], scans[:, :-1], out=step[:, :-1])
    f64 = np.float64
    ct = np.take(flat.astype(f64), i0)
    frac *= np.take(step.reshape(-1).astype(f64), i0)
    ct += frac

    if cfg.area_mode:
        span = idx[..., -1] - idx[..., 0]                              # beams per window, (T, P)
        dense = span > M
        if dense.any():
            s_area = int(math.ceil(span.max() / M))                    # joint over all scans: see module doc
            ct[dense] = _area_mean(flat, row, start, half, dense, M, s_area, phi)

    ct[outside] = cfg.padding_value
    rc = r_c.astype(f64)[..., None]
    # bounds in the scans' dtype, as in the reference
    np.clip(ct, (r_c - D).astype(f64)[..., None], (r_c + D).astype(f64)[..., None], out=ct)
    if cfg.centered:
        ct -= rc
        ct /= D
    return np.ascontiguousarray(ct.transpose(1, 0, 2), dtype=np.float32)


def _sample_index(start: np.ndarray, half: np.ndarray, num: int, phi: np.ndarray) -> np.ndarray:
    """Fractional beam indices (float64) of ``num`` evenly spaced samples across each window.

    ``start`` (first angle) and ``half`` (half width) have any shape ``S``; returns ``S + (num,)``.
    The step is computed in the dtype of ``half``; integer sample numbers times that step are
    float64, as in the reference (numpy promotes int64 * float32 to float64).
    """
    f64 = np.float64
    step = (2.0 * half / (num - 1)).astype(f64)[..., None]
    ang = np.arange(num, dtype=f64) * step
    ang += start.astype(f64)[..., None]
    ang = _wrap(ang)
    ang -= f64(phi[0])
    ang /= f64(phi[1] - phi[0])
    return ang


def _area_mean(flat, row, start, half, dense, M, s_area, phi):
    # Nearest beams at M * s_area evenly spaced angles, averaged in groups of s_area; only for the
    # windows in `dense`. Returns (K, M) in the scans' dtype.
    N = phi.shape[0]
    idx = _sample_index(start[dense], half[dense], M * s_area, phi)
    beams = np.rint(np.clip(idx, 0, N - 1)).astype(np.intp) + np.broadcast_to(row, dense.shape)[dense][:, None]
    vals = flat[beams].reshape(-1, M, s_area)                           # (K, M, s_area)
    acc = vals[..., 0].copy()
    for j in range(1, s_area):                                         # sequential sum, like the reference's mean
        acc += vals[..., j]
    return acc / s_area


def scans_to_cutout_torch(scans, phi, config: CutoutConfig | None = None, **overrides: Any):
    """Torch twin of :func:`scans_to_cutout`, on the device of ``scans``.

    Args:
        scans: ``(T, N)`` or ``(B, T, N)`` tensor (or array) of ranges, oldest scan first.
        phi: ``(N,)`` beam angles; its dtype (float64 or float32) is honoured like in numpy.
        config, overrides: as in :func:`scans_to_cutout`.

    Returns:
        float32 tensor ``(ceil(N / stride), T, M)``, or ``(B, ceil(N / stride), T, M)`` for batched
        input; each batch element gets its own ``s_area``, as if cut by its own call.
    """
    import torch

    cfg = _resolve(config, overrides)
    scans, phi, batched = _torch_inputs(scans, phi)
    N = scans.shape[2]
    M, D = int(cfg.num_points), cfg.window_depth
    f64 = torch.float64

    phi_c = phi[:: cfg.stride]
    r_c = scans[:, :, :: cfg.stride]                                   # (B, T, P)
    if not cfg.fixed:
        r_c = r_c[:, -1:].expand_as(r_c)
    half = _torch_half_angles(0.5 * cfg.window_width / r_c.clamp(min=_MIN_RANGE_FOR_WIDTH))
    start = (phi_c - half)[..., None].to(f64)                          # phi32 - half32 stays float32 first

    idx = _torch_sample_index(start, half, phi, M)
    outside = (idx < 0) | (idx > N - 1)
    i0 = torch.floor(idx).clamp(0, N - 1)
    frac = (idx - i0).clamp(0.0, 1.0)
    i0 = i0.long()
    i1 = (i0 + 1).clamp(max=N - 1)
    v0 = _torch_gather(scans, i0)
    ct = v0.to(f64) + frac * (_torch_gather(scans, i1) - v0).to(f64)
    if cfg.area_mode:
        ct = _torch_area_mean(ct, scans, idx, start, half, phi, M)

    ct = ct.masked_fill(outside, cfg.padding_value)
    rc = r_c[..., None]
    ct = torch.minimum(torch.maximum(ct, (rc - D).to(f64)), (rc + D).to(f64))
    if cfg.centered:
        ct = (ct - rc.to(f64)) / D
    out = ct.to(torch.float32).permute(0, 2, 1, 3).contiguous()
    return out if batched else out[0]


def _torch_inputs(scans, phi):
    """``(scans (B, T, N), phi (N,) on their device, batched)`` for :func:`scans_to_cutout_torch`, checked
    (integer inputs become float64)."""
    import torch

    scans = torch.as_tensor(scans)
    batched = scans.dim() == 3
    if not batched:
        if scans.dim() != 2:
            raise ValueError(f"scans_to_cutout_torch: scans must be (T, N) or (B, T, N), got {tuple(scans.shape)}")
        scans = scans[None]
    B, T, N = scans.shape
    if T < 1 or N < 2:
        raise ValueError(f"scans_to_cutout_torch: need T >= 1 and N >= 2, got {tuple(scans.shape)}")
    phi = torch.as_tensor(phi, device=scans.device)
    if tuple(phi.shape) != (N,):
        raise ValueError(f"scans_to_cutout_torch: phi must have shape ({N},), got {tuple(phi.shape)}")
    if not scans.is_floating_point():
        scans = scans.double()
    if not phi.is_floating_point():
        phi = phi.double()
    if not bool(torch.isfinite(scans).all()) or not bool(torch.isfinite(phi).all()):
        raise ValueError("scans_to_cutout_torch: scans and phi must be finite")
    if not bool(phi[1] > phi[0]):
        raise ValueError(f"scans_to_cutout_torch: phi must increase, got phi[0] = {phi[0].item()!r}, "
                         f"phi[1] = {phi[1].item()!r}")
    return scans, phi, batched


def _torch_half_angles(ratio):
    """``atan(ratio)``, the windows' half-angles ``(B, T, P)`` in the ranges' dtype.

    torch's float32 atan and the correctly rounded one differ in the last bit for about 3% of inputs; one ulp
    moves a sample by up to 3e-6 beams, which is 3e-5 at a depth edge. On the CPU the half-angles (a small
    array) come from :func:`detector.nets._fp.arctan`, so the numpy and torch paths agree exactly, on every CPU.
    """
    import torch

    if ratio.device.type == "cpu" and not ratio.requires_grad:
        return torch.from_numpy(_fp.arctan(ratio.numpy()))
    return torch.atan(ratio)


def _torch_sample_index(start, half, phi, num: int):
    """Fractional beam indices (float64) of ``num`` evenly spaced samples across each window, ``(B, T, P, num)``
    (the torch twin of :func:`_sample_index`; ``start`` is already float64 ``(B, T, P, 1)``)."""
    import torch

    f64 = torch.float64
    step = (2.0 * half / (num - 1))[..., None].to(f64)
    k = torch.arange(num, device=start.device, dtype=f64)
    ang = torch.remainder(start + k * step + math.pi, 2.0 * math.pi) - math.pi
    return (ang - phi[0].to(f64)) / (phi[1] - phi[0]).to(f64)


def _torch_gather(scans, index):
    """``scans[b, t, index[b, t, p, k]]`` for ``scans`` (B, T, N) and integer ``index`` (B, T, P, K)."""
    import torch

    B, T, N = scans.shape
    row = (torch.arange(T, device=scans.device) * N)[None, :, None, None]
    return torch.gather(scans.reshape(B, -1), 1, (index + row).reshape(B, -1)).reshape(index.shape)


def _torch_area_mean(ct, scans, idx, start, half, phi, M: int):
    """``ct`` (B, T, P, M) float64 with the windows that span more than ``M`` beams replaced by their area means
    (:func:`_area_mean`), with one ``s_area`` per batch element."""
    import torch

    N = scans.shape[2]
    span = idx[..., -1] - idx[..., 0]                                  # (B, T, P)
    dense = span > M
    if not bool(dense.any()):
        return ct
    s_per = torch.ceil(span.flatten(1).amax(1) / M).long()             # one s_area per batch element
    for s_area in sorted(set(s_per[dense.flatten(1).any(1)].tolist())):
        sel = dense & (s_per == s_area)[:, None, None]
        aidx = _torch_sample_index(start, half, phi, M * s_area)
        beams = torch.round(aidx.clamp(0, N - 1)).long()               # round half to even, like np.rint
        vals = _torch_gather(scans, beams).reshape(*dense.shape, M, s_area)
        acc = vals[..., 0].clone()
        for j in range(1, s_area):
            acc += vals[..., j]
        ct = torch.where(sel[..., None], (acc / s_area).to(torch.float64), ct)
    return ct
