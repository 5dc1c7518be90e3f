"""Training samples of a DROW data set: the scans around each annotated scan and their regression targets.

A :class:`DrowSamples` split reads its recordings with :mod:`detector.data.drow` (the file format) and computes
each sample's targets with :mod:`detector.nets.targets`; :func:`flip_sample` is the left-right mirror augmentation.
numpy only (the torch adapter is :mod:`detector.train.torch_data`).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from detector.data.drow import (DROW_ANGLE_INCREMENT, DrowFormatError, Recording, _count_lines, _readonly, laser_phi,
                                list_recordings, read_recording, recording_prefix)
from detector.nets.targets import flip_targets, regression_targets

__all__ = ["DrowSample", "DrowSamples", "flip_sample"]


@dataclass(frozen=True, eq=False)
class DrowSample:
    """One sample: T scans ending at scan ``row`` of ``recording``, oldest first.

    ``scans`` (T, N) float32, ``rows`` (T,) their rows in the recording, ``phi`` (N,) float64,
    ``persons`` / ``walkers`` / ``wheelchairs`` (k, 2) float64 (r, phi) of the last scan,
    ``target_cls`` (N,) int64 and ``target_reg`` (N, 2) float32 of the last scan (None when the
    scan is not annotated, or targets are off), ``annotated``, ``recording`` (name), ``seq``.
    """

    scans: np.ndarray
    rows: np.ndarray
    phi: np.ndarray
    persons: np.ndarray
    walkers: np.ndarray
    wheelchairs: np.ndarray
    target_cls: np.ndarray | None
    target_reg: np.ndarray | None
    annotated: bool
    recording: str
    seq: int
    row: int
    time: float
    flipped: bool = False


def flip_sample(sample: DrowSample) -> DrowSample:
    """The left-right mirror image: beams reversed, annotation angles negated, targets flipped.

    The mirror of beam ``i`` must be beam ``N-1-i``, i.e. ``phi`` antisymmetric; checked to 1e-12
    (exact for :func:`laser_phi`, 2.2e-16 for the published linspace phi).
    """
    phi = sample.phi
    if not np.allclose(phi[::-1], -phi, rtol=0.0, atol=1e-12):
        raise ValueError("flip_sample: phi is not symmetric about the x axis; a left-right flip would move beams")

    def neg(a: np.ndarray) -> np.ndarray:
        out = np.array(a, dtype=np.float64, copy=True)
        out[:, 1] = -out[:, 1]
        return out

    cls, reg = (None, None)
    if sample.target_cls is not None:
        cls, reg = flip_targets(sample.target_cls, sample.target_reg)
    return DrowSample(scans=np.ascontiguousarray(sample.scans[:, ::-1]), rows=sample.rows, phi=phi,
                      persons=neg(sample.persons), walkers=neg(sample.walkers), wheelchairs=neg(sample.wheelchairs),
                      target_cls=cls, target_reg=reg, annotated=sample.annotated, recording=sample.recording,
                      seq=sample.seq, row=sample.row, time=sample.time, flipped=not sample.flipped)


class DrowSamples:
    """The samples of one split: every annotated scan (or every scan, ``all_scans=True``).

    A sample is the ``num_scans`` scans ending at the sample's scan, ``stride`` scans apart
    (rows ``j - stride*(T-1), ..., j - stride, j``), oldest first. Near the start of a recording the
    rows before 0 are clipped to 0: the recording's first scan is repeated (the published DROW
    loader's padding). Targets (:func:`detector.nets.targets.regression_targets`) are those of the
    last scan.

    Recordings are parsed on first use and kept in an LRU cache of ``cache_size`` recordings
    (None: keep all, so each is parsed once; with a bounded cache draw samples recording by
    recording, e.g. :meth:`cache_friendly_order`). Indexing only counts lines. The cache is not
    pickled (DataLoader workers each build their own).
    """

    def __init__(self, root: str | Path, split: str, num_scans: int = 1, stride: int = 1, *,
                 all_scans: bool = False, cache_size: int | None = None, targets: bool = True,
                 person_only: bool = True, radius_person: float = 0.35, radius_walker: float = 0.4,
                 radius_wheelchair: float = 0.6, phi: np.ndarray | None = None,
                 angle_increment: float = DROW_ANGLE_INCREMENT) -> None:
        for nm, v in (("num_scans", num_scans), ("stride", stride)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"DrowSamples: {nm} = {v!r} must be an integer >= 1")
        if cache_size is not None and (not isinstance(cache_size, int) or cache_size < 1):
            raise ValueError(f"DrowSamples: cache_size = {cache_size!r} must be None or an integer >= 1")
        self.root, self.split = Path(root), split
        self.num_scans, self.stride = int(num_scans), int(stride)
        self.all_scans, self.cache_size, self.targets = all_scans, cache_size, targets
        self.target_kwargs = dict(person_only=person_only, radius_person=radius_person,
                                  radius_walker=radius_walker, radius_wheelchair=radius_wheelchair)
        self._phi = None if phi is None else _readonly(np.asarray(phi, dtype=np.float64))
        self.angle_increment = float(angle_increment)
        self.paths = list_recordings(self.root / split)
        counts = []
        for p in self.paths:
            if all_scans:
                counts.append(_count_lines(p.read_bytes()))
            else:
                wp = Path(f"{recording_prefix(p)}.wp")
                counts.append(_count_lines(wp.read_bytes()) if wp.exists() else 0)
        self._counts = np.array(counts, dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(self._counts)]).astype(np.int64)
        self._cache: OrderedDict[int, tuple[Recording, np.ndarray, np.ndarray]] = OrderedDict()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()
        return state

    def __len__(self) -> int:
        return int(self._starts[-1])

    @property
    def counts(self) -> np.ndarray:
        """Samples per recording, (R,)."""
        return self._counts.copy()

    def locate(self, index: int) -> tuple[int, int]:
        """(recording number, sample number within it) of a sample index."""
        n = len(self)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"DrowSamples index {index} out of range for {n} samples")
        r = int(np.searchsorted(self._starts, i, side="right") - 1)
        return r, i - int(self._starts[r])

    def recording(self, r: int) -> Recording:
        return self._load(r)[0]

    def read_all(self, keep: bool = True) -> None:
        """Parse every recording now, so that a malformed file fails before any sample is used (naming its
        file and line); ``keep=False`` drops them from the cache afterwards (e.g. when worker processes
        each read their own)."""
        for r in range(len(self.paths)):
            self._load(r)
            if not keep:
                self._cache.clear()

    def _load(self, r: int) -> tuple[Recording, np.ndarray, np.ndarray]:
        hit = self._cache.get(r)
        if hit is not None:
            self._cache.move_to_end(r)
            return hit
        rec = read_recording(self.paths[r])
        n_expected = int(self._counts[r])
        n_found = rec.num_scans if self.all_scans else rec.num_annotated
        if n_found != n_expected:
            raise DrowFormatError(f"{self.paths[r]}: {n_found} samples, but {n_expected} when the split was indexed "
                             f"(files changed?)")
        ann_idx = rec.annotation_index()
        if self._phi is not None:
            if self._phi.shape != (rec.num_beams,):
                raise ValueError(f"{self.paths[r]}: {rec.num_beams} beams but phi has shape {self._phi.shape}")
            phi = self._phi
        else:
            phi = _readonly(laser_phi(rec.num_beams, self.angle_increment))
        entry = (rec, ann_idx, phi)
        self._cache[r] = entry
        if self.cache_size is not None:
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return entry

    def rows_for(self, row: int) -> np.ndarray:
        """The T rows of the sample ending at ``row``, oldest first, clipped at 0."""
        back = self.stride * np.arange(self.num_scans - 1, -1, -1, dtype=np.int64)
        return np.maximum(row - back, 0)

    def __getitem__(self, index: int) -> DrowSample:
        r, k = self.locate(index)
        rec, ann_idx, phi = self._load(r)
        if self.all_scans:
            row = k
            a = int(np.searchsorted(rec.annotated_seqs, rec.seqs[row]))
            annotated = a < rec.num_annotated and rec.annotated_seqs[a] == rec.seqs[row]
        else:
            a, row, annotated = k, int(ann_idx[k]), True
        rows = self.rows_for(row)
        empty = np.zeros((0, 2), dtype=np.float64)
        if annotated:
            persons, walkers, wcs = (np.array(rec.persons[a]), np.array(rec.walkers[a]), np.array(rec.wheelchairs[a]))
        else:
            persons, walkers, wcs = empty, empty.copy(), empty.copy()
        scans = rec.scans[rows]  # fancy indexing: a fresh writable copy
        cls = reg = None
        if annotated and self.targets:
            cls, reg = regression_targets(scans[-1], phi, persons, walkers, wcs, **self.target_kwargs)
        return DrowSample(scans=scans, rows=rows, phi=phi, persons=persons, walkers=walkers, wheelchairs=wcs,
                          target_cls=cls, target_reg=reg, annotated=bool(annotated), recording=rec.name,
                          seq=int(rec.seqs[row]), row=int(row), time=float(rec.times[row]))

    def cache_friendly_order(self, seed: int | None = None) -> np.ndarray:
        """A random permutation of all indices that visits recordings one at a time (random order
        of recordings, random order within each), so a small cache parses each recording once."""
        rng = np.random.default_rng(seed)
        parts = [self._starts[r] + rng.permutation(int(self._counts[r])) for r in rng.permutation(len(self.paths))]
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)
