"""``crowdsim-bench --track``: every method's detections tracked (:mod:`detector.track.kalman`) and scored against the
simulator's exact identities and velocities (:mod:`detector.track.scoring`, issue 25).

* **Sequences.** A recording at stride ``s`` is streamed as ``s`` interleaved streams (the scans ``r`` with ``r mod
  s = phase``, :func:`detector.eval.streaming.stream_plan`): each stream's scored scans, in order, are one tracking
  sequence, tracked with ``dt = s x`` the scan period and the recording's odometry. The first
  ``birth_hits - 1`` scored scans of a stream are tracked but not scored (no tracker can report a person before
  it has seen them that often); every later scored scan is.
* **Ground truth.** Each scored scan's persons (the DROW annotations, laser frame), their identities and exact
  velocities (the sidecar; the world-frame velocity turned into the scan's laser axes with the true pose), the
  don't-care persons of the detection protocol (``--min-beams``).
* **Intervals.** Over recordings (a recording's streams go together), on the detection bootstrap's resamples:
  every resample's figures from the per-recording sums of ``trackeval``'s per-sequence counts, combined as
  ``trackeval`` combines sequences (:func:`resampled`, tested equal to ``trackeval``'s own combination); the
  paired differences from stride 1 on the same resamples.
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from benchmarks.bench.scoring import Dataset, Result, num
from detector.data.drow import rphi_to_xy
from detector.eval.intervals import paired_interval, percentile_interval
from detector.eval.streaming import stream_plan
from detector.track.kalman import Tracker, TrackerConfig, TrackState
from detector.track.scoring import SUMMARY_FIELDS, SequenceScore, TrackFrame, combine, score_sequences, summary

__all__ = ["TrackSequence", "TrackRun", "track_result", "resampled", "tracking_rows", "tracking_differences",
           "format_tracking", "write_tracks", "plot_hota", "REPORTED", "DIFFERENCES"]

#: the figures of the table with an interval
REPORTED = ("HOTA", "DetA", "AssA", "IDF1", "vel_rmse")
#: the figures whose stride-s minus stride-1 differences are reported
DIFFERENCES = ("HOTA", "DetA", "AssA", "IDF1", "vel_rmse")


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, eq=False)
class TrackSequence:
    """One stream's tracked and scored scans: its recording (index and name), phase, the rows (scans of the
    recording) it scores, their :class:`TrackFrame`\\ s and :class:`TrackState`\\ s (laser frame)."""

    recording: int
    name: str
    phase: int
    rows: tuple[int, ...]
    frames: tuple[TrackFrame, ...]
    states: tuple[TrackState, ...]


@dataclass(frozen=True, eq=False)
class TrackRun:
    """One (data set, stride, method)'s tracking: its sequences and their scores."""

    data: str
    stride: int
    method: str
    sequences: tuple[TrackSequence, ...]
    scores: tuple[SequenceScore, ...]

    @property
    def key(self) -> tuple[str, int, str]:
        return self.data, self.stride, self.method


def can_track(data: Dataset) -> str | None:
    """Why ``data`` cannot be tracked and scored (None: it can): identities and velocities are the simulator's."""
    if not data.simulated:
        return f"{data.name}: real data has no identities; only the simulated suite is tracked"
    for s in data.seqs:
        if s.truth is None or s.truth.attrs is None:
            return f"{data.name}: {s.name} has no per-person truth in its sidecar (made by an older crowdsim-generate)"
    return None


def track_result(result: Result, data: Dataset, config: TrackerConfig, scan_period: float,
                 name: str | None = None) -> TrackRun:
    """Track ``result``'s detections on every stream of ``data`` at ``result.stride`` and score them; the row is
    named ``name`` (default: the method's). ``config.association`` other than ``"hungarian"`` follows the
    detections' tracklet links (DR-SPAAM's, :mod:`detector.track.tracklets`)."""
    if config.association != "hungarian" and result.detections.links is None:
        raise ValueError(f"track_result: {result.method.name} gives no tracklet links")
    dets, gt = result.detections, data.gt
    dt = result.stride * scan_period
    warmup = config.birth_hits - 1
    base = np.concatenate([[0], np.cumsum([len(s.annotated_rows) for s in data.seqs])])
    sequences = []
    for k, seq in enumerate(data.seqs):
        scored = {int(r): a for a, r in enumerate(seq.annotated_rows)}
        for stream in stream_plan(seq, result.stride, 0):
            tracker = Tracker(config)
            rows, frames, states = [], [], []
            j = 0
            for row, _ in stream:
                a = scored.get(int(row))
                if a is None:                # a burn-in scan: streamed, never scored, no detections kept
                    continue
                f = int(base[k] + a)
                pose = None if seq.odometry is None else seq.odometry[row]
                links = None if config.association == "hungarian" else dets.links[f]
                st = tracker.step(dets.xy[f], dets.cls[f], dt, pose, links)
                j += 1
                if j <= warmup:
                    continue
                attrs = seq.truth.attrs[a]
                theta = float(seq.truth.scanner_pose[row, 2])
                frames.append(TrackFrame.of(attrs["id"], rphi_to_xy(gt.persons[f]),
                                            np.asarray(attrs["velocity"], np.float64).reshape(-1, 2) @ _rot(theta),
                                            gt.ignore[f], st.ids, st.xy, st.velocity))
                rows.append(int(row))
                states.append(st)
            if frames:
                sequences.append(TrackSequence(k, seq.name, int(stream[0][0]) % result.stride, tuple(rows),
                                               tuple(frames), tuple(states)))
    scores = score_sequences([s.frames for s in sequences])
    return TrackRun(result.data, result.stride, name or result.method.name, tuple(sequences), tuple(scores))


# ----------------------------------------------------------------------------------------------
# the figures, and every resample's, from per-recording sums
# ----------------------------------------------------------------------------------------------
_SUMS = ("HOTA_TP", "HOTA_FN", "HOTA_FP", "AssA_TP", "LocA_TP", "CLR_TP", "CLR_FN", "CLR_FP", "IDSW", "IDTP",
         "IDFN", "IDFP", "vel_sq", "vel_n")


def _sums(score: SequenceScore) -> dict[str, np.ndarray]:
    h, c, i = score.results["HOTA"], score.results["CLEAR"], score.results["Identity"]
    v = score.velocity_errors
    return {"HOTA_TP": h["HOTA_TP"], "HOTA_FN": h["HOTA_FN"], "HOTA_FP": h["HOTA_FP"],
            "AssA_TP": h["AssA"] * h["HOTA_TP"], "LocA_TP": h["LocA"] * h["HOTA_TP"],
            "CLR_TP": c["CLR_TP"], "CLR_FN": c["CLR_FN"], "CLR_FP": c["CLR_FP"], "IDSW": c["IDSW"],
            "IDTP": i["IDTP"], "IDFN": i["IDFN"], "IDFP": i["IDFP"],
            "vel_sq": float(np.sum(v ** 2)), "vel_n": float(v.size)}


def _figures(t: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``trackeval``'s combined figures from summed counts (leading axes: resamples), as its ``combine_sequences``
    and ``_compute_final_fields`` compute them: HOTA's per-threshold arrays averaged over the thresholds."""
    tp, fn, fp = t["HOTA_TP"], t["HOTA_FN"], t["HOTA_FP"]
    ass = t["AssA_TP"] / np.maximum(1.0, tp)
    det = tp / np.maximum(1.0, tp + fn + fp)
    loc = np.maximum(1e-10, t["LocA_TP"]) / np.maximum(1e-10, tp)
    clr_gt = t["CLR_TP"] + t["CLR_FN"]
    mota = (t["CLR_TP"] - t["CLR_FP"] - t["IDSW"]) / np.maximum(1.0, clr_gt)
    idf1 = t["IDTP"] / np.maximum(1.0, t["IDTP"] + 0.5 * t["IDFP"] + 0.5 * t["IDFN"])
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.where(t["vel_n"] > 0, np.sqrt(t["vel_sq"] / np.maximum(t["vel_n"], 1)), np.nan)
    return {"HOTA": 100 * np.mean(np.sqrt(det * ass), axis=-1), "DetA": 100 * np.mean(det, axis=-1),
            "AssA": 100 * np.mean(ass, axis=-1), "LocA": 100 * np.mean(loc, axis=-1), "MOTA": 100 * mota,
            "IDF1": 100 * idf1, "IDSW": t["IDSW"], "vel_rmse": rmse}


def per_recording(run: TrackRun, num_recordings: int) -> dict[str, np.ndarray]:
    """``{count: (G, ...)}``: the run's summed counts per recording (all of its streams)."""
    out: dict[str, np.ndarray] = {}
    for seq, score in zip(run.sequences, run.scores):
        for k, v in _sums(score).items():
            v = np.asarray(v, np.float64)
            if k not in out:
                out[k] = np.zeros((num_recordings,) + v.shape)
            out[k][seq.recording] += v
    return out


def resampled(run: TrackRun, counts: np.ndarray) -> dict[str, np.ndarray]:
    """Every figure of every resample: ``counts`` ``(B, G)`` (:func:`detector.eval.intervals.resample_counts`)."""
    per = per_recording(run, counts.shape[1])
    if not per:
        return {f: np.full(counts.shape[0], np.nan) for f in SUMMARY_FIELDS}
    sums = {k: np.tensordot(counts.astype(np.float64), v, axes=(1, 0)) for k, v in per.items()}
    return _figures(sums)


def estimate(run: TrackRun) -> dict[str, float]:
    """The run's figures on the whole data set, by ``trackeval``'s own combination of its sequences."""
    return summary(combine(run.scores))


def tracking_rows(runs: Sequence[TrackRun], counts: np.ndarray | None) -> list[dict]:
    """One row per run: every figure of :func:`estimate`, with the intervals of :data:`REPORTED` over recordings."""
    rows = []
    for run in runs:
        est = estimate(run)
        row = {"data": run.data, "stride": run.stride, "method": run.method, "sequences": len(run.sequences),
               "scored_scans": int(sum(len(s.frames) for s in run.sequences))}
        row.update({k: num(v) for k, v in est.items()})
        if counts is not None:
            res = resampled(run, counts)
            for f in REPORTED:
                iv = percentile_interval(est[f], res[f])
                row[f + "_interval"] = [num(iv.lo), num(iv.hi)]
        rows.append(row)
    return rows


def tracking_differences(runs: Sequence[TrackRun], counts: np.ndarray | None) -> list[dict]:
    """Per method and stride ``s > 1``: stride s minus stride 1 of :data:`DIFFERENCES`, paired on the resamples."""
    if counts is None:
        return []
    by = {r.key: r for r in runs}
    cache: dict = {}

    def res(run):
        if run.key not in cache:
            cache[run.key] = (estimate(run), resampled(run, counts))
        return cache[run.key]

    out = []
    for run in runs:
        base = by.get((run.data, 1, run.method))
        if run.stride == 1 or base is None:
            continue
        (ea, ra), (eb, rb) = res(run), res(base)
        row = {"data": run.data, "stride": run.stride, "method": run.method}
        for f in DIFFERENCES:
            iv = paired_interval(ea[f], eb[f], ra[f], rb[f])
            row[f] = {"difference": num(iv.estimate), "interval": [num(iv.lo), num(iv.hi)],
                      "resolved": bool(math.isfinite(iv.lo) and (iv.lo > 0 or iv.hi < 0))}
        out.append(row)
    return out


def _iv(row: dict, f: str, digits: int = 1) -> str:
    v = row.get(f)
    lo, hi = row.get(f + "_interval", [None, None])
    s = "-" if v is None else f"{v:.{digits}f}"
    return s + ("" if lo is None else f" [{lo:.{digits}f}, {hi:.{digits}f}]")


def format_tracking(rows: Sequence[dict], differences: Sequence[dict], config: TrackerConfig) -> str:
    """The terminal's tracking table and the stride differences."""
    lines = [f"tracking (Kalman + Hungarian, detections scoring >= {config.min_score:g}, born after "
             f"{config.birth_hits} hits, gone after {config.death_misses} misses; HOTA, DetA, AssA, IDF1 in %, "
             "velocity error m/s; 95 % intervals over recordings):",
             f"{'data':5s} {'stride':6s} {'method':22s} {'HOTA':>19s} {'DetA':>19s} {'AssA':>19s} {'IDF1':>19s} "
             f"{'IDSW':>5s} {'vel RMSE':>21s} {'median':>6s}"]
    for r in rows:
        lines.append(f"{r['data']:5s} {r['stride']:<6d} {r['method']:22s} {_iv(r, 'HOTA'):>19s} {_iv(r, 'DetA'):>19s} "
                     f"{_iv(r, 'AssA'):>19s} {_iv(r, 'IDF1'):>19s} {int(r['IDSW'] or 0):5d} "
                     f"{_iv(r, 'vel_rmse', 2):>21s} "
                     f"{'-' if r['vel_median'] is None else format(r['vel_median'], '.2f'):>6s}")
    for d in differences:
        parts = []
        for f in ("HOTA", "DetA", "AssA", "IDF1"):
            x = d[f]
            lo, hi = x["interval"]
            parts.append(f"{f} {x['difference']:+.1f} [{lo:+.1f}, {hi:+.1f}]" if lo is not None else
                         f"{f} {x['difference']:+.1f}")
        lines.append(f"{d['data']:5s} s={d['stride']}-s=1 {d['method']:22s} " + "; ".join(parts))
    return "\n".join(lines)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "method"


TRACK_COLUMNS = ("frame", "id", "x", "y", "vx", "vy", "score")


def write_tracks(out_dir: Path, runs: Sequence[TrackRun]) -> int:
    """``--tracks DIR``: per method, stride and stream ``DIR/<method>/s<stride>/<recording>_p<phase>.csv`` with the
    tracks (``frame,id,x,y,vx,vy,score``, laser frame of each scan, ``frame`` the scan's row in its recording),
    and the ground truth beside it in the same form, ``DIR/truth/s<stride>/<recording>_p<phase>.csv``, its
    ``score`` 1 for a person who counts and 0 for a don't-care one. Returns the files written."""
    written, truth_done = 0, set()
    for run in runs:
        for seq in run.sequences:
            stem = f"{seq.name}_p{seq.phase}.csv"
            path = out_dir / _slug(run.method) / f"s{run.stride}" / stem
            _write_csv(path, ((row, st.ids[i], *st.xy[i], *st.velocity[i], st.score[i])
                              for row, st in zip(seq.rows, seq.states) for i in range(len(st))))
            written += 1
            key = (run.stride, seq.name, seq.phase)
            if key not in truth_done:
                truth_done.add(key)
                _write_csv(out_dir / "truth" / f"s{run.stride}" / stem,
                           ((row, f.gt_ids[i], *f.gt_xy[i], *f.gt_velocity[i], 0.0 if f.gt_ignore[i] else 1.0)
                            for row, f in zip(seq.rows, seq.frames) for i in range(len(f.gt_ids))))
                written += 1
    return written


def _write_csv(path: Path, rows) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACK_COLUMNS)
        for r in rows:
            w.writerow([int(r[0]), int(r[1])] + [repr(float(v)) for v in r[2:]])
    tmp.replace(path)


def read_tracks_csv(path: Path) -> dict[int, np.ndarray]:
    """A ``--tracks`` file as ``{frame: (K, 6) float64 [id, x, y, vx, vy, score]}`` (the frames that have rows)."""
    out: dict[int, list] = {}
    with open(path, newline="") as fh:
        r = csv.reader(fh)
        header = next(r)
        if tuple(header) != TRACK_COLUMNS:
            raise ValueError(f"{path}: line 1: header {header} is not {list(TRACK_COLUMNS)}")
        for row in r:
            out.setdefault(int(row[0]), []).append([float(v) for v in row[1:]])
    return {k: np.asarray(v, np.float64).reshape(-1, 6) for k, v in out.items()}


def plot_hota(path: Path, rows: Sequence[dict], data: str) -> None:
    """HOTA against stride, one line per method, with the intervals over recordings."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method in dict.fromkeys(r["method"] for r in rows if r["data"] == data):
        mine = sorted((r for r in rows if r["data"] == data and r["method"] == method), key=lambda r: r["stride"])
        x = [r["stride"] for r in mine]
        y = [np.nan if r["HOTA"] is None else r["HOTA"] for r in mine]
        lo = [y_ - (r.get("HOTA_interval") or [y_, y_])[0] if r.get("HOTA_interval", [None])[0] is not None else 0
              for y_, r in zip(y, mine)]
        hi = [(r.get("HOTA_interval") or [y_, y_])[1] - y_ if r.get("HOTA_interval", [None])[0] is not None else 0
              for y_, r in zip(y, mine)]
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=method)
    ax.set_xlabel("stride (scans)")
    ax.set_ylabel("HOTA (%)")
    ax.set_title(f"{data}: tracking against exact identities")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
