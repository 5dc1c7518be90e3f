"""Tracks scored against exact identities: HOTA, CLEAR (MOTA, ID switches), identity (IDF1) by ``trackeval``, and
the velocity error of matched tracks (issue 25).

One *sequence* is one stream of scans (a recording at stride 1, each of its ``s`` interleaved streams at stride
``s``). Per scan (:class:`TrackFrame`) the ground truth holds every person's identity, laser-frame position and
exact velocity, and whether the person is *don't-care*; the tracks hold theirs.

* **Similarity.** A track and a person match with similarity ``max(0, 1 - d / 0.5 m)``, ``d`` their distance:
  HOTA averages over its thresholds ``alpha = 0.05 ... 0.95`` (``d <= 0.5 (1 - alpha)``); CLEAR and identity are
  given the threshold :data:`MATCH_THRESHOLD`, so that any pair closer than 0.5 m may match, the detection
  protocol's AP0.5 radius.
* **Don't-care persons** are handled as the detection protocol handles them (a detection matched to one is
  neither a true nor a false positive) and as MOTChallenge's preprocessing does for distractors: per scan, the
  tracks are assigned to *all* persons (Hungarian, on the similarity); tracks assigned to a don't-care person
  are removed, then the don't-care persons. What is left goes to ``trackeval``.
* **Velocity error.** Per scan, tracks and counted persons are assigned (Hungarian, maximising the summed
  similarity, so pairs closer than 0.5 m); each pair's error is ``|v_track - v_person|`` (m/s), both in the scan's laser axes, the person's
  exact velocity from the simulator. Reported: the RMSE and the median over every pair.

:func:`score_sequences` gives per-sequence results, :func:`combine` any multiset of them (the bootstrap's
resamples), :func:`summary` the figures the bench reports.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

__all__ = ["TrackFrame", "MATCH_RADIUS", "MATCH_THRESHOLD", "SequenceScore", "score_sequence", "score_sequences",
           "combine", "summary", "SUMMARY_FIELDS"]

#: the radius of a match (m): the detection protocol's AP0.5 association radius
MATCH_RADIUS = 0.5
#: CLEAR's and identity's similarity threshold: any pair closer than :data:`MATCH_RADIUS` (similarity > 0)
MATCH_THRESHOLD = 1e-9
#: the figures of :func:`summary`, as the bench prints and stores them
SUMMARY_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "MOTA", "IDF1", "IDSW", "vel_rmse", "vel_median", "vel_pairs")


@dataclass(frozen=True, eq=False)
class TrackFrame:
    """One scan's ground truth and tracks (laser frame of the scan).

    Fields: ``gt_ids`` (G,) int64, ``gt_xy`` (G, 2), ``gt_velocity`` (G, 2) m/s (None: no velocity known),
    ``gt_ignore`` (G,) bool (don't-care); ``ids`` (T,) int64, ``xy`` (T, 2), ``velocity`` (T, 2).
    """

    gt_ids: np.ndarray
    gt_xy: np.ndarray
    gt_velocity: np.ndarray | None
    gt_ignore: np.ndarray
    ids: np.ndarray
    xy: np.ndarray
    velocity: np.ndarray

    @classmethod
    def of(cls, gt_ids, gt_xy, gt_velocity, gt_ignore, ids, xy, velocity) -> TrackFrame:
        G, T = len(gt_ids), len(ids)
        f = cls(np.asarray(gt_ids, np.int64).reshape(G), np.asarray(gt_xy, np.float64).reshape(G, 2),
                None if gt_velocity is None else np.asarray(gt_velocity, np.float64).reshape(G, 2),
                np.zeros(G, bool) if gt_ignore is None else np.asarray(gt_ignore, bool).reshape(G),
                np.asarray(ids, np.int64).reshape(T), np.asarray(xy, np.float64).reshape(T, 2),
                np.asarray(velocity, np.float64).reshape(T, 2))
        if len(np.unique(f.gt_ids)) != G or len(np.unique(f.ids)) != T:
            raise ValueError("TrackFrame: identities must be unique within a scan")
        return f


def _similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return np.maximum(0.0, 1.0 - d / MATCH_RADIUS)


def _assign(sim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.optimize import linear_sum_assignment

    if sim.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r, c = linear_sum_assignment(-sim)
    ok = sim[r, c] > 0
    return r[ok], c[ok]


def _without_dont_care(f: TrackFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(gt rows kept, track rows kept, ...)``: tracks assigned to a don't-care person dropped, then those persons."""
    keep_t = np.ones(len(f.ids), bool)
    if f.gt_ignore.any() and len(f.ids):
        r, c = _assign(_similarity(f.gt_xy, f.xy))
        keep_t[c[f.gt_ignore[r]]] = False
    return np.flatnonzero(~f.gt_ignore), np.flatnonzero(keep_t), f.gt_ignore, keep_t


def trackeval_data(frames: Sequence[TrackFrame]) -> dict:
    """The ``data`` dict that ``trackeval``'s metrics' ``eval_sequence`` takes: contiguous 0-based identities,
    per-scan similarity matrices, don't-care persons and the tracks on them removed."""
    gt_rows, tr_rows = [], []
    for f in frames:
        g, t, _, _ = _without_dont_care(f)
        gt_rows.append(g)
        tr_rows.append(t)
    gt_u = np.unique(np.concatenate([f.gt_ids[g] for f, g in zip(frames, gt_rows)] or [np.zeros(0, np.int64)]))
    tr_u = np.unique(np.concatenate([f.ids[t] for f, t in zip(frames, tr_rows)] or [np.zeros(0, np.int64)]))
    data = {"num_timesteps": len(frames), "gt_ids": [], "tracker_ids": [], "similarity_scores": [],
            "num_gt_ids": int(len(gt_u)), "num_tracker_ids": int(len(tr_u))}
    for f, g, t in zip(frames, gt_rows, tr_rows):
        data["gt_ids"].append(np.searchsorted(gt_u, f.gt_ids[g]).astype(int))
        data["tracker_ids"].append(np.searchsorted(tr_u, f.ids[t]).astype(int))
        data["similarity_scores"].append(_similarity(f.gt_xy[g], f.xy[t]))
    data["num_gt_dets"] = int(sum(len(x) for x in data["gt_ids"]))
    data["num_tracker_dets"] = int(sum(len(x) for x in data["tracker_ids"]))
    return data


def velocity_errors(frames: Sequence[TrackFrame]) -> np.ndarray:
    """``|v_track - v_person|`` (m/s) of every track assigned to a counted person within :data:`MATCH_RADIUS`."""
    out = []
    for f in frames:
        if f.gt_velocity is None:
            continue
        g, t, _, _ = _without_dont_care(f)
        r, c = _assign(_similarity(f.gt_xy[g], f.xy[t]))
        out.append(np.linalg.norm(f.velocity[t[c]] - f.gt_velocity[g[r]], axis=1))
    return np.concatenate(out) if out else np.zeros(0)


def _metrics():
    from trackeval.metrics import CLEAR, HOTA, Identity

    cfg = {"THRESHOLD": MATCH_THRESHOLD, "PRINT_CONFIG": False}
    return {"HOTA": HOTA(), "CLEAR": CLEAR(cfg), "Identity": Identity(cfg)}


@dataclass(frozen=True, eq=False)
class SequenceScore:
    """One sequence's ``trackeval`` results (``{"HOTA": ..., "CLEAR": ..., "Identity": ...}``, each metric's own
    result dict) and its velocity errors."""

    results: Mapping[str, dict]
    velocity_errors: np.ndarray


def score_sequence(frames: Sequence[TrackFrame], metrics=None) -> SequenceScore:
    """One sequence's scores (see the module's docstring)."""
    metrics = _metrics() if metrics is None else metrics
    data = trackeval_data(frames)
    return SequenceScore({k: m.eval_sequence(data) for k, m in metrics.items()}, velocity_errors(frames))


def score_sequences(sequences: Sequence[Sequence[TrackFrame]]) -> list[SequenceScore]:
    """:func:`score_sequence` of every sequence."""
    metrics = _metrics()
    return [score_sequence(s, metrics) for s in sequences]


def combine(scores: Sequence[SequenceScore], metrics=None) -> dict:
    """The sequences' results combined as ``trackeval`` combines sequences (any multiset: a sequence may be given
    twice, as a bootstrap resample draws it): ``{"HOTA": ..., "CLEAR": ..., "Identity": ..., "velocity_errors":
    array}``."""
    metrics = _metrics() if metrics is None else metrics
    out = {k: m.combine_sequences({str(i): s.results[k] for i, s in enumerate(scores)}) for k, m in metrics.items()}
    out["velocity_errors"] = (np.concatenate([s.velocity_errors for s in scores]) if scores else np.zeros(0))
    return out


def summary(combined: Mapping) -> dict[str, float]:
    """The bench's figures of combined results: HOTA, DetA, AssA, LocA (means over HOTA's thresholds, in %), MOTA
    and IDF1 (%), ID switches (a count), the velocity error's RMSE and median (m/s; NaN without pairs) and the
    number of pairs it is over."""
    h, c, i = combined["HOTA"], combined["CLEAR"], combined["Identity"]
    v = np.asarray(combined["velocity_errors"], np.float64)
    return {"HOTA": 100 * float(np.mean(h["HOTA"])), "DetA": 100 * float(np.mean(h["DetA"])),
            "AssA": 100 * float(np.mean(h["AssA"])), "LocA": 100 * float(np.mean(h["LocA"])),
            "MOTA": 100 * float(c["MOTA"]), "IDF1": 100 * float(i["IDF1"]), "IDSW": float(c["IDSW"]),
            "vel_rmse": float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan"),
            "vel_median": float(np.median(v)) if v.size else float("nan"), "vel_pairs": float(v.size)}
