"""Where and why a detector fails: the bench's scores broken down by what the simulator knows exactly.

No network runs again: every breakdown re-scores the detections the bench already has.

* :func:`person_table`: every scored person of a data set (in :class:`benchmarks.bench.scoring.ScoredTruth`'s
  order) with its attributes: distance from the scanner, beams on it, the share of its legs occluded along the
  beams (:mod:`crowdsim.sensor.occlusion`), speed, walking or standing, in a group or alone, and, per stride,
  how far it moved (world frame) since the previous scan of its stream and whether the robot moved between
  them. Walking-aid and wheelchair users are not persons (DROW's person protocol), so they are in no bin.
* :data:`ATTRIBUTES`: the bins. For every (data, stride, method) and bin, :func:`breakdown` gives

  - **recall at the method's peak-F1 threshold** (the score threshold where its 0.5 m F1 peaks on the whole
    data set): the bin's counted persons that a maximum matching of the detections above the threshold to
    the bin's persons (0.5 m) reaches, over the bin's counted persons;
  - **AP0.5** of the bin: the DROW protocol with every person outside the bin don't-care (a detection on one
    of them is neither right nor wrong, :mod:`detector.eval.evaluation`); for the distance bins, as COCO does
    for its size ranges, unmatched detections outside the bin's distance range are left out too;

  each with its 95 % bootstrap interval over recordings, on the bench's own resamples
  (:mod:`detector.eval.intervals`).
* :func:`false_positive_causes`: every false positive above the peak-F1 threshold, by what the beams around it
  hit: a person's leg (the detection is beyond 0.5 m from that person), a walking aid or wheelchair, the static
  map (walls, furniture, pillars), or nothing (no return: through glass, or dark, far or open space). The
  robot's own body is never in its scans, so it is no cause.
* :func:`detection_rows`: every scored detection and every ground-truth person with these attributes, for
  ``--detections FILE`` (Parquet, :mod:`benchmarks.bench.outputs`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from benchmarks.bench.methods import Detections
from benchmarks.bench.scoring import Dataset, Result, detection_recordings
from crowdsim.sensor.ground_truth import AgentClass, Part, ReturnCause
from detector.eval.evaluation import PRCurve, ap_f1_eer, curve_from_outcomes, evaluate, stack_frames
from detector.eval.intervals import bootstrap_scores, percentile_interval

#: the association radius of the breakdowns (m): the paper's main one
RADIUS = 0.5
#: the robot moved between two scans of a stream when its scanner moved more than this (m) or turned more than
#: :data:`ROBOT_STILL_RAD`: above the odometry's noise floor (0.3 cm a scan in DROW, REALISM.md)
ROBOT_STILL_M = 0.01
ROBOT_STILL_RAD = 0.01
#: a person walks slower than this: standing (m/s); crowdsim's standing persons drift back to their anchor below it
STANDING_SPEED = 0.1
#: the beams around a detection that say what it fired on: within this lateral distance of its bearing and,
#: for returns, within :data:`RADIUS` of it (about one person's footprint)
FOOTPRINT_M = 0.3

FP_CAUSES = ("person beyond 0.5 m", "walking aid or wheelchair", "wall or furniture", "no return (glass)",
             "no return (dark, far or open)")


@dataclass(frozen=True)
class Attribute:
    """One way of binning the persons: ``edges`` (numeric, bins ``[e_i, e_i+1)``) or ``labels`` (categories)."""

    key: str
    title: str
    edges: tuple[float, ...] | None = None
    labels: tuple[str, ...] | None = None
    per_stride: bool = False

    def bin_names(self) -> list[str]:
        if self.labels is not None:
            return list(self.labels)
        e = self.edges
        fmt = lambda v: f"{v:g}"                                           # noqa: E731
        return [f"[{fmt(a)}, {fmt(b)})" if math.isfinite(b) else f">= {fmt(a)}" for a, b in zip(e[:-1], e[1:])]


ATTRIBUTES = (
    Attribute("distance", "distance from the scanner (m)", edges=(0.0, 2.0, 4.0, 6.0, 8.0, 10.0, math.inf)),
    Attribute("beams", "beams on the person", edges=(0.0, 5.0, 10.0, 20.0, math.inf)),
    Attribute("occluded", "share of the legs occluded along the beams",
              labels=("none", "up to 25 %", "25-50 %", "over 50 %")),
    Attribute("speed", "speed (m/s)", labels=("standing", "walking < 0.8", "walking 0.8-1.2", "walking >= 1.2")),
    Attribute("group", "company", labels=("alone", "in a group")),
    Attribute("motion", "moved since the stream's previous scan (m)",
              edges=(0.0, 0.05, 0.1, 0.2, 0.4, math.inf), per_stride=True),
    Attribute("robot", "the robot between the two scans", labels=("parked", "moving"), per_stride=True),
)
BY_KEY = {a.key: a for a in ATTRIBUTES}


# ----------------------------------------------------------------------------------------------
# the persons and their attributes
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PersonTable:
    """Every scored person of a data set, ``(P,)`` arrays in :class:`ScoredTruth` order (NaN: not known).

    ``motion`` and ``robot_moving`` are ``{stride: (P,)}``; ``robot_moving`` is 1.0 / 0.0 / NaN.
    """

    recording: np.ndarray
    frame: np.ndarray
    row: np.ndarray
    person_id: np.ndarray
    r: np.ndarray
    phi: np.ndarray
    counted: np.ndarray
    beams: np.ndarray
    occluded: np.ndarray
    speed: np.ndarray
    walking: np.ndarray
    group: np.ndarray
    motion: dict
    robot_moving: dict

    @property
    def num_persons(self) -> int:
        return int(self.r.shape[0])


def person_table(data: Dataset, strides: Sequence[int]) -> PersonTable:
    """The attributes of every scored person of ``data`` (see the module docstring)."""
    cols: dict[str, list] = {k: [] for k in ("recording", "frame", "row", "id", "rphi", "beams", "occluded", "speed",
                                             "walking", "group")}
    motion = {s: [] for s in strides}
    robot = {s: [] for s in strides}
    frame = 0
    for k, seq in enumerate(data.seqs):
        truth = seq.truth
        lookup = {}
        if truth is not None:
            lookup = {(int(s), int(i)): xy for s, i, xy in zip(truth.person_seq, truth.person_id, truth.person_xy)}
        for a, row in enumerate(seq.annotated_rows.tolist()):
            p = np.asarray(seq.persons[a], np.float64).reshape(-1, 2)
            n = len(p)
            cols["recording"].append(np.full(n, k))
            cols["frame"].append(np.full(n, frame))
            cols["row"].append(np.full(n, row))
            cols["rphi"].append(p)
            cols["beams"].append(np.full(n, np.nan) if seq.beams is None else np.asarray(seq.beams[a], np.float64))
            attrs = truth.attrs[a] if truth is not None and truth.attrs is not None else None
            if attrs is None:
                for key in ("occluded", "speed", "walking", "group", "id"):
                    cols[key].append(np.full(n, np.nan))
            else:
                cols["id"].append(attrs["id"].astype(np.float64))
                cols["occluded"].append(attrs["occluded"].astype(np.float64))
                cols["speed"].append(np.hypot(*attrs["velocity"].T) if n else np.zeros(0))
                cols["walking"].append(attrs["walking"].astype(np.float64))
                cols["group"].append(attrs["group"].astype(np.float64))
            for s in strides:
                motion[s].append(_motion(seq, truth, attrs, row, s, lookup, n))
                robot[s].append(np.full(n, _robot_moving(seq, truth, row, s)))
            frame += 1
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)             # noqa: E731
    rphi = np.concatenate(cols["rphi"]) if cols["rphi"] else np.zeros((0, 2))
    counted = ~np.concatenate(data.gt.ignore) if data.gt.ignore else np.zeros(0, bool)
    return PersonTable(cat(cols["recording"]).astype(np.int64), cat(cols["frame"]).astype(np.int64),
                       cat(cols["row"]).astype(np.int64), cat(cols["id"]), rphi[:, 0], rphi[:, 1], counted,
                       cat(cols["beams"]), cat(cols["occluded"]), cat(cols["speed"]), cat(cols["walking"]),
                       cat(cols["group"]), {s: cat(v) for s, v in motion.items()},
                       {s: cat(v) for s, v in robot.items()})


def _motion(seq, truth, attrs, row: int, stride: int, lookup: dict, n: int) -> np.ndarray:
    """How far each person of scored row ``row`` moved since row ``row - stride`` (world frame); NaN where that
    scan does not show them (they came into view) or the truth is not known."""
    if attrs is None or row - stride < 0:
        return np.full(n, np.nan)
    prev_seq = int(seq.seqs[row - stride])
    out = np.full(n, np.nan)
    for j, (pid, xy) in enumerate(zip(attrs["id"].tolist(), attrs["xy"])):
        before = lookup.get((prev_seq, int(pid)))
        if before is not None:
            out[j] = float(np.hypot(*(xy - before)))
    return out


def _robot_moving(seq, truth, row: int, stride: int) -> float:
    if truth is None or row - stride < 0:
        return math.nan
    a, b = truth.scanner_pose[row - stride], truth.scanner_pose[row]
    turn = abs((b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi)
    return float(np.hypot(*(b[:2] - a[:2])) > ROBOT_STILL_M or turn > ROBOT_STILL_RAD)


def bin_index(table: PersonTable, attr: Attribute, stride: int) -> np.ndarray:
    """``(P,)`` int: the bin of every person for ``attr`` (-1: in none, its value unknown)."""
    if attr.key == "distance":
        v = table.r
    elif attr.key == "beams":
        v = table.beams
    elif attr.key == "motion":
        v = table.motion[stride]
    elif attr.key == "occluded":
        o = table.occluded
        out = np.select([o == 0, o <= 0.25, o <= 0.5, o <= 1.0], [0, 1, 2, 3], -1)
        return np.where(np.isnan(o), -1, out)
    elif attr.key == "speed":
        w, s = table.walking, table.speed
        out = np.select([(w == 0) | (s < STANDING_SPEED), s < 0.8, s < 1.2, s >= 1.2], [0, 1, 2, 3], -1)
        return np.where(np.isnan(w) | np.isnan(s), -1, out)
    elif attr.key == "group":
        g = table.group
        return np.where(np.isnan(g), -1, (g >= 0).astype(np.int64))
    elif attr.key == "robot":
        m = table.robot_moving[stride]
        return np.where(np.isnan(m), -1, m).astype(np.int64)
    else:
        raise KeyError(attr.key)
    idx = np.searchsorted(np.asarray(attr.edges), v, side="right") - 1
    return np.where(np.isfinite(v) & (idx >= 0) & (idx < len(attr.edges) - 1), idx, -1).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# scores by bin
# ----------------------------------------------------------------------------------------------
def peak_f1_threshold(curve: PRCurve) -> float:
    """The score threshold where the curve's F1 peaks (the first such entry); NaN without detections."""
    if curve.num_dets == 0 or curve.num_gt == 0:
        return math.nan
    p, r = curve.precisions, curve.recalls
    f1 = 2 * p * r / np.maximum(p + r, np.float32(1e-16))
    return float(curve.thresholds[int(np.argmax(f1))])


@dataclass(frozen=True, eq=False)
class _Stacked:
    """A result's detections and its data set's persons, stacked once for :func:`evaluate`."""

    det_xy: np.ndarray
    det_scores: np.ndarray
    det_frames: np.ndarray
    gt_xy: np.ndarray
    gt_frames: np.ndarray
    det_group: np.ndarray
    det_range: np.ndarray


def _stack(dets: Detections, data: Dataset) -> _Stacked:
    from detector.data.drow import rphi_to_xy

    frames = ((xy, cls, rphi_to_xy(p)) for xy, cls, p in zip(dets.xy, dets.cls, data.gt.persons))
    dxy, dsc, dfr, gxy, gfr, _ = stack_frames(frames)
    return _Stacked(dxy, dsc, dfr, gxy, gfr, detection_recordings(dets, data.gt.recording), np.hypot(*dxy.T))


def _bin_curve(st: _Stacked, ignore: np.ndarray, drop_outside: tuple[float, float] | None) -> PRCurve:
    """The DROW curve at :data:`RADIUS` with ``ignore`` don't-care; with ``drop_outside = (lo, hi)`` unmatched
    detections whose range lies outside ``[lo, hi)`` are left out."""
    c = evaluate(st.det_xy, st.det_scores, st.det_frames, st.gt_xy, st.gt_frames, radii=(RADIUS,),
                 gt_ignore=ignore)[RADIUS].curve
    if drop_outside is None or c.num_dets == 0:
        return c
    r = st.det_range[c.det_indices]
    keep = c.is_tp | ((r >= drop_outside[0]) & (r < drop_outside[1]))
    return curve_from_outcomes(c.is_tp[keep], c.thresholds[keep], c.num_gt, det_indices=c.det_indices[keep],
                               num_dropped=c.num_dropped + int((~keep).sum()))


def _recall_at(curve: PRCurve, threshold: float) -> tuple[float, np.ndarray]:
    """Recall at ``threshold`` and the mask of the curve's entries that are TPs above it."""
    if curve.num_gt == 0:
        return math.nan, np.zeros(curve.num_dets, bool)
    hit = curve.is_tp & (curve.thresholds >= np.float32(threshold)) if math.isfinite(threshold) else \
        np.zeros(curve.num_dets, bool)
    return float(hit.sum()) / curve.num_gt, hit


@dataclass(frozen=True)
class BinScore:
    """One bin of one result: its counted persons, recall at the peak-F1 threshold and AP0.5, with intervals."""

    attribute: str
    bin: str
    persons: int
    recall: float
    recall_lo: float
    recall_hi: float
    ap: float
    ap_lo: float
    ap_hi: float


def breakdown(result: Result, data: Dataset, table: PersonTable, counts: np.ndarray | None,
              cache: dict | None = None) -> tuple[float, list[BinScore]]:
    """The peak-F1 threshold of ``result`` and its :class:`BinScore` rows, every attribute the data set knows.

    ``counts``: the bench's ``(B, G)`` resample counts of the data set's recordings (None: no intervals).
    ``cache``: shared between results of one data set; a stateless detector's detections are scored once for
    the bins that do not depend on the stride.
    """
    cache = {} if cache is None else cache
    threshold = peak_f1_threshold(result.scores[RADIUS].curve)
    st = cache.get(("stack", id(result.detections)))
    if st is None:
        st = cache[("stack", id(result.detections))] = _stack(result.detections, data)
    base_ignore = ~table.counted
    rows = []
    for attr in ATTRIBUTES:
        idx = bin_index(table, attr, result.stride)
        if not (idx >= 0).any():
            continue                                     # not known for this data set (real DROW: only distance)
        for b, name in enumerate(attr.bin_names()):
            key = (id(result.detections), attr.key, b, result.stride if attr.per_stride else None)
            got = cache.get(key)
            if got is None:
                inside = idx == b
                drop = (attr.edges[b], attr.edges[b + 1]) if attr.key == "distance" else None
                curve = _bin_curve(st, base_ignore | ~inside, drop)
                counted = np.bincount(table.recording[inside & table.counted], minlength=data.gt.num_recordings)
                got = cache[key] = _bin_score(attr.key, name, curve, threshold, st.det_group, counted, counts)
            rows.append(got)
    return threshold, rows


def _bin_score(attr: str, name: str, curve: PRCurve, threshold: float, det_group: np.ndarray,
               counted: np.ndarray, counts: np.ndarray | None) -> BinScore:
    recall, hit = _recall_at(curve, threshold)
    ap = ap_f1_eer(curve)[0]
    nan = math.nan
    r_lo = r_hi = a_lo = a_hi = nan
    if counts is not None and curve.num_gt:
        group = det_group[curve.det_indices]
        tp = np.bincount(group[hit], minlength=counted.shape[0]).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            rs = (counts @ tp) / (counts @ counted)
        iv = percentile_interval(recall, rs)
        r_lo, r_hi = iv.lo, iv.hi
        iv = percentile_interval(ap, bootstrap_scores(curve, det_group, counted, counts)[:, 0])
        a_lo, a_hi = iv.lo, iv.hi
    return BinScore(attr, name, int(curve.num_gt), recall, r_lo, r_hi, ap, a_lo, a_hi)


# ----------------------------------------------------------------------------------------------
# false positives, by what the beams around them hit
# ----------------------------------------------------------------------------------------------
def false_positives(result: Result, threshold: float) -> np.ndarray:
    """Input indices of the detections that are false positives above ``threshold`` (0.5 m, don't-care dropped)."""
    c = result.scores[RADIUS].curve
    if not math.isfinite(threshold):
        return np.zeros(0, np.int64)
    return c.det_indices[~c.is_tp & (c.thresholds >= np.float32(threshold))]


def fp_cause(seq, row: int, xy: np.ndarray, beam_angles: np.ndarray) -> int:
    """The index in :data:`FP_CAUSES` of what the beams around a detection at ``xy`` (laser frame) of scan ``row``
    hit: of the returns within :data:`RADIUS` of it, the most common kind; with none, the most common reason
    the beams within :data:`FOOTPRINT_M` of its bearing brought nothing back. -1 without the simulator's truth."""
    truth = seq.truth
    if truth is None:
        return -1
    r_d, phi_d = float(np.hypot(*xy)), float(np.arctan2(xy[1], xy[0]))
    half = math.atan2(FOOTPRINT_M, max(r_d, 1e-3))
    beams = np.flatnonzero(np.abs(beam_angles - phi_d) <= half)
    if beams.size == 0:
        return len(FP_CAUSES) - 1
    ret = truth.beam_return[row, beams] == int(ReturnCause.RETURNED)
    rng = seq.scans[row, beams].astype(np.float64)
    pts = np.stack([rng * np.cos(beam_angles[beams]), rng * np.sin(beam_angles[beams])], axis=1)
    near = ret & (np.hypot(*(pts - xy).T) <= RADIUS)
    if near.any():
        votes = np.zeros(3, np.int64)
        for obj, part in zip(truth.beam_object[row, beams[near]].tolist(), truth.beam_part[row, beams[near]].tolist()):
            cls = truth.agent_class.get(obj)
            if part == int(Part.AID) or cls in (int(AgentClass.WALKER), int(AgentClass.WHEELCHAIR)):
                votes[1] += 1
            elif cls == int(AgentClass.PERSON):
                votes[0] += 1
            else:
                votes[2] += 1
        return int(np.argmax(votes))
    causes = truth.beam_return[row, beams[~ret]]
    glass = int((causes == int(ReturnCause.GLASS)).sum())
    return 3 if glass * 2 > causes.size else 4


def false_positive_causes(result: Result, data: Dataset, threshold: float, beam_angles: np.ndarray) -> np.ndarray:
    """``(len(FP_CAUSES),)`` int64: the result's false positives above ``threshold`` by :func:`fp_cause` (all
    zeros without the simulator's truth)."""
    out = np.zeros(len(FP_CAUSES), np.int64)
    fps = false_positives(result, threshold)
    if not fps.size:
        return out
    where = _det_locations(result.detections, data)
    for i in fps.tolist():
        k, a, j, f = where[i]
        seq = data.seqs[k]
        c = fp_cause(seq, int(seq.annotated_rows[a]), result.detections.xy[f][j], beam_angles)
        if c >= 0:
            out[c] += 1
    return out


def _det_locations(dets: Detections, data: Dataset) -> list[tuple[int, int, int, int]]:
    """For every input detection: (recording, its scored scan's index in that recording, the detection's index in
    its scan, the scored scan's index in the data set)."""
    out = []
    f = 0
    for k, seq in enumerate(data.seqs):
        for a in range(len(seq.annotated_rows)):
            out += [(k, a, j, f) for j in range(len(dets.xy[f]))]
            f += 1
    return out


# ----------------------------------------------------------------------------------------------
# every detection and every person, for --detections
# ----------------------------------------------------------------------------------------------
def detection_rows(result: Result, data: Dataset, table: PersonTable, threshold: float,
                   beam_angles: np.ndarray) -> dict[str, list]:
    """Columns (equal-length lists, None where a field does not apply) of one result's scored detections and its
    data set's persons, for ``--detections``:

    * every detection: its position, score, whether the protocol (0.5 m) counts it a true positive (None: dropped
      near a don't-care person), whether it is above the peak-F1 threshold, and a false positive's cause;
    * every person: its attributes (:class:`PersonTable`), whether it counts, and ``detected``: matched by a
      detection above the threshold in the frame's minimum-distance maximum matching (0.5 m) to its counted
      persons. (The breakdown's recall of a bin is the maximum matching *within* the bin, which can match one
      person more in a frame where one detection lies within 0.5 m of two persons of different bins.)
    """
    from scipy.optimize import linear_sum_assignment

    dets = result.detections
    curve = result.scores[RADIUS].curve
    tp = np.full(sum(len(x) for x in dets.xy), None, dtype=object)
    tp[curve.det_indices] = curve.is_tp
    where = _det_locations(dets, data)
    cols: dict[str, list] = {k: [] for k in ROW_COLUMNS}

    def add(**kw):
        for k in ROW_COLUMNS:
            cols[k].append(kw.get(k))

    base = dict(data=data.name, stride=result.stride, method=result.method.name,
                threshold=None if not math.isfinite(threshold) else threshold)
    above = lambda s: bool(math.isfinite(threshold) and np.float32(s) >= np.float32(threshold))  # noqa: E731
    for i, (k, a, j, f) in enumerate(where):
        seq = data.seqs[k]
        row = int(seq.annotated_rows[a])
        xy = dets.xy[f][j]
        score = float(dets.cls[f][j])
        cause = None
        if tp[i] is False and above(score):
            c = fp_cause(seq, row, xy, beam_angles)
            cause = FP_CAUSES[c] if c >= 0 else None
        add(**base, kind="detection", recording=seq.name, row=row, seq=int(seq.seqs[row]), x=float(xy[0]),
            y=float(xy[1]), r=float(np.hypot(*xy)), phi=float(np.arctan2(xy[1], xy[0])), score=score,
            true_positive=None if tp[i] is None else bool(tp[i]), above_threshold=above(score), fp_cause=cause)
    detected = np.zeros(table.num_persons, bool)
    gxy = np.stack([table.r * np.cos(table.phi), table.r * np.sin(table.phi)], axis=1)
    for f in range(data.gt.num_frames):
        ps = np.flatnonzero((table.frame == f) & table.counted)
        if not ps.size or not len(dets.xy[f]):
            continue
        keep = np.array([above(s) for s in dets.cls[f]], bool)
        if not keep.any():
            continue
        d = np.hypot(*(dets.xy[f][keep][:, None, :] - gxy[ps][None, :, :]).transpose(2, 0, 1))
        cost = np.where(d <= RADIUS, d, 1e6)
        rr, cc = linear_sum_assignment(cost)
        detected[ps[cc[cost[rr, cc] <= RADIUS]]] = True
    for i in range(table.num_persons):
        seq = data.seqs[int(table.recording[i])]
        row = int(table.row[i])
        num = lambda v: None if not np.isfinite(v) else float(v)                              # noqa: E731
        add(**base, kind="person", recording=seq.name, row=row, seq=int(seq.seqs[row]),
            x=float(gxy[i, 0]), y=float(gxy[i, 1]), r=float(table.r[i]), phi=float(table.phi[i]),
            counted=bool(table.counted[i]), detected=bool(detected[i]),
            person_id=None if np.isnan(table.person_id[i]) else int(table.person_id[i]),
            beams=None if np.isnan(table.beams[i]) else int(table.beams[i]), occluded=num(table.occluded[i]),
            speed=num(table.speed[i]), walking=None if np.isnan(table.walking[i]) else bool(table.walking[i]),
            in_group=None if np.isnan(table.group[i]) else bool(table.group[i] >= 0),
            motion=num(table.motion[result.stride][i]),
            robot_moving=None if np.isnan(table.robot_moving[result.stride][i])
            else bool(table.robot_moving[result.stride][i]))
    return cols


#: the columns of :func:`detection_rows`, in the Parquet file's order
ROW_COLUMNS = ("kind", "data", "stride", "method", "recording", "row", "seq", "x", "y", "r", "phi", "score",
               "threshold", "true_positive", "above_threshold", "fp_cause", "person_id", "counted", "detected",
               "beams", "occluded", "speed", "walking", "in_group", "motion", "robot_moving")
