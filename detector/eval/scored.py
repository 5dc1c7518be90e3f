"""Which annotated scans and persons a score counts: the one rule ``crowdsim-eval``, ``crowdsim-bench`` and the
trainer's validation share.

* **burn-in**: the annotated scans in a recording's first ``burn_in`` rows are streamed but not scored (the
  bench burns each recording in once, at its largest stride: ``benchmarks.bench.suite.burn_in_for``);
* **don't care**: a person hit by fewer than ``min_beams`` laser beams (the crowdsim label sidecar's counts,
  :func:`detector.data.sidecar.person_beams`) can neither be missed nor hit (:func:`dont_care`); data without
  beam counts (the real DROW data) count everyone;
* **only what the manifest lists**: a generated data set is read through its manifest
  (:func:`detector.data.manifest.check_dataset` refuses a recording it does not list).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["ScoredRecording", "dont_care", "scored_rows", "read_scored"]


def dont_care(beams: np.ndarray | None, num_persons: int, min_beams: int) -> np.ndarray:
    """``(k,)`` bool: the persons of one scan that are don't-care, hit by fewer than ``min_beams`` beams (none
    without beam counts or with ``min_beams = 0``)."""
    if beams is None or min_beams <= 0:
        return np.zeros(num_persons, bool)
    return np.asarray(beams) < min_beams


def scored_rows(rows: np.ndarray, burn_in: int, max_scans: int | None = None) -> np.ndarray:
    """``(A,)`` bool: which annotated rows are scored: from ``burn_in`` on (and below ``max_scans``)."""
    rows = np.asarray(rows)
    return (rows >= burn_in) & (rows < (np.iinfo(np.int64).max if max_scans is None else max_scans))


@dataclass(frozen=True, eq=False)
class ScoredRecording:
    """A recording with the annotated scans a score counts (an ``AnnotatedRecording`` of
    :mod:`detector.eval.streaming`): ``persons`` and ``ignore`` per scored scan, ``rows`` their rows; ``beams``
    per scored scan (None: no beam counts)."""

    name: str
    seqs: np.ndarray
    scans: np.ndarray
    times: np.ndarray
    rows: np.ndarray
    persons: list
    ignore: list
    beams: list | None
    truth: object | None = None      # detector.data.sidecar.SceneTruth of a crowdsim recording, else None

    def annotation_index(self) -> np.ndarray:
        return self.rows


def read_scored(paths: Sequence[Path], *, burn_in: int = 0, min_beams: int = 0) -> list[ScoredRecording]:
    """Read DROW recordings and keep what a score counts (see the module docstring); beam counts come from the
    crowdsim label sidecar beside each recording where there is one."""
    from detector.data import drow, sidecar

    out = []
    for p in paths:
        rec = drow.read_recording(p)
        rows = rec.annotation_index()
        persons = [np.asarray(rec.persons[i], np.float64).reshape(-1, 2) for i in range(rec.num_annotated)]
        beams = truth = None
        keep = scored_rows(rows, burn_in)
        if Path(f"{drow.recording_prefix(p)}.{sidecar.LABELS_SUFFIX}").is_file():
            side = sidecar.read_labels(p)
            beams = sidecar.person_beams(side, rec.annotated_seqs, persons)
            if beams is not None:             # the sidecar describes these very persons: its truth is theirs
                truth = sidecar.scene_truth(side, list(rec.annotated_seqs), keep, rec.num_scans)
        persons = [x for x, k in zip(persons, keep) if k]
        beams = None if beams is None else [b for b, k in zip(beams, keep) if k]
        ignore = [dont_care(None if beams is None else beams[i], len(x), min_beams) for i, x in enumerate(persons)]
        out.append(ScoredRecording(rec.name, rec.seqs, rec.scans, rec.times, rows[keep], persons, ignore, beams,
                                   truth))
    return out
