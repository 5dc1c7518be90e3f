"""Post-processing of per-point network outputs into person detections (numpy/scipy only, no torch).

Both networks predict, for every scan point ``n`` (range ``scan[n]`` at angle ``phi[n]``), a person
score ``pred_cls[n]`` and an offset ``pred_reg[n] = (dx, dy)`` from the point to the person's centre.
The offset lives in the point's own frame: ``dy`` along the beam (radial, away from the scanner) and
``dx`` across it (tangential, counter-clockwise positive). :func:`regressed_centres` turns them into
centres in the laser frame; two grouping methods turn centres into detections:

* :func:`distance_nms` -- greedy non-maximum suppression on the regressed centres (the released
  detector's default);
* :func:`drow_voting` -- DROW voting: scores vote into a 2D grid, the grid is blurred, 3x3 local
  maxima seed detections, and each detection is the mean of the votes collected around it.

Both return ``(dets_xy (K, 2) float64, dets_cls (K,) float32, instance_mask (N,) int32)`` where
``instance_mask[n]`` is the 1-based row of ``dets_xy`` that point ``n`` belongs to (``k + 1`` for row
``k``) and 0 for a point that belongs to no detection. Every convention here (offset frame, sort
order, ids, grid indexing, vote assignment) was worked out from, and is tested against, the golden
outputs of the published implementation (tests/detector/nets/test_postprocess.py).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage
from scipy.spatial import KDTree

from detector.nets import _fp

__all__ = [
    "PostprocessConfig",
    "distance_nms",
    "suppress_near",
    "drow_voting",
    "postprocess",
    "regressed_centres",
]


# ---------------------------------------------------------------------------------------------
# input checks and centres


def _check_inputs(scan, phi, pred_cls, pred_reg):
    """Validate shapes and finiteness; return float arrays (dtypes kept) and pred_cls as (N,)."""
    scan = np.asarray(scan)
    phi = np.asarray(phi)
    pred_cls = np.asarray(pred_cls)
    pred_reg = np.asarray(pred_reg)
    if scan.ndim != 1:
        raise ValueError(f"scan: expected shape (N,), got {scan.shape}")
    n = scan.shape[0]
    if phi.shape != (n,):
        raise ValueError(f"phi: expected shape ({n},) like scan, got {phi.shape}")
    if pred_cls.shape == (n, 1):
        pred_cls = pred_cls[:, 0]
    if pred_cls.shape != (n,):
        raise ValueError(f"pred_cls: expected shape ({n},) or ({n}, 1), got {pred_cls.shape}")
    if pred_reg.shape != (n, 2):
        raise ValueError(f"pred_reg: expected shape ({n}, 2), got {pred_reg.shape}")
    out = []
    for name, a in (("scan", scan), ("phi", phi), ("pred_cls", pred_cls), ("pred_reg", pred_reg)):
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float64)
        bad = ~np.isfinite(a)
        if bad.any():
            idx = np.argwhere(bad)[0]
            idx = tuple(int(i) for i in idx) if a.ndim > 1 else int(idx[0])
            raise ValueError(f"{name}: non-finite value {a[idx]!r} at index {idx}")
        out.append(a)
    return tuple(out)


def regressed_centres(scan, phi, pred_reg) -> np.ndarray:
    """Person centres ``(x, y)`` (N, 2) float64 in the laser frame from per-point offsets.

    ``pred_reg[:, 0]`` (dx) is across the beam, ``pred_reg[:, 1]`` (dy) along it: the centre is at
    range ``hypot(dx, scan + dy)`` and angle ``phi + atan2(dx, scan + dy)``.

    The arithmetic follows the input dtypes (float32 network outputs and scan stay float32 up to the
    angle sum, which takes ``phi``'s dtype), in the same operation order as the published code, so
    float32 inputs give centres bit-identical to it wherever its float32 transcendentals are correctly
    rounded (ours are, on every CPU: :mod:`detector.nets._fp`); the result is returned as float64. The range is
    computed as ``(scan + dy) / cos(angle offset)``, which equals the hypotenuse.
    """
    scan = np.asarray(scan)
    pred_reg = np.asarray(pred_reg)
    along = scan + pred_reg[:, 1]
    dphi = _fp.arctan2(pred_reg[:, 0], along)
    r = along / _fp.cos(dphi)
    ang = dphi + np.asarray(phi)
    xy = np.empty((scan.shape[0], 2), dtype=np.float64)
    xy[:, 0] = r * _fp.cos(ang)
    xy[:, 1] = r * _fp.sin(ang)
    return xy


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _descending(scores: np.ndarray) -> np.ndarray:
    """Indices sorting ``scores`` highest first; exact ties keep ascending index order (stable).

    The published code uses numpy's default (unstable) argsort reversed, whose order among exact
    ties is not specified; ties are rare (identical cutouts, e.g. no-return rays) and we choose a
    deterministic order instead.
    """
    return np.argsort(-scores, kind="stable")


# ---------------------------------------------------------------------------------------------
# distance NMS


def suppress_near(xy: np.ndarray, scores: np.ndarray, min_dist: float) -> np.ndarray:
    """Greedy distance NMS of a few detections: highest score first, drop those closer than ``min_dist``.

    The detection-level twin of :func:`distance_nms` (which works on per-point regressed centres, with a
    KD-tree for hundreds of points and an instance mask): for the tens of candidates of a rule-based
    detector a dense ``(K, K)`` distance test is faster. Same tie rule (ascending index).

    Args:
        xy: ``(K, 2)`` float detection centres, metres; scores: ``(K,)`` float; min_dist: metres, > 0.

    Returns:
        ``(K',)`` int64 indices of the kept detections, highest score first.
    """
    order = _descending(np.asarray(scores))
    if order.size <= 1:
        return order.astype(np.int64)
    p = np.asarray(xy, np.float64)[order]
    near = np.square(p[:, None, 0] - p[None, :, 0]) + np.square(p[:, None, 1] - p[None, :, 1]) < min_dist * min_dist
    keep = np.ones(order.size, bool)
    for i in range(order.size):
        if keep[i]:
            keep[i + 1:] &= ~near[i, i + 1:]
    return order[keep].astype(np.int64)


def distance_nms(scan, phi, pred_cls, pred_reg, min_dist: float = 0.5):
    """Greedy NMS on regressed centres: highest score first, suppress every centre within ``min_dist``.

    Args:
        scan: (N,) ranges in metres.
        phi: (N,) beam angles in radians.
        pred_cls: (N,) or (N, 1) person scores (no threshold is applied: every point is a candidate).
        pred_reg: (N, 2) offsets (dx across, dy along the beam), see :func:`regressed_centres`.
        min_dist: suppression radius in metres (strict: centres closer than it are suppressed).

    Exact score ties are taken in ascending point index (the published code's order among them is
    that of an unstable sort, so unspecified). Neighbours are found with a KD-tree and the greedy
    loop runs once per kept detection, not per point.

    Returns:
        dets_xy (K, 2) float64, highest score first; dets_cls (K,) float32;
        instance_mask (N,) int32: for each point, the 1-based id of the *last* (lowest-scoring)
        kept detection whose centre lies within ``min_dist`` of the point's centre. Every point gets
        an id (>= 1): it is either kept or was suppressed by a kept centre within ``min_dist``.
    """
    if not (_is_real(min_dist) and math.isfinite(min_dist) and min_dist > 0):
        raise ValueError(f"distance_nms: min_dist must be a finite number > 0, got {min_dist!r}")
    scan, phi, pred_cls, pred_reg = _check_inputs(scan, phi, pred_cls, pred_reg)
    n = scan.shape[0]
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros(0, np.int32)
    xy = regressed_centres(scan, phi, pred_reg)
    order = _descending(pred_cls)
    xs = xy[order]

    # Neighbour pairs (i < j in score order) closer than min_dist, found with a KD-tree: the tree
    # search uses a slightly larger radius and the strict test is redone with our own distance
    # formula, so the boundary does not depend on the tree's arithmetic.
    pairs = KDTree(xs).query_pairs(min_dist * (1 + 1e-9) + 1e-12, output_type="ndarray")
    lo, hi = pairs[:, 0], pairs[:, 1]
    near = np.sqrt(np.square(xs[lo, 0] - xs[hi, 0]) + np.square(xs[lo, 1] - xs[hi, 1])) < min_dist
    lo, hi = np.minimum(lo[near], hi[near]), np.maximum(lo[near], hi[near])
    srt = np.argsort(lo, kind="stable")
    lo, hi = lo[srt], hi[srt]
    ptr = np.searchsorted(lo, np.arange(n + 1)).tolist()

    # Greedy suppression is sequential in the kept detections only (K << N): each round keeps the
    # best remaining centre and removes its later neighbours in one vectorised step.
    alive = np.ones(n, dtype=bool)
    kept = [0]
    i = 0
    while True:
        alive[hi[ptr[i]:ptr[i + 1]]] = False
        if i + 1 >= n:
            break
        j = i + 1 + int(alive[i + 1:].argmax())
        if not alive[j]:
            break
        kept.append(j)
        i = j
    kept_sorted = np.asarray(kept, dtype=np.int64)
    kept_pts = order[kept_sorted]
    dets_xy = xy[kept_pts]
    dets_cls = pred_cls[kept_pts].astype(np.float32)

    # A point's id is that of the last kept detection within min_dist (later ones overwrite earlier
    # ones in the published code), i.e. the largest id among the kept centres near it, itself
    # included when it is kept.
    ids = np.zeros(n, np.int32)
    ids[kept_sorted] = np.arange(1, len(kept) + 1, dtype=np.int32)
    mask_sorted = ids.copy()
    np.maximum.at(mask_sorted, hi, ids[lo])
    np.maximum.at(mask_sorted, lo, ids[hi])
    instance_mask = np.empty(n, np.int32)
    instance_mask[order] = mask_sorted
    return dets_xy, dets_cls, instance_mask


# ---------------------------------------------------------------------------------------------
# DROW voting


def _blur3(grid: np.ndarray, sigma: float) -> np.ndarray:
    """Separable 3x3 Gaussian blur with border REFLECT_101 (OpenCV ``GaussianBlur(g, (3, 3), sigma)``).

    The kernel is fixed at 3 taps whatever sigma is, as with OpenCV's ksize=(3, 3); scipy's
    ``mode="mirror"`` is OpenCV's REFLECT_101. For sigma 0.5 this equals
    ``ndimage.gaussian_filter(grid, 0.5, mode="mirror", truncate=2.0)``.
    """
    w = math.exp(-1.0 / (2.0 * sigma * sigma))
    k = np.array([w, 1.0, w]) / (1.0 + 2.0 * w)
    out = ndimage.correlate1d(grid, k, axis=0, mode="mirror")
    return ndimage.correlate1d(out, k, axis=1, mode="mirror")


def _num_bins(lo: float, hi: float, bin_size: float, name: str) -> int:
    q = (hi - lo) / bin_size
    n = int(round(q))
    if n < 1 or abs(q - n) > 1e-6 * max(1.0, q):
        raise ValueError(f"drow_voting: {name} = ({lo}, {hi}) must span a whole number >= 1 of bins of "
                         f"{bin_size} m, got {q} bins")
    return n


def drow_voting(
    scan,
    phi,
    pred_cls,
    pred_reg,
    bin_size: float = 0.1,
    blur_sigma: float = 0.5,
    x_range: tuple[float, float] = (-15.0, 15.0),
    y_range: tuple[float, float] = (-5.0, 15.0),
    vote_radius: float = 0.3,
    min_score: float = 1e-5,
):
    """DROW voting: grid votes, 3x3 Gaussian blur, 3x3 local maxima, votes averaged around each maximum.

    Steps (each matched to the published implementation's golden outputs):

    1. every point whose score is ``> min_score`` votes with its score at its regressed centre;
    2. the grid has ``(x_max - x_min) / bin_size`` rows (x) and ``(y_max - y_min) / bin_size``
       columns (y); a vote's bin is ``int((x - x_min) / bin_size)``, truncated toward zero as a
       C-style integer cast does, so centres up to one bin below ``x_min`` / ``y_min`` still fall
       in bin 0; votes with a bin outside the grid are dropped (they join no detection);
    3. the grid of summed scores is blurred (:func:`_blur3`; ``blur_sigma = 0`` skips it);
    4. maxima: cells equal to the maximum of their 3x3 neighbourhood and > 0 (a plateau gives a
       maximum per cell), in row-major (x, then y) order -- this is the detections' order;
    5. each vote joins the maximum whose bin centre ``(x_min + (i + 0.5) bin, y_min + (j + 0.5) bin)``
       is nearest, if that distance is ``< vote_radius``;
    6. a detection is the mean position and mean score of the votes that joined it. A maximum that
       gathers no vote (not seen in the golden data; the reference would average nothing) is dropped
       and the ids are renumbered consecutively.

    Args / returns as :func:`distance_nms`, except that ``instance_mask`` is 0 for points that cast
    no vote or joined no maximum. ``dets_cls`` is (K,) float32; the published code returns (K, 1)
    (one column per class), ``dets_cls[:, None]`` gives that shape.
    """
    _check_voting_numbers(bin_size, blur_sigma, vote_radius, min_score)
    (x_min, x_max), (y_min, y_max) = (float(x_range[0]), float(x_range[1])), (float(y_range[0]), float(y_range[1]))
    nx = _num_bins(x_min, x_max, bin_size, "x_range")
    ny = _num_bins(y_min, y_max, bin_size, "y_range")
    scan, phi, pred_cls, pred_reg = _check_inputs(scan, phi, pred_cls, pred_reg)
    n = scan.shape[0]
    empty = (np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros(n, np.int32))
    if n == 0:
        return empty

    xy = regressed_centres(scan, phi, pred_reg)
    qx = (xy[:, 0] - x_min) / bin_size
    qy = (xy[:, 1] - y_min) / bin_size
    votes = (pred_cls > min_score) & (qx > -1.0) & (qx < nx) & (qy > -1.0) & (qy < ny)
    vidx = np.flatnonzero(votes)
    if vidx.size == 0:
        return empty
    vcls = pred_cls[vidx]
    grid = np.bincount(qx[vidx].astype(np.int64) * ny + qy[vidx].astype(np.int64),   # truncation: see step 2
                       weights=vcls.astype(np.float64), minlength=nx * ny).reshape(nx, ny)
    anchors = _grid_maxima(grid, blur_sigma, x_min, y_min, bin_size)
    if len(anchors) == 0:
        return empty
    return _join_votes(n, vidx, xy[vidx], vcls, anchors, vote_radius)


def _check_voting_numbers(bin_size, blur_sigma, vote_radius, min_score) -> None:
    for name, v, positive in (("bin_size", bin_size, True), ("blur_sigma", blur_sigma, False),
                              ("vote_radius", vote_radius, True), ("min_score", min_score, False)):
        if not (_is_real(v) and math.isfinite(v) and (v > 0 if positive else v >= 0)):
            raise ValueError(f"drow_voting: {name} must be a finite number {'> 0' if positive else '>= 0'}, "
                             f"got {v!r}")


def _grid_maxima(grid: np.ndarray, blur_sigma: float, x_min: float, y_min: float, bin_size: float) -> np.ndarray:
    """Steps 3 and 4 of :func:`drow_voting`: the bin centres ``(M, 2)`` of the blurred grid's 3x3 maxima."""
    if blur_sigma > 0:
        grid = _blur3(grid, blur_sigma)
    # size-3 maximum filter: with a non-negative grid every border mode gives the same answer
    peaks = (grid == ndimage.maximum_filter(grid, size=3, mode="nearest")) & (grid > 0)
    pi, pj = np.nonzero(peaks)
    return np.stack([x_min + (pi + 0.5) * bin_size, y_min + (pj + 0.5) * bin_size], axis=1)


def _join_votes(n: int, vidx: np.ndarray, vxy: np.ndarray, vcls: np.ndarray, anchors: np.ndarray,
                vote_radius: float):
    """Steps 5 and 6 of :func:`drow_voting`: the votes of points ``vidx`` (centres ``vxy``, scores ``vcls``) join
    their nearest maximum within ``vote_radius``; ``(dets_xy, dets_cls, instance_mask (n,))``."""
    d = np.sqrt(np.square(anchors[:, None, 0] - vxy[None, :, 0])
                + np.square(anchors[:, None, 1] - vxy[None, :, 1]))              # (M, V)
    nearest = np.argmin(d, axis=0)
    joined = d[nearest, np.arange(vidx.size)] < vote_radius
    lab = nearest[joined]
    m = len(anchors)
    counts = np.bincount(lab, minlength=m)
    used = counts > 0
    # renumber the maxima that gathered votes to 1..K in maximum order
    new_id = np.cumsum(used) * used
    k = int(used.sum())
    sx = np.bincount(lab, weights=vxy[joined, 0], minlength=m)[used]
    sy = np.bincount(lab, weights=vxy[joined, 1], minlength=m)[used]
    sc = np.bincount(lab, weights=vcls[joined].astype(np.float64), minlength=m)[used]
    cnt = counts[used]
    dets_xy = np.stack([sx / cnt, sy / cnt], axis=1)
    dets_cls = (sc / cnt).astype(np.float32)
    instance_mask = np.zeros(n, np.int32)
    instance_mask[vidx[joined]] = new_id[lab]
    assert dets_xy.shape == (k, 2)
    return dets_xy, dets_cls, instance_mask


# ---------------------------------------------------------------------------------------------
# configuration and dispatch


@dataclass(frozen=True)
class PostprocessConfig:
    """How per-point outputs become detections. Defaults are those of the published code.

    ``method="nms"`` uses ``min_dist``; ``method="voting"`` uses the other fields (see
    :func:`drow_voting`). The paper tuned the voting parameters per model; the published configs
    record results near bin 0.1 m, sigma 1.3-1.5, radius 0.15 m (SPEC section 6).
    """

    method: Literal["nms", "voting"] = "nms"
    min_dist: float = 0.5
    bin_size: float = 0.1
    blur_sigma: float = 0.5
    x_range: tuple[float, float] = (-15.0, 15.0)
    y_range: tuple[float, float] = (-5.0, 15.0)
    vote_radius: float = 0.3
    min_score: float = 1e-5

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> None:
            raise ValueError(f"PostprocessConfig: field {field!r} = {getattr(self, field)!r}: {why}")

        if self.method not in ("nms", "voting"):
            bad("method", "must be 'nms' or 'voting'")
        for f, positive in (("min_dist", True), ("bin_size", True), ("blur_sigma", False),
                            ("vote_radius", True), ("min_score", False)):
            v = getattr(self, f)
            if not _is_real(v) or not math.isfinite(v):
                bad(f, "must be a finite number")
            if positive and v <= 0:
                bad(f, "must be > 0")
            if not positive and v < 0:
                bad(f, "must be >= 0")
            object.__setattr__(self, f, float(v))
        for f in ("x_range", "y_range"):
            v = getattr(self, f)
            try:
                lo, hi = (float(t) for t in v)
            except (TypeError, ValueError):
                bad(f, "must be a pair of numbers (min, max)")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                bad(f, "must be finite with min < max")
            q = (hi - lo) / self.bin_size
            if abs(q - round(q)) > 1e-6 * max(1.0, q):
                bad(f, f"must span a whole number of bins of bin_size {self.bin_size}")
            object.__setattr__(self, f, (lo, hi))


def postprocess(scan, phi, pred_cls, pred_reg, config: PostprocessConfig | None = None):
    """Group per-point predictions into detections with ``config`` (default: distance NMS, 0.5 m).

    Returns ``(dets_xy (K, 2) float64, dets_cls (K,) float32, instance_mask (N,) int32)``.
    """
    config = PostprocessConfig() if config is None else config
    if not isinstance(config, PostprocessConfig):
        raise ValueError(f"postprocess: config must be a PostprocessConfig, got {type(config).__name__}")
    if config.method == "nms":
        return distance_nms(scan, phi, pred_cls, pred_reg, min_dist=config.min_dist)
    return drow_voting(scan, phi, pred_cls, pred_reg, bin_size=config.bin_size, blur_sigma=config.blur_sigma,
                       x_range=config.x_range, y_range=config.y_range, vote_radius=config.vote_radius,
                       min_score=config.min_score)
