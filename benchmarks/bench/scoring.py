"""The bench's scores: ground truth, the DROW protocol, and how sure each score is.

* :class:`ScoredTruth`: the scored scans' persons and don't-care masks, built once per data set
  (:func:`scored_truth`); :class:`Dataset` carries it beside the recordings.
* :func:`score`: one method's :class:`benchmarks.bench.methods.Detections` against it, through
  :func:`detector.eval.evaluation.evaluate_frames` (the one place where per-scan detections and ground truth
  are stacked for :func:`detector.eval.evaluation.evaluate`), at :data:`RADII`.
* :class:`Result`: one (data set, stride, method): its detections, scores and timing, or why it failed.
* bootstrap intervals over recordings (:mod:`detector.eval.intervals`): every score's
  (:func:`bootstrap_samples`, :func:`score_intervals`) and the paired differences of AP0.5
  (:func:`paired_differences`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from benchmarks.bench.methods import Detections, Method
from benchmarks.bench.suite import BenchSequence
from detector.eval.breakdown import num  # noqa: F401 - the one NaN-to-None rule of the JSON outputs
from detector.eval.evaluation import EvalResult, evaluate_frames
from detector.eval.scored import dont_care
from detector.eval.intervals import (METRICS, Interval, bootstrap_scores, paired_interval, percentile_interval,
                                     resample_counts)

#: the association radii scored (m), the paper's
RADII = (0.3, 0.5)

#: a result's key: (data set, stride, method name)
Key = tuple[str, int, str]


# ----------------------------------------------------------------------------------------------
# ground truth, once per data set
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScoredTruth:
    """The DROW-protocol ground truth of a data set's scored scans, in order (every recording's in turn).

    Fields:
        persons: per scored scan, ``(k, 2)`` float64 ``(r, phi)`` of its persons.
        ignore: per scored scan, ``(k,)`` bool: don't-care (hit by fewer than ``min_beams`` beams).
        recording: ``(F,)`` int64, the recording (its index in the data set) of every scored scan.
        num_recordings: the data set's recordings (the bootstrap's units).
    """

    persons: tuple[np.ndarray, ...]
    ignore: tuple[np.ndarray, ...]
    recording: np.ndarray
    num_recordings: int

    @property
    def num_frames(self) -> int:
        return len(self.persons)

    @property
    def num_persons(self) -> int:
        return int(sum(len(m) for m in self.ignore))

    @property
    def num_ignored(self) -> int:
        return int(sum(int(m.sum()) for m in self.ignore))

    @property
    def num_counted(self) -> int:
        """Persons that count (recall's denominator)."""
        return self.num_persons - self.num_ignored

    def counted_per_recording(self) -> np.ndarray:
        """``(G,)`` int64: each recording's counted (not don't-care) persons."""
        out = np.zeros(self.num_recordings, np.int64)
        np.add.at(out, self.recording, np.array([int((~m).sum()) for m in self.ignore], np.int64))
        return out

    def frames(self, dets: Detections) -> Iterable[tuple[np.ndarray, ...]]:
        """``(dets_xy, dets_cls, persons_rphi, ignore)`` per scored scan: :func:`evaluate_frames`' input."""
        return zip(dets.xy, dets.cls, self.persons, self.ignore)


def scored_truth(seqs: Sequence[BenchSequence], min_beams: int) -> ScoredTruth:
    """The ground truth of every annotated (scored) scan of ``seqs``, in order; persons hit by fewer than
    ``min_beams`` beams are don't-care (none without beam counts, or with ``min_beams = 0``)."""
    persons, ignore, recording = [], [], []
    for k, s in enumerate(seqs):
        for i in range(len(s.annotated_rows)):
            p = np.asarray(s.persons[i], np.float64).reshape(-1, 2)
            persons.append(p)
            ignore.append(dont_care(None if s.beams is None else s.beams[i], len(p), min_beams))
        recording.append(np.full(len(s.annotated_rows), k, np.int64))
    rec = np.concatenate(recording) if recording else np.zeros(0, np.int64)
    return ScoredTruth(tuple(persons), tuple(ignore), rec, len(seqs))


@dataclass(frozen=True, eq=False)
class Dataset:
    """One data set the bench scores: ``"sim"`` (the suite) or ``"DROW <split>"``, its recordings and their
    ground truth (built once, :func:`scored_truth`)."""

    name: str
    seqs: tuple[BenchSequence, ...]
    simulated: bool
    gt: ScoredTruth

    @classmethod
    def of(cls, name: str, seqs: Sequence[BenchSequence], simulated: bool, min_beams: int) -> Dataset:
        """The data set with its ground truth (``min_beams`` for the simulated suite; real DROW has no beam
        counts, so there everyone counts)."""
        return cls(name, tuple(seqs), simulated, scored_truth(seqs, min_beams if simulated else 0))

    @property
    def num_scans(self) -> int:
        return int(sum(s.scans.shape[0] for s in self.seqs))


# ----------------------------------------------------------------------------------------------
# scoring
# ----------------------------------------------------------------------------------------------
def score(dets: Detections, gt: ScoredTruth) -> EvalResult:
    """``dets`` against ``gt`` under the DROW protocol at :data:`RADII` (don't-care persons through the
    evaluation's ignore mask), one detection list per scored scan."""
    if len(dets.xy) != gt.num_frames:
        raise RuntimeError(f"{len(dets.xy)} scans with detections but {gt.num_frames} scored scans")
    return evaluate_frames(gt.frames(dets), radii=RADII)


@dataclass(frozen=True, eq=False)
class Result:
    """One (data set, stride, method) of the bench, built once: its detections on the scored scans, their
    scores and its timing; or, for a detector that could not be built or failed, ``error``.

    Fields:
        data: the data set's name.
        stride: the temporal stride.
        method: the row.
        detections: the detections and the scored calls' time (None: failed).
        scores: :func:`score` of them (None: failed).
        wall_s: wall time of streaming the detector, every scan it was fed (0 when it failed, or when a
            stateless detector's result from an earlier stride stands for this one).
        error: why it failed, else None.
    """

    data: str
    stride: int
    method: Method
    detections: Detections | None = None
    scores: EvalResult | None = None
    wall_s: float = 0.0
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def key(self) -> Key:
        return (self.data, self.stride, self.method.name)


# ----------------------------------------------------------------------------------------------
# uncertainty: bootstrap intervals over recordings (detector.eval.intervals)
# ----------------------------------------------------------------------------------------------
def detection_recordings(dets: Detections, rec_of_frame: np.ndarray) -> np.ndarray:
    """``(D,)`` the recording of every detection, in the order :func:`score` passes them to the evaluation
    (scan by scan, as detected)."""
    det_frames = np.repeat(np.arange(len(dets.xy)), [len(x) for x in dets.xy]) if dets.xy else np.zeros(0, np.int64)
    return rec_of_frame[det_frames]


def bootstrap_samples(results: Sequence[Result], datasets: Sequence[Dataset], resamples: int,
                      seed: int) -> dict[Key, dict[float, np.ndarray]]:
    """``{result key: {radius: (B, 3)}}``: AP, peak-F1 and EER of every (successful) result on each of ``resamples``
    resamples of its data set's recordings, the same resamples for every result of a data set."""
    out: dict[Key, dict[float, np.ndarray]] = {}
    for data in datasets:
        counts = resample_counts(len(data.seqs), resamples, seed)
        counted = data.gt.counted_per_recording()
        by_scores: dict[int, dict[float, np.ndarray]] = {}   # a stateless detector's one result, every stride
        for r in results:
            if r.data != data.name:
                continue
            per_r = by_scores.get(id(r.scores))
            if per_r is None:
                group = detection_recordings(r.detections, data.gt.recording)
                per_r = by_scores[id(r.scores)] = {rad: bootstrap_scores(r.scores[rad].curve, group, counted, counts)
                                                   for rad in RADII}
            out[r.key] = per_r
    return out


def score_intervals(result: Result, samples: dict[float, np.ndarray]) -> dict[str, Interval]:
    """``{"ap_0.5": Interval, ...}``: the 95 % percentile interval of every score (:data:`METRICS` at every radius)."""
    return {f"{name}_{rad}": percentile_interval(getattr(result.scores[rad], name), samples[rad][:, col])
            for rad in RADII for col, name in enumerate(METRICS)}


def paired_differences(results: Sequence[Result], datasets: Sequence[Dataset], strides: Sequence[int],
                       samples: dict[Key, dict[float, np.ndarray]]) -> list[dict]:
    """The paired differences of AP0.5 on each data set: each pair of methods at each stride, then each
    method's change from stride 1 (when stride 1 is run). ``results`` in the bench's order."""
    by_key = {r.key: r for r in results if r.key in samples}
    names = list(dict.fromkeys(r.method.name for r in results))
    out: list[dict] = []
    for data in (d.name for d in datasets):
        for stride in strides:
            have = [n for n in names if (data, stride, n) in by_key]
            for i, a in enumerate(have):
                for b in have[i + 1:]:
                    out.append(_difference(f"{a} - {b}", by_key[(data, stride, a)], by_key[(data, stride, b)],
                                           samples))
        if 1 in strides:
            for n in names:
                for stride in strides:
                    if stride != 1 and (data, stride, n) in by_key and (data, 1, n) in by_key:
                        out.append(_difference(f"{n}: stride {stride} - stride 1", by_key[(data, stride, n)],
                                               by_key[(data, 1, n)], samples))
    return out


#: paired differences of AP whose estimate and interval ends all lie within this of 0 are "identical": float32
#: rounding of the same detections (e.g. a stateless detector's strides, or two execution paths), not a difference
IDENTICAL = 1e-6


def _difference(what: str, a: Result, b: Result, samples: dict[Key, dict[float, np.ndarray]]) -> dict:
    iv = paired_interval(a.scores[0.5].ap, b.scores[0.5].ap, samples[a.key][0.5][:, 0], samples[b.key][0.5][:, 0])
    same = not math.isnan(iv.lo) and max(abs(iv.estimate), abs(iv.lo), abs(iv.hi)) < IDENTICAL
    return {"data": a.data, "stride": a.stride, "difference": what, "metric": "ap_0.5", "estimate": num(iv.estimate),
            "lo": num(iv.lo), "hi": num(iv.hi), "identical": same,
            "resolved": None if math.isnan(iv.lo) or same else not iv.spans_zero}
