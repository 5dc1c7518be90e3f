"""How sure a DROW-protocol score is: bootstrap intervals over recordings (numpy only).

Scans of one recording are not independent (the same people, walls and robot path for a minute), so the
unit of resampling is the recording (a cluster bootstrap): a resample draws as many recordings as there
are, with replacement, and scores the union of their scored scans.

No re-matching is needed. Under the DROW protocol (:mod:`detector.eval.evaluation`) whether a detection is a
true positive, or dropped near a don't-care person, depends only on its own frame (frames are matched
independently, each in its own score order), so a resample's precision-recall curve is the full curve's
entries of the drawn recordings, each repeated as often as its recording was drawn (repeated copies share
their score and their outcome, so their order among themselves does not matter), with the drawn
recordings' counted persons as recall's denominator. Every resample is scored with
:func:`detector.eval.evaluation.ap_f1_eer` itself, so a resample that draws every recording once gives the
point estimate to the last bit.

Intervals are percentile intervals (2.5 % and 97.5 % of the resampled scores for 95 %). Differences
between two methods, or one method at two strides, on the same scans are *paired*: both are scored on
the same resamples, and the interval is that of the resampled differences. A difference whose interval
contains 0 is not resolved by this suite.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from detector.eval.evaluation import PRCurve, ap_f1_eer, curve_from_outcomes

__all__ = ["Interval", "resample_counts", "bootstrap_scores", "percentile_interval", "paired_interval",
           "METRICS"]

#: the columns of :func:`bootstrap_scores`
METRICS = ("ap", "peak_f1", "eer")


@dataclass(frozen=True)
class Interval:
    """A score (or a difference of two) with its bootstrap interval; NaN where nothing was measured."""

    estimate: float
    lo: float
    hi: float
    level: float = 0.95

    @property
    def spans_zero(self) -> bool:
        """The interval contains 0 (for a difference: not resolved)."""
        return bool(self.lo <= 0.0 <= self.hi)

    def to_dict(self) -> dict:
        def num(v: float) -> float | None:
            return None if math.isnan(v) else float(v)

        return {"estimate": num(self.estimate), "lo": num(self.lo), "hi": num(self.hi), "level": self.level}


def resample_counts(num_groups: int, num_resamples: int, seed, draws: int | None = None) -> np.ndarray:
    """``(B, G)`` int64: how often each of ``G`` recordings is drawn in each of ``B`` resamples (each row sums
    to ``draws``, default ``G``: the bootstrap; another ``draws`` is the m-out-of-n bootstrap, a suite of that
    many recordings), from ``numpy.random.default_rng(seed)``: the same on every machine."""
    draws = num_groups if draws is None else int(draws)
    if num_groups < 1 or num_resamples < 1 or draws < 1:
        raise ValueError(f"resample_counts: need at least one recording, resample and draw, got "
                         f"{num_groups}, {num_resamples} and {draws}")
    rng = np.random.default_rng(seed)
    return rng.multinomial(draws, np.full(num_groups, 1.0 / num_groups), size=num_resamples).astype(np.int64)


def bootstrap_scores(curve: PRCurve, det_group: np.ndarray, counted_per_group: np.ndarray,
                     counts: np.ndarray) -> np.ndarray:
    """``(B, 3)`` float64: AP, peak-F1 and EER (:data:`METRICS`) of the curve on each resample.

    Args:
        curve: the full data set's curve (:func:`detector.eval.evaluation.evaluate`), with ``det_indices`` and
            ``is_tp``.
        det_group: ``(D,)`` int, the recording of every *input* detection (indexed by ``curve.det_indices``).
        counted_per_group: ``(G,)`` int, counted (not don't-care) persons of each recording.
        counts: ``(B, G)`` from :func:`resample_counts`.
    """
    counts = np.asarray(counts, dtype=np.int64)
    counted = np.asarray(counted_per_group, dtype=np.int64)
    if counts.ndim != 2 or counts.shape[1] != counted.shape[0]:
        raise ValueError(f"bootstrap_scores: counts {counts.shape} do not match {counted.shape[0]} recordings")
    if curve.num_dets and curve.is_tp.shape[0] != curve.num_dets:
        raise ValueError("bootstrap_scores: the curve has no per-detection outcomes (is_tp)")
    group = np.asarray(det_group, dtype=np.int64)[curve.det_indices]          # (M,) recording of each entry
    thresholds = curve.thresholds
    out = np.empty((counts.shape[0], 3))
    for b, w in enumerate(counts):
        rep = w[group]
        idx = np.repeat(np.arange(group.shape[0]), rep)
        out[b] = ap_f1_eer(curve_from_outcomes(curve.is_tp[idx], thresholds[idx], int(w @ counted)))
    return out


def percentile_interval(estimate: float, samples: np.ndarray, level: float = 0.95) -> Interval:
    """The percentile interval of ``samples`` (NaN resamples, e.g. without any counted person, left out)."""
    s = np.asarray(samples, dtype=np.float64)
    s = s[np.isfinite(s)]
    if not s.size or not math.isfinite(estimate):
        return Interval(float(estimate), math.nan, math.nan, level)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(s, [a, 1.0 - a])
    return Interval(float(estimate), float(lo), float(hi), level)


def paired_interval(estimate_a: float, estimate_b: float, samples_a: np.ndarray, samples_b: np.ndarray,
                    level: float = 0.95) -> Interval:
    """``a - b`` with the interval of the paired resampled differences (the same resamples for both)."""
    return percentile_interval(estimate_a - estimate_b, np.asarray(samples_a) - np.asarray(samples_b), level)
