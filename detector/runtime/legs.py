"""A training-free leg detector: the classical rule-based pipeline still run on robots, numpy only.

    >>> from detector.runtime.legs import LegDetector
    >>> det = LegDetector(beam_angles)                 # (N,) radians, beam 0 rightmost
    >>> xy, scores = det(ranges)                       # persons: xy (K, 2) laser frame, scores (K,) in (0, 1]

The scan is cut into segments at range jumps (and at invalid beams); a segment is leg-shaped when its
visible width and its curvature fit a shank at the scanner's height (SPEC section 4: 10.5-12 cm across,
seen as a convex arc, never concave like a room corner); legs within :attr:`LegParams.pair_distance` of
each other are paired into persons (the midpoint is the person's centre, as in the DROW annotations); an
unpaired leg (the other one hidden) and a wider convex blob (two legs side by side, a standing person)
are persons too, with lower scores. Scores come from the fit: a Gaussian of the width around the expected
one times a Gaussian of the curvature; a pair scores the geometric mean of its legs. Close detections are
merged by distance NMS (:func:`detector.nets.postprocess.suppress_near`). The lineage is the segment-and-classify
leg detectors of Arras, Mozos and Burgard ("Using Boosted Features for the Detection of People in 2D Range
Data", ICRA 2007: jump-distance segmentation, width and circularity features) and of the ROS ``leg_detector``;
here the features are scored by hand-written rules instead of a trained classifier.

Every parameter is a field of the frozen :class:`LegParams`; the defaults were tuned with Optuna on a
validation split of ``crowdsim-generate`` data, never on the bench suite (``benchmarks/tune_legs.py``:
the command is in :data:`TUNED_WITH`). It is stateless: ``reset()`` does nothing, and ``detect_streams``
(the batched-streams call of :mod:`detector.runtime.protocol`) is a loop over the scans.

Cost: about 0.2-0.4 ms per 450-beam scan on one core (``python -m benchmarks.perf_legs``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from detector.nets.postprocess import suppress_near

__all__ = ["LegParams", "LegDetector", "make_detector", "detect_legs", "SEARCH_SPACE", "TUNED_WITH"]

#: the commands that produced :class:`LegParams`'s defaults (a validation split; never the bench suite)
TUNED_WITH = (
    "crowdsim-generate data/legs --recordings 8 --scans 200 --split 0,1,0 --annotate all --robot mixed "
    "--scenarios hall,corridor,crossing,doorway,aisle --min-beams 0 --seed 5 --workers 1",
    "python -m benchmarks.tune_legs data/legs --split val --trials 200 --seed 0",
)

#: Optuna's search range of every tuned field, with where the range comes from (see :class:`LegParams`)
SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "jump_distance": (0.03, 0.40),
    "min_leg_width": (0.0, 0.08),
    "max_leg_width": (0.14, 0.25),
    "leg_width": (0.06, 0.18),
    "width_sigma": (0.02, 0.15),
    "leg_curvature": (0.0, 0.5),
    "curvature_sigma": (0.05, 1.0),
    "max_concavity": (0.0, 0.3),
    "sparse_weight": (0.05, 1.0),
    "occluded_weight": (0.0, 1.0),
    "center_offset": (0.03, 0.06),
    "pair_distance": (0.2, 0.8),
    "single_weight": (0.05, 1.0),
    "max_blob_width": (0.25, 0.35),
    "blob_weight": (0.0, 1.0),
    "nms_radius": (0.2, 0.8),
}


@dataclass(frozen=True)
class LegParams:
    """Every parameter of the leg detector (metres unless noted). Defaults: tuned (:data:`TUNED_WITH`).

    Fields, with the source of each search range (:data:`SEARCH_SPACE`):

    * ``max_range``: beams farther than this are ignored (15 m: DROW annotates persons up to 15 m).
    * ``jump_distance``: neighbouring beams whose ranges differ by more start a new segment (the jump
      distance of Arras et al. 2007; range 3-40 cm: above the 1.2 cm range noise, below a leg's gap to the
      background).
    * ``min_leg_width`` / ``max_leg_width``: the visible extent of a leg segment (chord plus one beam
      spacing) must lie within (SPEC section 4: shin 10.5-12 cm bare, more with trousers).
    * ``leg_width``, ``width_sigma``: the Gaussian width score's centre and spread.
    * ``leg_curvature``, ``curvature_sigma``: the Gaussian curvature score on ``bulge / extent``, where
      ``bulge`` is the farthest point's distance from the chord towards the scanner (a visible half
      circle gives about 0.4, a wall 0), for segments of 3 points or more.
    * ``max_concavity``: segments bulging away from the scanner by more than this share of their extent are
      no legs (a room corner seen from inside).
    * ``sparse_weight``: the curvature score of a segment of 1-2 points (no curvature measurable).
    * ``occluded_weight``: score factor of a segment with a nearer neighbour at one end (half hidden; 1-2 point
      segments need both ends open: a wall seen at a grazing angle breaks into such pieces).
    * ``center_offset``: from the mean of a leg's visible points to its centre, along the ray (a circle of
      radius R seen as a half circle: pi/4 R; searched over 3-6 cm, shins of 4-7.5 cm radius: a geometric
      quantity, not a free knob, so that a leg's centre stays where it is).
    * ``pair_distance``: legs closer than this pair into a person (SPEC section 4: the shank centres at
      37 cm are at most about 0.4-0.45 m apart walking).
    * ``single_weight``: score factor of an unpaired leg (its partner hidden).
    * ``max_blob_width``, ``blob_weight``: convex segments wider than a leg and up to this wide are two legs
      side by side (a standing person), scored ``blob_weight`` times their curvature score; at most 0.35 m, since
      the pillars of crowdsim's scenes are 0.4-0.8 m across (a chord can be two beam spacings short of that).
    * ``nms_radius``: detections closer than this are merged (highest score kept).
    """

    max_range: float = 15.0
    jump_distance: float = 0.1042
    min_leg_width: float = 0.0314
    max_leg_width: float = 0.2364
    leg_width: float = 0.0614
    width_sigma: float = 0.146
    leg_curvature: float = 0.2397
    curvature_sigma: float = 0.8756
    max_concavity: float = 0.2776
    sparse_weight: float = 0.5678
    occluded_weight: float = 0.2129
    center_offset: float = 0.0564
    pair_distance: float = 0.7436
    single_weight: float = 0.5888
    max_blob_width: float = 0.3373
    blob_weight: float = 0.0161
    nms_radius: float = 0.3098

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"LegParams: field {f.name} = {v!r}: must be a number")
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"LegParams: field {f.name} = {v!r}: must be finite and >= 0")
            object.__setattr__(self, f.name, float(v))
        for f in ("max_range", "jump_distance", "width_sigma", "curvature_sigma", "pair_distance", "nms_radius"):
            if getattr(self, f) <= 0:
                raise ValueError(f"LegParams: field {f} = {getattr(self, f)!r}: must be > 0")
        if not self.min_leg_width < self.max_leg_width <= self.max_blob_width:
            raise ValueError(f"LegParams: field max_leg_width = {self.max_leg_width!r}: must lie in "
                             f"(min_leg_width = {self.min_leg_width!r}, max_blob_width = {self.max_blob_width!r}]")
        for f in ("sparse_weight", "occluded_weight", "single_weight", "blob_weight"):
            if getattr(self, f) > 1:
                raise ValueError(f"LegParams: field {f} = {getattr(self, f)!r}: must lie in [0, 1]")

    def to_dict(self) -> dict[str, float]:
        """The fields as a plain dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LegParams":
        """Fields from a dict; an unknown key is a ValueError naming it."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"LegParams: unknown field(s) {unknown}; fields: {sorted(names)}")
        return cls(**dict(data))


def _gauss(v: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * np.square((v - mu) / sigma))


_EMPTY = (np.zeros((0, 2)), np.zeros(0))


def detect_legs(ranges: np.ndarray, cos_phi: np.ndarray, sin_phi: np.ndarray, increment: float,
                p: LegParams) -> tuple[np.ndarray, np.ndarray]:
    """Persons in one scan: ``(xy (K, 2) float64, scores (K,) float64)``, highest score first.

    ``ranges (N,)`` metres (no-return and anything beyond ``p.max_range`` is ignored), ``cos_phi``/``sin_phi``
    ``(N,)`` of the beam angles, ``increment`` the angle between neighbouring beams (radians).
    """
    r = np.asarray(ranges, np.float64)
    idx = np.flatnonzero((r > 0.0) & (r < p.max_range))          # NaN compares False: dropped too
    if idx.size == 0:
        return _EMPTY
    rv = r[idx]
    x, y = rv * cos_phi[idx], rv * sin_phi[idx]
    # every step below works on whole arrays of segments (one entry per segment): no loop over segments
    starts, ends, n = _segments(idx, rv, p.jump_distance)
    mx, my, extent, shape, convex = _segment_shapes(x, y, rv, starts, ends, n, increment, p)
    stands_out, occlusion = _open_ends(idx, rv, starts, ends, n, p.occluded_weight)
    shape = shape * occlusion
    convex &= stands_out

    # centres: from the visible surface back along the ray
    push = 1.0 + p.center_offset / np.maximum(np.hypot(mx, my), 1e-9)
    cx, cy = mx * push, my * push

    xy, sc = _candidates(cx, cy, extent, shape, convex, n, p)
    keep = sc > 0
    xy, sc = xy[keep], sc[keep]
    if sc.size == 0:
        return _EMPTY
    keep = suppress_near(xy, sc, p.nms_radius)
    return xy[keep], sc[keep]


def _segments(idx: np.ndarray, rv: np.ndarray, jump_distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(starts, ends, n)``: first and last position (in the valid beams ``idx``) and point count of every
    segment, a run of neighbouring valid beams without a range jump. A gap in ``idx`` (an invalid beam)
    breaks a run too: nothing says that the points on either side of it belong to one object."""
    brk = np.flatnonzero((np.diff(idx) != 1) | (np.abs(np.diff(rv)) > jump_distance)) + 1
    starts = np.concatenate(([0], brk))
    ends = np.concatenate((brk - 1, [idx.size - 1]))
    return starts, ends, ends - starts + 1


def _segment_shapes(x, y, rv, starts, ends, n, increment, p):
    """``(mx, my, extent, shape, convex)`` per segment: the mean of its points, its visible width, its
    curvature score and whether it is not concave.

    Curvature is measured as the bulge from the chord relative to the width, so that it is a property of
    the shape (a half circle, a flat wall), not of the distance or the leg's size."""
    mx, my = np.add.reduceat(x, starts) / n, np.add.reduceat(y, starts) / n
    mr = np.add.reduceat(rv, starts) / n
    ax, ay = x[starts], y[starts]
    ex, ey = x[ends] - ax, y[ends] - ay
    chord = np.hypot(ex, ey)
    extent = chord + mr * increment                                # the chord misses half a beam at each end

    # bulge towards the scanner: signed distance of every point from its segment's chord
    seg = np.repeat(np.arange(starts.size), n)
    towards = np.where(ey * ax - ex * ay >= 0.0, 1.0, -1.0) / np.maximum(chord, 1e-12)   # normal (-ey, ex) . (-a)
    d = ((y - ay[seg]) * ex[seg] - (x - ax[seg]) * ey[seg]) * towards[seg]
    bulge = np.maximum.reduceat(d, starts) / extent
    dip = -np.minimum.reduceat(d, starts) / extent
    shape = np.where(n >= 3, _gauss(bulge, p.leg_curvature, p.curvature_sigma), p.sparse_weight)
    convex = dip <= p.max_concavity
    return mx, my, extent, shape, convex


def _open_ends(idx, rv, starts, ends, n, occluded_weight):
    """``(stands_out, occlusion)`` per segment: whether it may be a person at all, and its score factor.

    A person stands out in front of what is behind: at each end the next beam returns nothing or lies
    farther. A stretch of wall seen at a grazing angle (broken up at every beam) has a nearer neighbour at
    one end; so does a leg half hidden behind the other leg. Too few points to judge the curvature: both
    ends must be open; otherwise one open end will do, at occluded_weight."""
    first, last = idx[starts], idx[ends]
    prev_open = np.ones(starts.size, bool)
    prev_open[1:] = (idx[starts[1:] - 1] != first[1:] - 1) | (rv[starts[1:] - 1] > rv[starts[1:]])
    next_open = np.ones(starts.size, bool)
    next_open[:-1] = (idx[ends[:-1] + 1] != last[:-1] + 1) | (rv[ends[:-1] + 1] > rv[ends[:-1]])
    open_ends = prev_open.astype(np.int8) + next_open
    stands_out = np.where(n >= 3, open_ends >= 1, open_ends == 2)
    return stands_out, np.where(open_ends == 2, 1.0, occluded_weight)


def _candidates(cx, cy, extent, shape, convex, n, p):
    """Every person hypothesis before NMS, ``(xy (M, 2), scores (M,))``: leg pairs, then unpaired legs, then
    (with ``blob_weight``) blobs. Unpaired legs and blobs are weaker evidence of a person than a pair, hence
    their weights; the blob mask is computed either way (it costs a few comparisons)."""
    leg = convex & (extent >= p.min_leg_width) & (extent <= p.max_leg_width)
    blob = convex & (n >= 3) & (extent > p.max_leg_width) & (extent <= p.max_blob_width)
    li = np.flatnonzero(leg)
    leg_xy = np.stack([cx[li], cy[li]], axis=1)
    leg_s = _gauss(extent[li], p.leg_width, p.width_sigma) * shape[li]
    pair_xy, pair_s, paired = _pair_legs(leg_xy, leg_s, p.pair_distance)
    xy = [pair_xy, leg_xy[~paired]]
    sc = [pair_s, p.single_weight * leg_s[~paired]]
    if p.blob_weight > 0:
        bi = np.flatnonzero(blob)
        xy.append(np.stack([cx[bi], cy[bi]], axis=1))
        sc.append(p.blob_weight * shape[bi])
    return np.concatenate(xy), np.concatenate(sc)


def _pair_legs(leg_xy: np.ndarray, leg_s: np.ndarray, pair_distance: float):
    """``(xy (m, 2), scores (m,), paired (L,) bool)``: legs paired into persons, best pair first, each leg
    in one pair at most (greedy: a person has two legs, and the strongest evidence should claim them).

    The loop runs over the close pairs only, a handful per scan."""
    out_xy, out_s = [], []
    paired = np.zeros(leg_s.size, bool)
    if leg_s.size >= 2:
        dist = np.hypot(leg_xy[:, None, 0] - leg_xy[None, :, 0], leg_xy[:, None, 1] - leg_xy[None, :, 1])
        i, j = np.nonzero(np.triu(dist <= pair_distance, 1))
        if i.size:
            ps = np.sqrt(leg_s[i] * leg_s[j])
            for k in np.argsort(-ps, kind="stable").tolist():
                a, b = i[k], j[k]
                if not (paired[a] or paired[b]):
                    paired[a] = paired[b] = True
                    out_xy.append(0.5 * (leg_xy[a] + leg_xy[b]))
                    out_s.append(ps[k])
    return np.asarray(out_xy).reshape(-1, 2), np.asarray(out_s, np.float64), paired


class LegDetector:
    """The leg detector as a :mod:`detector.runtime.protocol` detector (stateless; see the module docstring).

    Args:
        beam_angles: ``(N,)`` beam angles in radians, increasing, beam 0 rightmost.
        params: a :class:`LegParams` (default: the tuned one).
    """

    stateless = True                 # one scan at a time (detector.runtime.protocol.STATELESS_ATTRIBUTE)

    def __init__(self, beam_angles: np.ndarray, params: LegParams | None = None) -> None:
        phi = np.asarray(beam_angles, np.float64)
        if phi.ndim != 1 or phi.size < 2 or not np.all(np.isfinite(phi)) or not np.all(np.diff(phi) > 0):
            raise ValueError(f"LegDetector: field beam_angles = array of shape {phi.shape}: "
                             "must be >= 2 finite, increasing angles (radians)")
        self.params = LegParams() if params is None else params
        if not isinstance(self.params, LegParams):
            raise TypeError(f"LegDetector: field params = {params!r}: must be a LegParams")
        self.beam_angles = phi.copy()
        self.num_beams = phi.size
        self._cos, self._sin = np.cos(phi), np.sin(phi)
        self._increment = float((phi[-1] - phi[0]) / (phi.size - 1))

    def reset(self) -> None:
        """Nothing to forget: every scan is detected on its own."""

    def __call__(self, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Persons in one scan ``(N,)``: ``(xy (K, 2) float64, scores (K,) float64)``, laser frame."""
        r = np.asarray(ranges)
        if r.shape != (self.num_beams,):
            raise ValueError(f"LegDetector: scan has shape {r.shape}, expected ({self.num_beams},)")
        return detect_legs(r, self._cos, self._sin, self._increment, self.params)

    def observe(self, ranges: np.ndarray) -> None:
        """An unscored scan changes nothing (stateless)."""

    def detect_streams(self, ranges: np.ndarray, slots: np.ndarray, new: np.ndarray, scored: np.ndarray) -> list:
        """The batched-streams call (:class:`detector.runtime.protocol.StreamBatcher`): one scan of each stream."""
        ranges = np.asarray(ranges)
        if ranges.ndim != 2 or len(ranges) != len(slots):
            raise ValueError(f"LegDetector.detect_streams: ranges of shape {ranges.shape} for {len(slots)} slots")
        return [self(r) if s else None for r, s in zip(ranges, scored)]

    def __repr__(self) -> str:
        return f"LegDetector(num_beams={self.num_beams})"


def make_detector(*, beam_angles: np.ndarray, scan_period: float, **params: Any) -> LegDetector:
    """The :mod:`detector.runtime.protocol` factory: ``params`` override :class:`LegParams` fields (``--detector-arg``)."""
    del scan_period                 # one scan at a time
    return LegDetector(beam_angles, LegParams.from_dict(params))
