"""The streaming runner: feeds any detector its streams of a recording at a temporal stride, the way a slower
scanner would deliver them, and collects its detections on the scored scans (``crowdsim-eval``,
``crowdsim-bench`` and the trainer's validation all run detectors through here).

With stride ``S`` and context ``K``, each scored scan ``j`` is predicted after a fresh sequence of the scans
``j - (K-1) S, ..., j - S, j`` (those that exist); with ``K = 0`` the whole recording streams instead, in ``S``
interleaved sequences (scans ``p, p + S, p + 2S, ...`` for each phase ``p``), and each scored scan has all of
its phase's earlier scans as context, as a deployed detector would run.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from detector.nets.postprocess import PostprocessConfig
from detector.runtime.protocol import is_stateless

__all__ = ["ScanPrediction", "RecordingPredictions", "context_rows", "AnnotatedRecording", "PredictingDetector",
           "stream_plan", "predict_recording", "StreamTiming", "detect_recordings", "scans_fed", "predict_split",
           "predict_recordings", "associating"]


@dataclass(frozen=True)
class ScanPrediction:
    """Network output for one annotated scan: the checked scan (N,), pred_cls (N',), pred_reg (N', 2)."""

    row: int
    seq: int
    scan: np.ndarray
    pred_cls: np.ndarray
    pred_reg: np.ndarray
    persons: np.ndarray
    ignore: np.ndarray | None = None      # (k,) bool: don't-care persons (detector.eval.scored), None: all count


@dataclass(frozen=True)
class RecordingPredictions:
    name: str
    scans: tuple[ScanPrediction, ...]


def context_rows(row: int, stride: int, context: int) -> list[int]:
    """Rows fed for annotated row ``row`` with ``context`` K > 0: ``row - (K-1) S, ..., row`` (>= 0), oldest first."""
    return [r for r in range(row - (context - 1) * stride, row + 1, stride) if r >= 0]


class AnnotatedRecording(Protocol):
    """What the streaming loops read of a recording (:class:`detector.data.drow.Recording` and the bench's
    ``BenchSequence`` have it): ``name``, ``seqs (S,)``, ``scans (S, N)``, ``persons`` (one ``(k, 2)``
    array of ``(r, phi)`` per annotated scan) and ``annotation_index() -> (A,)`` rows of the annotated scans."""

    name: str
    seqs: np.ndarray
    scans: np.ndarray
    persons: Sequence[Any]

    def annotation_index(self) -> np.ndarray:
        """Rows of the annotated scans, ascending."""


class PredictingDetector(Protocol):
    """A detector whose raw per-point predictions can be cached and grouped later (``--tune-postprocess``):
    :class:`detector.Detector` has it. Any :class:`detector.runtime.protocol.PersonDetector` is scored through
    :func:`detect_recordings` instead."""

    def reset(self) -> None:
        """Forget the sequence."""

    def observe(self, scan: Any) -> None:
        """Advance the sequence by an unscored scan."""

    def predict(self, scan: Any) -> tuple[np.ndarray, np.ndarray]:
        """Advance the sequence and return ``(pred_cls (N',), pred_reg (N', 2))``."""

    def check_scan(self, scan: Any) -> np.ndarray:
        """The scan as the network sees it, float32 ``(N,)``."""

    def postprocess_predictions(self, scan: np.ndarray, pred_cls: np.ndarray, pred_reg: np.ndarray,
                                config: PostprocessConfig | None = None) -> tuple:
        """``(dets_xy (K, 2), dets_cls (K,), instance_mask)`` of cached predictions."""


def stream_plan(rec: AnnotatedRecording, stride: int = 1, context: int = 1) -> list[list[tuple[int, int]]]:
    """The fresh streams a recording is fed as: each a list of ``(row, a)``, oldest first, where ``a`` is the
    annotated scan scored at that row (its index in ``rec.annotation_index()``) or -1 for a scan that is only
    observed. See the module docstring for ``stride`` and ``context``; every annotated scan is scored once.
    """
    if stride < 1 or context < 0:
        raise ValueError(f"stream_plan: stride {stride} must be >= 1 and context {context} >= 0")
    ann_rows = rec.annotation_index().tolist()
    if context > 0:
        return [[(r, -1) for r in context_rows(row, stride, context)[:-1]] + [(row, a)]
                for a, row in enumerate(ann_rows)]
    wanted = {row: a for a, row in enumerate(ann_rows)}
    streams = []
    for phase in range(stride):
        rows = [r for r in wanted if r % stride == phase]
        if rows:
            streams.append([(r, wanted.get(r, -1)) for r in range(phase, max(rows) + 1, stride)])
    return streams


def predict_recording(detector: PredictingDetector, rec: AnnotatedRecording, stride: int = 1,
                      context: int = 1) -> RecordingPredictions:
    """Run ``detector`` over a recording; its raw predictions for the annotated scans (:func:`stream_plan`)."""
    out: dict[int, ScanPrediction] = {}
    for stream in stream_plan(rec, stride, context):
        detector.reset()
        for row, a in stream:
            if a < 0:
                detector.observe(rec.scans[row])
                continue
            pred = detector.predict(rec.scans[row])
            ignore = getattr(rec, "ignore", None)
            out[a] = ScanPrediction(row=row, seq=int(rec.seqs[row]), scan=detector.check_scan(rec.scans[row]),
                                    pred_cls=pred[0], pred_reg=pred[1], persons=np.array(rec.persons[a]),
                                    ignore=None if ignore is None else np.asarray(ignore[a], bool))
    return RecordingPredictions(rec.name, tuple(out[a] for a in range(len(rec.annotation_index()))))


@dataclass
class StreamTiming:
    """Detector time of the scored scans: ``calls`` scored scans in ``seconds``; context scans are not timed
    (with batched streams: the batches that score at least one scan)."""

    calls: int = 0
    seconds: float = 0.0


def detect_recordings(detector, recs: Sequence[AnnotatedRecording], stride: int = 1, context: int = 1, *,
                      timing: StreamTiming | None = None, tick: Callable[[int], None] | None = None,
                      max_slots: int = 64) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Detections ``(xy (K, 2), scores (K,))`` of any :class:`detector.runtime.protocol.PersonDetector` on the annotated
    scans of each recording, fed as :func:`stream_plan`'s streams; ``(xy, scores, links)`` for a detector that
    gives tracklet links (:func:`associating`).

    A stateless detector (``stateless = True``, :func:`is_stateless`) is fed only the scored scans. Otherwise one
    stream at a time (``reset``, ``observe``, ``__call__``), or, when the detector has the batched
    ``detect_streams`` (:class:`detector.runtime.protocol.StreamBatcher`), up to ``max_slots`` streams in lockstep,
    one scan of each per call. Outputs are taken as the detector gives them: wrap a plug-in in
    :class:`detector.runtime.protocol.CheckedDetector` first. ``tick(n)``: called with the scans fed.
    """
    timing = StreamTiming() if timing is None else timing
    tick = tick or (lambda n: None)
    links = associating(detector)
    if is_stateless(detector):
        # its detections depend on the scored scan alone: it is fed those only, in one stream a recording, at
        # any stride or context (crowdsim-eval and crowdsim-bench alike)
        plans = [(i, [(int(r), a) for a, r in enumerate(rec.annotation_index())]) for i, rec in enumerate(recs)]
    else:
        plans = [(i, stream) for i, rec in enumerate(recs) for stream in stream_plan(rec, stride, context)]
    out: list[list] = [[None] * len(rec.annotation_index()) for rec in recs]
    clock = time.perf_counter
    if callable(getattr(detector, "detect_streams", None)) and getattr(detector, "batched", True):
        _detect_batched(detector, recs, plans, out, timing, tick, max(1, int(max_slots)), links)
    else:
        for i, stream in plans:
            detector.reset()
            scans = recs[i].scans
            for row, a in stream:
                if a < 0:
                    detector.observe(scans[row])
                else:
                    t0 = clock()
                    res = detector(scans[row])
                    timing.seconds += clock() - t0
                    timing.calls += 1
                    out[i][a] = (res[0], res[1], links.last_links) if links else (res[0], res[1])
                tick(1)
    return out


def associating(detector):
    """The detector (inside a :class:`~detector.runtime.protocol.CheckedDetector`, if wrapped) that gives tracklet
    links (``associations = True``: ``last_links`` after a call, ``last_stream_links`` after ``detect_streams``), or
    None."""
    inner = getattr(detector, "det", detector)
    return inner if getattr(inner, "associations", False) is True else None


def _detect_batched(detector, recs, plans, out, timing: StreamTiming, tick, max_slots: int, links=None) -> None:
    """Lockstep streams: each slot runs one stream; a finished stream's slot takes the next one (``new``)."""
    detector.reset()
    queue = list(reversed(plans))
    active: dict[int, tuple[int, list, int]] = {}        # slot -> (recording, stream, next position)
    fresh: set[int] = set()
    for slot in range(min(max_slots, len(queue))):
        i, stream = queue.pop()
        active[slot] = (i, stream, 0)
        fresh.add(slot)
    while active:
        slots = np.array(sorted(active), np.int64)
        ranges = np.stack([recs[active[s][0]].scans[active[s][1][active[s][2]][0]] for s in slots])
        ann = np.array([active[s][1][active[s][2]][1] for s in slots], np.int64)
        new = np.array([s in fresh for s in slots], bool)
        t0 = time.perf_counter()
        res = detector.detect_streams(ranges, slots, new, ann >= 0)
        if (ann >= 0).any():
            timing.seconds += time.perf_counter() - t0
            timing.calls += int((ann >= 0).sum())
        fresh.clear()
        row_links = links.last_stream_links if links else None
        for b, (s, a, r) in enumerate(zip(slots.tolist(), ann.tolist(), res)):
            i, stream, pos = active[s]
            if a >= 0:
                out[i][a] = (r[0], r[1], row_links[b]) if links else (r[0], r[1])
            if pos + 1 < len(stream):
                active[s] = (i, stream, pos + 1)
            elif queue:
                j, nxt = queue.pop()
                active[s] = (j, nxt, 0)
                fresh.add(s)
            else:
                del active[s]
        tick(len(slots))


class _Ticking:
    """A detector seen through :func:`predict_recording` that advances a progress bar on every scan it is fed."""

    def __init__(self, det, tick) -> None:
        self.det, self.tick = det, tick

    def reset(self) -> None:
        self.det.reset()

    def check_scan(self, scan):
        return self.det.check_scan(scan)

    def observe(self, scan) -> None:
        self.det.observe(scan)
        self.tick(1)

    def predict(self, scan):
        out = self.det.predict(scan)
        self.tick(1)
        return out


def scans_fed(rec, stride: int, context: int) -> int:
    """How many scans :func:`predict_recording` feeds the detector for ``rec`` (the progress bar's total)."""
    rows = rec.annotation_index()
    if context > 0:
        return int(sum(len(context_rows(int(r), stride, context)) for r in rows))
    last = {}
    for r in rows.tolist():
        last[r % stride] = max(last.get(r % stride, -1), r)
    return int(sum(len(range(phase, end + 1, stride)) for phase, end in last.items()))


def predict_split(detector, root: str | Path, split: str, stride: int = 1, context: int = 1,
                  progress: bool = True) -> list[RecordingPredictions]:
    """:func:`predict_recording` over every recording of ``ROOT/<split>``.

    Every recording is read (and so checked) before the detector runs; the progress bar counts scans.
    """
    from detector.data.drow import list_recordings, read_recording

    paths = list_recordings(Path(root) / split)
    if not paths:
        raise ValueError(f"no recordings (*.bag.csv) in {Path(root) / split}")
    return predict_recordings(detector, [read_recording(p) for p in paths], stride, context, progress, split)


def predict_recordings(detector, recs: Sequence[AnnotatedRecording], stride: int = 1, context: int = 1,
                       progress: bool = True, desc: str = "") -> list[RecordingPredictions]:
    """:func:`predict_recording` over ``recs`` (read and checked already); the progress bar counts scans."""
    from tqdm import tqdm

    preds = []
    with tqdm(total=sum(scans_fed(r, stride, context) for r in recs), desc=desc, unit="scan",
              disable=not progress, leave=False, file=sys.stderr) as bar:
        det = _Ticking(detector, bar.update)
        for rec in recs:
            preds.append(predict_recording(det, rec, stride=stride, context=context))
    return preds
