"""Where and why a detector fails: scores broken down by what the simulator knows exactly (numpy only).

No network runs again: every breakdown re-scores detections already made, one list per scored scan, against the
recordings they were scored on (``crowdsim-bench`` and ``crowdsim-eval`` on simulated folders). A recording here
is any :class:`detector.eval.streaming.AnnotatedRecording` with ``beams`` (per scored scan, or None) and
``truth`` (a :class:`detector.data.sidecar.SceneTruth`, or None: then only distance is known).

* :func:`person_table`: every scored person (scan by scan, recording by recording) with its attributes: distance from the scanner, beams on it, the share of its legs occluded along the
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

  each with its 95 % bootstrap interval over recordings, on the caller's resamples
  (:func:`detector.eval.intervals.resample_counts`).
* :func:`false_positive_causes`: every false positive above the peak-F1 threshold, by what the beams around it
  hit: a person's leg (the detection is beyond 0.5 m from that person), a walking aid or wheelchair, the static
  map (walls, furniture, pillars), or nothing (no return: through glass, or dark, far or open space). The
  robot's own body is never in its scans, so it is no cause.
* :func:`detection_rows`: every scored detection and every ground-truth person with these attributes, for
  ``crowdsim-bench --detections FILE`` (Parquet).
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from detector.data.labels import AgentClass, Part, ReturnCause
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



# ----------------------------------------------------------------------------------------------
# what the breakdowns read
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Scored:
    """A data set's scored scans, in order (every recording's in turn).

    Fields:
        name: the data set's name (``"sim"``, a split).
        seqs: its recordings (see the module docstring), in order.
        persons: per scored scan, ``(k, 2)`` ``(r, phi)``; ignore: per scored scan, ``(k,)`` bool don't-care.
        recording: ``(F,)`` int64, the recording of every scored scan.
    """

    name: str
    seqs: Sequence
    persons: Sequence[np.ndarray]
    ignore: Sequence[np.ndarray]
    recording: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.persons)

    @property
    def num_recordings(self) -> int:
        return len(self.seqs)


@dataclass(frozen=True, eq=False)
class Run:
    """One detector's detections at one stride: per scored scan ``xy`` (K, 2) and ``cls`` (K,), and their DROW
    curve at :data:`RADIUS` (:func:`detector.eval.evaluation.evaluate`, with the data set's don't-care)."""

    method: str
    stride: int
    xy: Sequence[np.ndarray]
    cls: Sequence[np.ndarray]
    curve: PRCurve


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


def person_table(data: Scored, strides: Sequence[int]) -> PersonTable:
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
        for a, row in enumerate(seq.annotation_index().tolist()):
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
    counted = ~np.concatenate(data.ignore) if data.ignore else np.zeros(0, bool)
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


def _stack(run: Run, data: Scored) -> _Stacked:
    from detector.data.drow import rphi_to_xy

    frames = ((xy, cls, rphi_to_xy(p)) for xy, cls, p in zip(run.xy, run.cls, data.persons))
    dxy, dsc, dfr, gxy, gfr, _ = stack_frames(frames)
    return _Stacked(dxy, dsc, dfr, gxy, gfr, data.recording[dfr], np.hypot(*dxy.T))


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


def breakdown(run: Run, data: Scored, table: PersonTable, counts: np.ndarray | None,
              cache: dict | None = None) -> tuple[float, list[BinScore]]:
    """The peak-F1 threshold of ``run`` and its :class:`BinScore` rows, every attribute the data set knows.

    ``counts``: the bench's ``(B, G)`` resample counts of the data set's recordings (None: no intervals).
    ``cache``: shared between results of one data set; a stateless detector's detections are scored once for
    the bins that do not depend on the stride.
    """
    cache = {} if cache is None else cache
    threshold = peak_f1_threshold(run.curve)
    st = cache.get(("stack", id(run.xy)))         # runs with the same detection lists share their scores
    if st is None:
        st = cache[("stack", id(run.xy))] = _stack(run, data)
    base_ignore = ~table.counted
    rows = []
    for attr in ATTRIBUTES:
        idx = bin_index(table, attr, run.stride)
        if not (idx >= 0).any():
            continue                                     # not known for this data set (real DROW: only distance)
        for b, name in enumerate(attr.bin_names()):
            key = (id(run.xy), attr.key, b, run.stride if attr.per_stride else None)
            got = cache.get(key)
            if got is None:
                inside = idx == b
                drop = (attr.edges[b], attr.edges[b + 1]) if attr.key == "distance" else None
                curve = _bin_curve(st, base_ignore | ~inside, drop)
                counted = np.bincount(table.recording[inside & table.counted], minlength=data.num_recordings)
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
def false_positives(run: Run, threshold: float) -> np.ndarray:
    """Input indices of the detections that are false positives above ``threshold`` (0.5 m, don't-care dropped)."""
    c = run.curve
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


def false_positive_causes(run: Run, data: Scored, threshold: float, beam_angles: np.ndarray) -> np.ndarray:
    """``(len(FP_CAUSES),)`` int64: the result's false positives above ``threshold`` by :func:`fp_cause` (all
    zeros without the simulator's truth)."""
    out = np.zeros(len(FP_CAUSES), np.int64)
    fps = false_positives(run, threshold)
    if not fps.size:
        return out
    where = _det_locations(run, data)
    for i in fps.tolist():
        k, a, j, f = where[i]
        seq = data.seqs[k]
        c = fp_cause(seq, int(seq.annotation_index()[a]), run.xy[f][j], beam_angles)
        if c >= 0:
            out[c] += 1
    return out


def _det_locations(run: Run, data: Scored) -> list[tuple[int, int, int, int]]:
    """For every input detection: (recording, its scored scan's index in that recording, the detection's index in
    its scan, the scored scan's index in the data set)."""
    out = []
    f = 0
    for k, seq in enumerate(data.seqs):
        for a in range(len(seq.annotation_index())):
            out += [(k, a, j, f) for j in range(len(run.xy[f]))]
            f += 1
    return out


# ----------------------------------------------------------------------------------------------
# every detection and every person, for --detections
# ----------------------------------------------------------------------------------------------
def detection_rows(run: Run, data: Scored, table: PersonTable, threshold: float,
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

    dets = run
    curve = run.curve
    tp = np.full(sum(len(x) for x in dets.xy), None, dtype=object)
    tp[curve.det_indices] = curve.is_tp
    where = _det_locations(dets, data)
    cols: dict[str, list] = {k: [] for k in ROW_COLUMNS}

    def add(**kw):
        for k in ROW_COLUMNS:
            cols[k].append(kw.get(k))

    base = dict(data=data.name, stride=run.stride, method=run.method,
                threshold=None if not math.isfinite(threshold) else threshold)
    above = lambda s: bool(math.isfinite(threshold) and np.float32(s) >= np.float32(threshold))  # noqa: E731
    for i, (k, a, j, f) in enumerate(where):
        seq = data.seqs[k]
        row = int(seq.annotation_index()[a])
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
    for f in range(data.num_frames):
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
            motion=num(table.motion[run.stride][i]),
            robot_moving=None if np.isnan(table.robot_moving[run.stride][i])
            else bool(table.robot_moving[run.stride][i]))
    return cols


#: the columns of :func:`detection_rows`, in the Parquet file's order
ROW_COLUMNS = ("kind", "data", "stride", "method", "recording", "row", "seq", "x", "y", "r", "phi", "score",
               "threshold", "true_positive", "above_threshold", "fp_cause", "person_id", "counted", "detected",
               "beams", "occluded", "speed", "walking", "in_group", "motion", "robot_moving")

# ----------------------------------------------------------------------------------------------
# every run of a data set, and what is shown of them: breakdown.csv, the summary, the plots
# ----------------------------------------------------------------------------------------------
def breakdown_rows(data: Scored, runs: Sequence[Run], strides: Sequence[int], counts: np.ndarray | None,
                   beam_angles: np.ndarray, simulated: bool = True) -> tuple[list[dict], PersonTable, dict]:
    """breakdown.csv's rows of every run on ``data`` (bins, then false-positive causes on simulated data), the
    person table and each run's peak-F1 threshold (by ``id(run)``)."""
    table = person_table(data, strides)
    cache: dict = {}
    rows, thresholds = [], {}
    for run in runs:
        threshold, bins = breakdown(run, data, table, counts, cache)
        thresholds[id(run)] = threshold
        rows += [breakdown_row(data.name, run, threshold, b) for b in bins]
        if simulated:
            rows += fp_rows(data.name, run, threshold, false_positive_causes(run, data, threshold, beam_angles))
    return rows, table, thresholds


#: breakdown.csv's columns: one line a (data, stride, method, attribute, bin), then one a false-positive cause
BREAKDOWN_KEYS = ("data", "stride", "method", "attribute", "bin", "persons", "recall", "recall_lo", "recall_hi",
                  "ap_0.5", "ap_0.5_lo", "ap_0.5_hi", "threshold", "false_positives", "share")
#: bins with fewer counted persons are left out of the summary (their intervals are too wide to rank them)
SUMMARY_MIN_PERSONS = 20


def num(v: float | None) -> float | None:
    """A number for JSON / CSV: NaN (nothing measured) becomes None."""
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def breakdown_row(data: str, run: Run, threshold: float, b: BinScore) -> dict:
    """One results.json / breakdown.csv entry of a :class:`BinScore`."""
    return {"data": data, "stride": run.stride, "method": run.method, "attribute": b.attribute,
            "bin": b.bin, "persons": b.persons, "recall": num(b.recall), "recall_lo": num(b.recall_lo),
            "recall_hi": num(b.recall_hi), "ap_0.5": num(b.ap), "ap_0.5_lo": num(b.ap_lo), "ap_0.5_hi": num(b.ap_hi),
            "threshold": num(threshold)}


def fp_rows(data: str, run: Run, threshold: float, counts: np.ndarray) -> list[dict]:
    """breakdown.csv's false-positive lines of one run (``counts`` by :data:`FP_CAUSES`)."""
    total = int(counts.sum())
    return [{"data": data, "stride": run.stride, "method": run.method,
             "attribute": "false positive cause", "bin": c, "threshold": num(threshold), "false_positives": int(n),
             "share": (n / total) if total else None} for c, n in zip(FP_CAUSES, counts.tolist())]


def write_breakdown_csv(path: Path, rows: list[dict]) -> None:
    """``breakdown.csv``, atomically (None as an empty cell)."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(BREAKDOWN_KEYS))
        w.writeheader()
        w.writerows([{k: ("" if r.get(k) is None else r.get(k)) for k in BREAKDOWN_KEYS} for r in rows])
    os.replace(tmp, path)


def format_breakdown(rows: list[dict], top: int = 6) -> str:
    """The bins where the methods' recall differs most, and each result's false positives by cause."""
    persons = [r for r in rows if r["attribute"] != "false positive cause"]
    by: dict[tuple, dict[str, dict]] = {}
    for r in persons:
        by.setdefault((r["data"], r["stride"], r["attribute"], r["bin"]), {})[r["method"]] = r
    spread = []
    for key, ms in by.items():
        vals = [v["recall"] for v in ms.values() if v["recall"] is not None and v["persons"] >= SUMMARY_MIN_PERSONS]
        if len(vals) >= 2:
            spread.append((max(vals) - min(vals), key))
    lines = [f"where the methods differ most: recall at each method's peak-F1 threshold (0.5 m) by bin of the exact "
             f"truth, bins with >= {SUMMARY_MIN_PERSONS} counted persons (all bins and AP0.5 with intervals: "
             "breakdown.csv)"]
    shown: set = set()
    for _, key in sorted(spread, key=lambda t: (-t[0], t[1])):
        ms = by[key]
        n = next(iter(ms.values()))["persons"]
        cells = "  ".join(f"{m} {_pct(v['recall'])}" for m, v in ms.items())
        if (key[0], key[2], key[3], cells) in shown:       # the same bin and recalls at another stride
            continue
        shown.add((key[0], key[2], key[3], cells))
        lines.append(f"{key[0]}  s={key[1]}  {key[2]} {key[3]} ({n} persons):  {cells}")
        if len(shown) == top:
            break
    fps: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["attribute"] == "false positive cause":
            fps.setdefault((r["data"], r["stride"], r["method"]), []).append(r)
    if fps:
        lines.append("\nfalse positives above the peak-F1 threshold, by what the beams around them hit")
        for (d, s, m), rs in fps.items():
            total = sum(r["false_positives"] for r in rs)
            top_causes = sorted((r for r in rs if r["false_positives"]), key=lambda r: -r["false_positives"])
            lines.append(f"{d}  s={s}  {m} ({total}): " + (", ".join(
                f"{r['bin']} {100 * r['share']:.0f} %" for r in top_causes) or "none"))
    return "\n".join(lines)


def plot_breakdown(path: Path, rows: list[dict], attribute: str, data: str) -> None:
    """Recall against the bins of ``attribute`` on ``data``, one line per (method, stride), with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["data"] == data and r["attribute"] == attribute
           and r["persons"] >= SUMMARY_MIN_PERSONS]        # a bin of a few persons only adds noise to the lines
    if not sel:
        return
    names = BY_KEY[attribute].bin_names()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    lines = list(dict.fromkeys((r["method"], r["stride"]) for r in sel))
    for k, (m, s) in enumerate(lines):
        rs = {r["bin"]: r for r in sel if r["method"] == m and r["stride"] == s}
        xs = [i + 0.06 * (k - len(lines) / 2) for i, b in enumerate(names) if b in rs and rs[b]["recall"] is not None]
        ys = [rs[b]["recall"] for b in names if b in rs and rs[b]["recall"] is not None]
        lo = [rs[b]["recall"] - (rs[b]["recall_lo"] if rs[b]["recall_lo"] is not None else rs[b]["recall"])
              for b in names if b in rs and rs[b]["recall"] is not None]
        hi = [(rs[b]["recall_hi"] if rs[b]["recall_hi"] is not None else rs[b]["recall"]) - rs[b]["recall"]
              for b in names if b in rs and rs[b]["recall"] is not None]
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=2, linestyle="-" if s == 1 else "--",
                    label=f"{m}, stride {s}")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=20, fontsize=8)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(BY_KEY[attribute].title)
    ax.set_ylabel("recall at the peak-F1 threshold (0.5 m)")
    ax.set_title(f"{data}: recall by bin of the exact truth (bins of >= {SUMMARY_MIN_PERSONS} persons, 95 % "
                 "intervals)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
