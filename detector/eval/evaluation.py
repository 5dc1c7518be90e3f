"""The DROW evaluation protocol (SPEC section 7), numpy/scipy only (no torch).

Detections ``(x, y, score, frame)`` are scored against ground truth ``(x, y, frame)``:

* all detections are sorted by score, highest first (exact ties: the later input index first, the
  order of the published implementation's ``reversed(argsort(scores, kind="mergesort"))``);
* they are accepted one at a time; after each acceptance the frame it belongs to is re-matched: a
  maximum one-to-one matching of the frame's accepted detections to its ground truth, an edge being
  a pair at distance ``<= radius``; true positives are the matched detections;
* precision = TP / accepted, recall = TP / number of ground-truth persons, after every acceptance.

Instead of solving an assignment problem per accepted detection, the matching is maintained
incrementally. Accepting one detection adds one vertex to its frame's bipartite graph, which raises
the maximum matching by at most one, and it does exactly when an augmenting path starts at the new
detection (Berge; the previous matching was maximum, so any augmenting path must use the new vertex
and, that vertex being free, must start there). One depth-first augmenting-path search from the new
detection (Kuhn's algorithm step) therefore decides whether it is a TP. A detection that finds no
augmenting path is never matched later (augmenting paths only ever start at new detections), so the
matched set only grows. Detections without any ground truth within the radius cannot be matched at
all and skip the search, so the Python-level work scales with the detections near people, not with
all detections; distances are computed vectorised for all (detection, same-frame person) pairs.

Optional ``gt_ignore`` marks persons that should neither be missed nor hit ("don't care"):

* ignored persons are not in the recall denominator and never match;
* the maximum matching is computed over counted persons only, so a detection near both a counted
  and an ignored person counts for the counted one, and the counted matching stays exactly the
  protocol's maximum matching;
* a detection that does not become a TP (no augmenting path to a counted person) but lies within the
  radius of an ignored person is *dropped*: it is neither TP nor FP. Dropped detections are
  **removed from the curve** (the arrays then have one entry per kept detection and
  ``PRCurve.num_dropped`` says how many were removed; ``PRCurve.det_indices`` says which input
  detection each entry is). Removing them never changes the TP count of the others (a detection
  that is never matched can be deleted from the graph without changing any maximum matching).
  Any number of detections may be dropped near one ignored person (duplicates on a don't-care
  person are not penalised).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from detector.data.drow import rphi_to_xy

#: crowdsim's don't-care rule for simulated ground truth: a person hit by fewer laser beams than this is
#: neither a target nor a miss (``gt_ignore``); the bench (``--min-beams``) and the trainer's validation
#: (``--val-min-beams``) share it. 0 is the plain DROW rule (everyone counts).
DEFAULT_MIN_BEAMS = 3

__all__ = ["DEFAULT_MIN_BEAMS", "evaluate_frames", "stack_frames", "EvalResult", "PRCurve", "RadiusResult", "ap_f1_eer", "curve_from_outcomes",
           "evaluate", "precision_recall"]

# ---------------------------------------------------------------------------------------------
# results


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PRCurve:
    """A precision-recall curve, one entry per (kept) detection, highest score first.

    Attributes:
        precisions: (M,) float32, TP / kept detections so far (never NaN).
        recalls: (M,) float32, TP / num_gt (all NaN when num_gt == 0).
        thresholds: (M,) float32, the score of the detection accepted at that step.
        num_gt: number of counted ground-truth persons (recall's denominator).
        det_indices: (M,) int64, the input index of the detection of each entry.
        is_tp: (M,) bool, whether accepting that detection raised its frame's matching.
        num_dropped: detections removed from the curve by ``gt_ignore`` (0 without it).
    """

    precisions: np.ndarray
    recalls: np.ndarray
    thresholds: np.ndarray
    num_gt: int
    det_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    is_tp: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    num_dropped: int = 0

    def __post_init__(self) -> None:
        m = None
        for name in ("precisions", "recalls", "thresholds", "det_indices", "is_tp"):
            a = np.asarray(getattr(self, name))
            if a.ndim != 1:
                raise ValueError(f"PRCurve: field {name!r} must be 1-D, got shape {a.shape}")
            if name in ("precisions", "recalls", "thresholds"):
                a = a.astype(np.float32, copy=False)
                m = a.shape[0] if m is None else m
                if a.shape[0] != m:
                    raise ValueError(f"PRCurve: field {name!r} has length {a.shape[0]}, expected {m}")
            object.__setattr__(self, name, _readonly(a))
        # det_indices / is_tp may be omitted (length 0) for curves built from bare arrays
        for name in ("det_indices", "is_tp"):
            if getattr(self, name).shape[0] not in (0, m):
                raise ValueError(f"PRCurve: field {name!r} has length {getattr(self, name).shape[0]}, "
                                 f"expected {m}")
        if not isinstance(self.num_gt, (int, np.integer)) or self.num_gt < 0:
            raise ValueError(f"PRCurve: field 'num_gt' = {self.num_gt!r}: must be an integer >= 0")
        object.__setattr__(self, "num_gt", int(self.num_gt))

    @property
    def num_dets(self) -> int:
        """Number of entries (kept detections)."""
        return int(self.precisions.shape[0])


def ap_f1_eer(curve: PRCurve) -> tuple[float, float, float]:
    """``(AP, peak-F1, EER)`` of a curve, computed in the curve's float32 as the published code does.

    * AP: trapezoidal area under precision over recall, no interpolation and no (0, 1) end point
      added -- what ``sklearn.metrics.auc(recalls, precisions)`` gives (same formula as
      ``np.trapezoid``, float32 arithmetic). 0 for fewer than two entries.
    * peak-F1: max of ``2PR / (P + R)`` (0 where P + R = 0).
    * EER: the entry where |P - R| is smallest, leading entries with P = 0 (no TP yet) skipped;
      the mean of P and R there. 0 when no detection is a TP.

    No detections (but persons): ``(0.0, 0.0, 0.0)``. No counted persons: recall is undefined and
    all three are NaN.
    """
    if not isinstance(curve, PRCurve):
        raise ValueError(f"ap_f1_eer: expected a PRCurve, got {type(curve).__name__}")
    if curve.num_gt == 0:
        return math.nan, math.nan, math.nan
    p, r = curve.precisions, curve.recalls
    if p.shape[0] == 0:
        return 0.0, 0.0, 0.0
    ap = float((np.diff(r) * (p[1:] + p[:-1]) / 2.0).sum()) if p.shape[0] > 1 else 0.0
    f1 = 2 * p * r / np.maximum(p + r, np.float32(1e-16))
    peak_f1 = float(f1.max())
    nz = np.flatnonzero(p != 0)
    if nz.size == 0:
        eer = 0.0
    else:
        s = int(nz[0])
        i = s + int(np.argmin(np.abs(p[s:] - r[s:])))
        eer = float((p[i] + r[i]) / 2)
    return ap, peak_f1, eer


@dataclass(frozen=True, eq=False)
class RadiusResult:
    """Scores at one association radius. ``precision`` / ``recall`` are the curve's final values."""

    radius: float
    ap: float
    peak_f1: float
    eer: float
    precision: float
    recall: float
    num_gt: int
    num_dets: int
    num_dropped: int
    curve: PRCurve

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)

        return {"radius": float(self.radius), "ap": num(self.ap), "peak_f1": num(self.peak_f1),
                "eer": num(self.eer), "precision": num(self.precision), "recall": num(self.recall),
                "num_gt": self.num_gt, "num_dets": self.num_dets, "num_dropped": self.num_dropped}


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Results of :func:`evaluate` for each radius, in the order given. ``result[0.5]`` looks one up."""

    results: tuple[RadiusResult, ...]

    @property
    def radii(self) -> tuple[float, ...]:
        return tuple(r.radius for r in self.results)

    def __getitem__(self, radius: float) -> RadiusResult:
        for r in self.results:
            if math.isclose(r.radius, radius, rel_tol=0, abs_tol=1e-12):
                return r
        raise KeyError(f"no result for radius {radius!r}; radii are {self.radii}")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """JSON-ready: ``{"0.3": {"ap": ..., "peak_f1": ..., "eer": ..., "precision": ..., "recall": ...,
        "num_gt": ..., "num_dets": ..., "num_dropped": ..., "radius": 0.3}, "0.5": {...}}`` (NaN -> None)."""
        return {f"{r.radius:g}": r.to_dict() for r in self.results}


# ---------------------------------------------------------------------------------------------
# validation and the shared (radius-independent) preparation


def _as_xy(name: str, a, n: int | None) -> np.ndarray:
    a = np.asarray(a)
    if a.size == 0 and a.ndim <= 2:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2), got {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: has {a.shape[0]} rows, expected {n} (one per entry of the other arrays)")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name}: expected real coordinates, got dtype {a.dtype}")
    bad = ~np.isfinite(a)
    if bad.any():
        i, j = (int(t) for t in np.argwhere(bad)[0])
        raise ValueError(f"{name}: non-finite coordinate {a[i, j]!r} at index [{i}, {j}]")
    return a


def _as_1d(name: str, a, n: int, kind: str) -> np.ndarray:
    a = np.asarray(a)
    if a.size == 0 and a.ndim <= 1:
        a = a.reshape(0)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    if a.shape[0] != n:
        raise ValueError(f"{name}: has length {a.shape[0]}, expected {n} (one per entry of the other arrays)")
    if kind == "score":
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{name}: expected real scores, got dtype {a.dtype}")
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{name}: non-finite score {a[i]!r} at index {i}")
    elif kind == "frame":
        if a.size == 0:
            a = a.astype(np.int64)
        if not np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_:
            raise ValueError(f"{name}: expected integer frame ids, got dtype {a.dtype}")
    elif kind == "bool":
        if a.size == 0:
            a = a.astype(bool)
        if a.dtype != np.bool_:
            raise ValueError(f"{name}: expected a boolean mask, got dtype {a.dtype}")
    return a


def _check_radius(radius) -> float:
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.floating, np.integer)) \
            or not math.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius: must be a finite number > 0, got {radius!r}")
    return float(radius)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Everything that does not depend on the radius: order and the near (det, person) pairs."""

    scores: np.ndarray        # (D,) as given
    order: np.ndarray         # (D,) int64, curve order
    rank: np.ndarray          # (D,) int64, rank[order] = arange(D)
    ignore: np.ndarray        # (G,) bool
    num_gt: int               # counted persons
    pair_det: np.ndarray      # (P,) int64
    pair_gt: np.ndarray       # (P,) int64
    pair_dist: np.ndarray     # (P,) float64, all <= max radius


def _prepare(det_xy, det_scores, det_frames, gt_xy, gt_frames, gt_ignore, max_radius: float) -> _Prepared:
    scores = np.asarray(det_scores)
    if scores.size == 0 and scores.ndim <= 1:
        scores = scores.reshape(0)
    if scores.ndim != 1:
        raise ValueError(f"det_scores: expected shape (D,), got {scores.shape}")
    nd = scores.shape[0]
    scores = _as_1d("det_scores", scores, nd, "score")
    det_xy = _as_xy("det_xy", det_xy, nd)
    det_frames = _as_1d("det_frames", det_frames, nd, "frame")
    gt_xy = _as_xy("gt_xy", gt_xy, None)
    ng = gt_xy.shape[0]
    gt_frames = _as_1d("gt_frames", gt_frames, ng, "frame")
    ignore = np.zeros(ng, bool) if gt_ignore is None else _as_1d("gt_ignore", gt_ignore, ng, "bool")

    order = _score_order(scores)
    rank = np.empty(nd, np.int64)
    rank[order] = np.arange(nd)
    dfid, gfid, nf = _dense_frame_ids(det_frames, gt_frames)
    pair_det, pair_gt, pair_dist = _near_pairs(det_xy, dfid, gt_xy, gfid, nf, max_radius)
    return _Prepared(scores=scores, order=order, rank=rank, ignore=ignore, num_gt=int((~ignore).sum()),
                     pair_det=pair_det, pair_gt=pair_gt, pair_dist=pair_dist)


def _score_order(scores: np.ndarray) -> np.ndarray:
    """Highest score first; among exact ties the larger index first.

    That is the reversal of a stable ascending sort, the published order (golden_eval.npz pins it
    down). For float32 scores the (score, index) pair is packed into one unique uint64 key, which
    an unstable (much faster) sort orders the same way; -0.0 is folded into +0.0 first so that the
    two still tie, as they compare equal.
    """
    n = scores.shape[0]
    if scores.dtype == np.float32 and n < 2**32:
        u = (scores + np.float32(0.0)).view(np.uint32)
        # IEEE order -> unsigned order: flip all bits of negatives, set the sign bit of positives
        key = np.where(u >> np.uint32(31), ~u, u | np.uint32(0x80000000)).astype(np.uint64)
        key = (key << np.uint64(32)) | np.arange(n, dtype=np.uint64)
        key.sort()
        return (key & np.uint64(0xFFFFFFFF)).astype(np.int64)[::-1].copy()
    return np.argsort(scores, kind="stable")[::-1].astype(np.int64)


def _dense_frame_ids(det_frames: np.ndarray, gt_frames: np.ndarray):
    """Frame ids mapped to 0..nf-1 (offsets when the ids are compact, else their rank)."""
    both = np.concatenate([det_frames.astype(np.int64), gt_frames.astype(np.int64)])
    if both.size == 0:
        return both[:0], both[:0], 0
    lo, hi = int(both.min()), int(both.max())
    if hi - lo < 4 * both.size + 1024:
        inv, nf = both - lo, hi - lo + 1
    else:
        _, inv = np.unique(both, return_inverse=True)
        nf = int(inv.max()) + 1
    return inv[: det_frames.shape[0]], inv[det_frames.shape[0]:], nf


def _near_pairs(det_xy, dfid, gt_xy, gfid, nf: int, max_radius: float):
    """All (detection, same-frame person) pairs at distance <= max_radius, with the distance.

    Distances in float64 as ``sqrt(dx^2 + dy^2)`` (what ``scipy.spatial.distance.cdist`` gives).
    Vectorised by "slot": persons are grouped by frame, and pass ``j`` pairs every detection whose
    frame has more than ``j`` persons with that frame's ``j``-th person. Detections are sorted by
    their frame's person count, so pass ``j`` works on a prefix: the total work is the number of
    same-frame pairs and the Python loop runs max(persons per frame) times.
    """
    nd = dfid.shape[0]
    gsorted = np.argsort(gfid, kind="stable")
    gcount = np.bincount(gfid, minlength=nf)
    gstart = np.concatenate([[0], np.cumsum(gcount)[:-1]]).astype(np.int64)
    gx, gy = gt_xy[gsorted, 0].astype(np.float64), gt_xy[gsorted, 1].astype(np.float64)
    cnt = gcount[dfid]
    by = np.argsort(-cnt, kind="stable")
    cs = cnt[by]
    base = gstart[dfid[by]]
    dx, dy = det_xy[by, 0].astype(np.float64), det_xy[by, 1].astype(np.float64)
    slots = int(cs[0]) if nd else 0
    nact = np.searchsorted(-cs, -np.arange(slots), side="left")     # detections with cs > j
    pd, pg, pz = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros(0, np.float64)]
    for j in range(slots):
        m = int(nact[j])
        k = base[:m] + j
        a = dx[:m] - gx[k]
        b = dy[:m] - gy[k]
        dist = np.sqrt(a * a + b * b)
        near = np.flatnonzero(dist <= max_radius)
        pd.append(by[near])
        pg.append(gsorted[k[near]])
        pz.append(dist[near])
    return np.concatenate(pd), np.concatenate(pg), np.concatenate(pz)


# ---------------------------------------------------------------------------------------------
# incremental maximum matching


def _augment(a0: int, adj: list, match: list) -> bool:
    """Search an augmenting path from the new (free) detection ``a0``; apply it if found.

    ``adj[a]`` lists the person ids near detection ``a`` (positions in acceptance order),
    ``match[g]`` is the detection matched to person ``g`` or -1. Iterative DFS (no recursion
    limit), each person visited at most once per search: O(edges of the frame).
    """
    visited = set()
    dets = [a0]        # the alternating path's detections
    via = []           # via[k]: the person leading from dets[k] to dets[k + 1]
    pos = [0]          # next neighbour to try, per detection on the path
    while dets:
        a = dets[-1]
        nb = adj[a]
        i = pos[-1]
        while i < len(nb):
            g = nb[i]
            i += 1
            if g in visited:
                continue
            visited.add(g)
            m = match[g]
            if m < 0:
                # free person: flip the path d0-g1-d1-g2-...-dk-g
                via.append(g)
                for dd, gg in zip(dets, via):
                    match[gg] = dd
                return True
            pos[-1] = i
            dets.append(m)
            via.append(g)
            pos.append(0)
            break
        else:
            dets.pop()
            pos.pop()
            if via:
                via.pop()
    return False


def _curve(prep: _Prepared, radius: float) -> PRCurve:
    nd = prep.order.shape[0]
    within = prep.pair_dist <= radius
    ign_pair = prep.ignore[prep.pair_gt]
    counted = within & ~ign_pair
    near_ignored = np.zeros(nd, bool)
    near_ignored[prep.pair_det[within & ign_pair]] = True

    # counted edges grouped by detection, detections in acceptance order
    cd, cg = prep.pair_det[counted], prep.pair_gt[counted]
    srt = np.lexsort((cg, prep.rank[cd]))
    cd, cg = cd[srt], cg[srt]
    is_tp = np.zeros(nd, bool)
    if cd.size:
        first = np.flatnonzero(np.r_[True, cd[1:] != cd[:-1]])
        bounds = np.r_[first, cd.size].tolist()
        act = cd[first]                      # active detections, in acceptance order
        glist = cg.tolist()
        adj = [glist[bounds[k]:bounds[k + 1]] for k in range(len(first))]
        match = [-1] * prep.ignore.shape[0]
        tp_pos = []
        # Frames are independent, and one global walk in acceptance order visits each frame's
        # detections in its own order; the person ids are global, so no per-frame state is needed.
        for a, nb in enumerate(adj):
            for g in nb:                     # fast path: a free person within the radius
                if match[g] < 0:
                    match[g] = a
                    tp_pos.append(a)
                    break
            else:
                if _augment(a, adj, match):
                    tp_pos.append(a)
        is_tp[act[tp_pos]] = True

    dropped = near_ignored & ~is_tp
    ordk = prep.order[~dropped[prep.order]]
    return curve_from_outcomes(is_tp[ordk], prep.scores[ordk].astype(np.float32), prep.num_gt, det_indices=ordk,
                               num_dropped=int(dropped.sum()))


def curve_from_outcomes(is_tp: np.ndarray, thresholds: np.ndarray, num_gt: int, **fields: Any) -> PRCurve:
    """The curve of kept detections already in acceptance order, from whether each is a true positive:
    precision TP / accepted and recall TP / ``num_gt`` after each (float32, NaN recall without persons).
    ``fields``: the other :class:`PRCurve` fields (``det_indices``, ``num_dropped``)."""
    tp = np.cumsum(is_tp)
    n = np.arange(1, tp.shape[0] + 1)
    precisions = (tp / n).astype(np.float32) if n.size else np.zeros(0, np.float32)
    recalls = (tp / num_gt).astype(np.float32) if num_gt else np.full(n.shape[0], np.nan, np.float32)
    return PRCurve(precisions=precisions, recalls=recalls, thresholds=thresholds, num_gt=num_gt, is_tp=is_tp,
                   **fields)


# ---------------------------------------------------------------------------------------------
# public entry points


def precision_recall(det_xy, det_scores, det_frames, gt_xy, gt_frames, radius: float,
                     gt_ignore=None) -> PRCurve:
    """The DROW precision-recall curve at one association radius.

    Args:
        det_xy: (D, 2) detection positions in metres (any frame of reference shared with gt_xy).
        det_scores: (D,) detection scores; higher is more confident.
        det_frames: (D,) integer frame ids of the detections.
        gt_xy: (G, 2) ground-truth person positions.
        gt_frames: (G,) integer frame ids of the persons.
        radius: association radius in metres; a detection and a person may match when their
            distance is ``<= radius``.
        gt_ignore: optional (G,) bool, True for persons that are neither counted nor missed
            (see the module docstring).

    Returns:
        A :class:`PRCurve`. Without ``gt_ignore`` it has one entry per detection and equals the
        published ``get_precision_recall`` output (float32).

    Raises:
        ValueError: mismatched lengths or shapes, non-finite coordinates or scores (naming the
        array and the index), non-integer frame ids, a bad radius.
    """
    radius = _check_radius(radius)
    return _curve(_prepare(det_xy, det_scores, det_frames, gt_xy, gt_frames, gt_ignore, radius), radius)


def evaluate(det_xy, det_scores, det_frames, gt_xy, gt_frames, radii: Sequence[float] = (0.3, 0.5),
             gt_ignore=None) -> EvalResult:
    """AP, peak-F1, EER and final precision / recall at each radius (the paper reports 0.3 and 0.5).

    Inputs as :func:`precision_recall`; the inputs are validated and the (detection, person)
    distances computed once for all radii.
    """
    if isinstance(radii, (int, float)):
        radii = (radii,)
    radii = tuple(_check_radius(r) for r in radii)
    if not radii:
        raise ValueError("radii: must name at least one radius")
    prep = _prepare(det_xy, det_scores, det_frames, gt_xy, gt_frames, gt_ignore, max(radii))
    out = []
    for r in radii:
        c = _curve(prep, r)
        ap, f1, eer = ap_f1_eer(c)
        out.append(RadiusResult(
            radius=r, ap=ap, peak_f1=f1, eer=eer,
            precision=float(c.precisions[-1]) if c.num_dets else math.nan,
            recall=float(c.recalls[-1]) if c.num_dets else (0.0 if c.num_gt else math.nan),
            num_gt=c.num_gt, num_dets=c.num_dets, num_dropped=c.num_dropped, curve=c))
    return EvalResult(results=tuple(out))


def stack_frames(frames: Iterable[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """The per-frame results ``[(dets_xy (K, 2), dets_cls (K,), persons_xy (P, 2)[, ignore (P,) bool]), ...]``
    stacked into :func:`evaluate`'s and :func:`precision_recall`'s arrays: ``(det_xy, det_scores, det_frames,
    gt_xy, gt_frames, gt_ignore)``, frame ``f`` being the ``f``-th item, float64 and int64; ``gt_ignore`` is
    None when no person is marked (a frame without a mask counts every person)."""
    dxy, dsc, dfr, gxy, gfr, gig = [], [], [], [], [], []
    any_ignore = False
    for f, (xy, cls, g, *rest) in enumerate(frames):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        dxy.append(xy)
        dsc.append(np.asarray(cls, dtype=np.float64).reshape(-1))
        dfr.append(np.full(len(xy), f, dtype=np.int64))
        g = np.asarray(g, dtype=np.float64).reshape(-1, 2)
        gxy.append(g)
        gfr.append(np.full(len(g), f, dtype=np.int64))
        ig = np.zeros(len(g), dtype=bool) if not rest or rest[0] is None else np.asarray(rest[0], dtype=bool)
        if ig.shape != (len(g),):
            raise ValueError(f"frame {f}: ignore mask of shape {ig.shape} for {len(g)} persons")
        any_ignore |= bool(ig.any())
        gig.append(ig)

    def cat(parts, shape, dtype=np.float64):
        return np.concatenate(parts) if parts else np.zeros(shape, dtype=dtype)

    return (cat(dxy, (0, 2)), cat(dsc, (0,)), cat(dfr, (0,), np.int64), cat(gxy, (0, 2)), cat(gfr, (0,), np.int64),
            cat(gig, (0,), bool) if any_ignore else None)


def evaluate_frames(frames: Iterable[tuple[np.ndarray, ...]],
                    radii: Sequence[float] = (0.3, 0.5)) -> EvalResult:
    """DROW evaluation of ``[(dets_xy (K, 2), dets_cls (K,), persons (P, 2) as (r, phi)[, ignore (P,) bool]),
    ...]``, one per frame, the persons in DROW's polar form (:func:`stack_frames` takes them in ``(x, y)``);
    ``ignore`` marks don't-care persons (:func:`evaluate`'s ``gt_ignore``; a frame without it counts every
    person)."""
    try:
        arrays = stack_frames((xy, cls, rphi_to_xy(persons), *rest) for xy, cls, persons, *rest in frames)
    except ValueError as e:
        raise ValueError(f"evaluate_frames: {e}") from None
    *stacked, gt_ignore = arrays
    return evaluate(*stacked, radii=radii, gt_ignore=gt_ignore)
