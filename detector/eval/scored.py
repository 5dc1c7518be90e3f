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
    seqs: np.ndarray                 # (S,) the recording's seq numbers
    scans: np.ndarray                # (S, N) float32
    times: np.ndarray                # (S,) seconds
    rows: np.ndarray                 # (A,) rows of the scored scans
    persons: list                    # A arrays (k, 2) of (r, phi)
    ignore: list                     # A arrays (k,) bool: don't-care (min_beams)
    beams: list | None               # A arrays (k,) beams on each person, or None
    truth: object | None = None      # detector.data.sidecar.SceneTruth of a crowdsim recording, else None
    odometry: np.ndarray | None = None   # (S, 3) each scan's odometry pose (x, y, theta), else None

    def annotation_index(self) -> np.ndarray:
        return self.rows


#: ``read_scored(sidecars=)``: where the crowdsim label sidecar comes from
SIDECARS = ("auto", "required", "ignored")


def read_scored(paths: Sequence[Path], *, burn_in: int = 0, min_beams: int = 0, max_scans: int | None = None,
                sidecars: str = "auto") -> list[ScoredRecording]:
    """Read DROW recordings and keep what a score counts (see the module docstring): the one reader of
    ``crowdsim-eval``, ``crowdsim-bench`` and the tuning scripts.

    ``max_scans``: only each recording's first scans (smoke runs, tuning). ``sidecars``: ``"auto"`` (crowdsim-eval)
    reads beam counts and the simulator's truth from the label sidecar where there is one that describes these
    persons; ``"required"`` (a simulated bench suite) refuses a recording without one, or whose sidecar's persons
    differ from its ``.wp`` file's (a damaged suite, never scored as if whole); ``"ignored"`` reads none (the
    real DROW split)."""
    from detector.data import drow, sidecar
    from detector.data.labels import AgentClass

    if sidecars not in SIDECARS:
        raise ValueError(f"read_scored: sidecars = {sidecars!r}: not one of {SIDECARS}")
    out = []
    for p in paths:
        rec = drow.read_recording(p)
        end = rec.num_scans if max_scans is None else min(int(max_scans), rec.num_scans)
        rows = rec.annotation_index()
        persons = [np.asarray(rec.persons[i], np.float64).reshape(-1, 2) for i in range(rec.num_annotated)]
        beams = truth = None
        keep = scored_rows(rows, burn_in, end)
        has_side = sidecars == "required" or (
            sidecars == "auto" and Path(f"{drow.recording_prefix(p)}.{sidecar.LABELS_SUFFIX}").is_file())
        if has_side:
            side = sidecar.read_labels(p)         # "required" and missing: DrowFormatError naming the file
            if sidecars == "required":
                m = side["agent_written"] & (side["agent_class"] == int(AgentClass.PERSON))
                for s, x in zip(rec.annotated_seqs, persons):        # the same persons, in the same order
                    if not np.array_equal(side["agent_rphi"][m & (side["agent_seq"] == s)], x):
                        raise ValueError(f"{p}: the sidecar's persons of seq {s} differ from the .wp file's")
            beams = sidecar.person_beams(side, rec.annotated_seqs, persons)
            if beams is None and sidecars == "required":
                raise ValueError(f"{p}: its label sidecar has no beam counts for its persons (not crowdsim-generate's)")
            if beams is not None:             # the sidecar describes these very persons: its truth is theirs
                truth = sidecar.scene_truth(side, list(rec.annotated_seqs), keep, end)
        persons = [x for x, k in zip(persons, keep) if k]
        beams = None if beams is None else [b for b, k in zip(beams, keep) if k]
        ignore = [dont_care(None if beams is None else beams[i], len(x), min_beams) for i, x in enumerate(persons)]
        out.append(ScoredRecording(rec.name, rec.seqs[:end], rec.scans[:end], rec.times[:end], rows[keep], persons,
                                   ignore, beams, truth, _odometry(rec, end)))
    return out


def _odometry(rec, end: int) -> np.ndarray | None:
    """``(S, 3)`` the odometry pose ``(x, y, theta)`` of each of the first ``end`` scans from the recording's
    ``.odom2`` (matched by seq), or None where it has none for some scan."""
    odo, seqs = rec.odometry, rec.seqs[:end]
    if odo is None or not len(odo):
        return None
    at = np.searchsorted(odo[:, 0], seqs)
    if np.any(at >= len(odo)) or not np.array_equal(odo[np.minimum(at, len(odo) - 1), 0], seqs):
        return None
    return np.ascontiguousarray(odo[at][:, 2:5], np.float64)
