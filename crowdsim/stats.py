"""``crowdsim-stats``: how a DROW-format data set looks, by the statistics of real DROW v2 scans.

    crowdsim-stats data/sim                         # a data set root (every split), a split folder or a recording
    crowdsim-stats data/sim ~/DROW-v2 --json stats.json

Every statistic is defined as in ``REALISM.md`` of the development set-up (after the published DROW v2
figures of ``pseusys/lidar-vision``), per recording over consecutive scans, and pooled over all recordings
given (``changes over 0.5 m`` is also given as its range over recordings, as published):

- **invalid**: a reading ``>= 29.95`` (DROW's "no return" is 29.96), non-finite, or ``<= 0``. The invalid
  share is invalid readings over all readings.
- **invalid runs in time**: per beam, maximal runs of consecutive invalid scans; a run of 1-2 scans is a
  flicker. Shares of the invalid readings that lie in runs of ``>= 26`` scans and in flickers (a run cut by a
  recording's start or end counts with the length it has).
- **jitter**: ``|r(t+1) - r(t)|`` per beam over consecutive scans where both readings are valid, "under
  10 m" meaning ``r(t) < 10``; its median (to 0.1 mm) and the share of those pairs above 0.5 m.
- **spike (A-B-A)**: three consecutive valid readings ``a, b, c`` of a beam with ``|b-a| > 0.3``,
  ``|c-b| > 0.3`` and ``|c-a| <= 0.1``; **step (A-B-B)**: ``|b-a| > 0.3`` and ``|c-b| <= 0.1``; both as
  shares of the valid triples.
- **scan rate**: per recording ``(scans - 1) / (last time - first time)``, the mean over recordings.
- **persons per annotated scan**: ``.wp`` entries over annotated scans (a scan is annotated when its
  ``.wp``/``.wa``/``.wc`` lines exist, even empty); **wheelchair and walker users** likewise from ``.wc`` and
  ``.wa``; **annotations beyond 10 m / 15 m**: share of all annotated objects farther from the laser.
- **odometry per scan**: mean translation between consecutive ``.odom2`` poses, cm.
- **mean valid reading**: the mean and sd of every valid reading, every scan.
- **invalid near annotated objects / elsewhere**: on annotated scans, the invalid share of the beams whose
  direction lies within the angle a 0.5 m circle around any annotated object subtends,
  ``|phi_beam - phi_obj| <= arcsin(0.5 / r)`` (every beam when ``r <= 0.5``), and of the other beams.

Input and output. Every recording is read once (one reached through two paths is refused); its seqs must be
whole numbers that increase, as every reader of the format requires, and a malformed line is named by its
number. ``--json`` is never one of the inputs (whatever the path's spelling or links) nor inside an input
folder (a folder given, a recording's folder, the data set root above a split); an existing file is replaced
only when it is an earlier ``--json`` of this command (its ``"format": "crowdsim-stats/1"``) and ``--force``
is given. A missing folder is made; a folder that cannot take the file is refused before the work; a failure
removes what was made; the table is printed once the file is written.

It streams: each ``.csv`` is parsed block by block (pyarrow's streaming CSV reader) and only running sums,
a histogram of the jitter (0.1 mm bins) and two scans of context are kept, so memory does not grow with
the data set. REALISM.md's "persons that moved less than 0.5 m" has no definition there (DROW has no
identities), so it is not computed.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from detector.data import drow
from detector.data.jsonio import write_json_atomic

PROG = "crowdsim-stats"
__all__ = ["DatasetStats", "dataset_stats", "find_recordings", "find_all_recordings", "DROW_V2", "main"]

INVALID_FROM = 29.95        # readings at or above are no return (DROW writes 29.96, sometimes 29.98 / 29.99)
FLICKER_MAX = 2             # scans
LONG_RUN = 26               # scans: about 2 s at 12.7 Hz
NEAR = 10.0                 # m: "under 10 m"
BIG_CHANGE = 0.5            # m
SPIKE_JUMP = 0.3            # m
SPIKE_BACK = 0.1            # m
NEAR_OBJECT = 0.5           # m: radius of the circle around an annotated object that makes a beam "near" it
JITTER_BIN = 1e-4           # m: the median's resolution
JITTER_BINS = 300_001       # up to 30 m
BLOCK_BYTES = 16 << 20

#: DROW v2 as published (REALISM.md): key -> (value, how it is shown)
DROW_V2: dict[str, tuple[float | None, str]] = {
    "scan_rate_hz": (12.7, "12.7 Hz (12.4-12.7)"),
    "invalid_share": (0.1198, "11.98 %"),
    "invalid_in_long_runs": (0.653, "65.3 %"),
    "invalid_flickers": (0.096, "9.6 %"),
    "spikes_per_valid_triple": (0.0034, "0.34 %"),
    "steps_per_valid_triple": (None, "-"),
    "median_jitter_under_10m_mm": (10.0, "10 mm"),
    "changes_over_0p5m_under_10m": (None, "2.3-5.3 % (over recordings)"),
    "smallest_reading_m": (0.05, "0.05 m"),
    "zero_negative_nonfinite": (0, "0"),
    "odometry_per_scan_cm": (0.32, "0.32 cm"),
    "annotated_scan_share": (0.050, "5.0 %"),
    "persons_per_annotated_scan": (0.81, "0.81 (test)"),
    "aid_users_per_annotated_scan": (1.05, "1.05 (test)"),
    "annotations_beyond_10m": (0.073, "7.3 %"),
    "annotations_beyond_15m": (0.009, "0.9 %"),
    "mean_valid_reading_m": (5.07, "5.07 m (sd 3.54)"),
    "invalid_near_objects": (0.0829, "8.29 %"),
    "invalid_elsewhere": (0.1266, "12.66 %"),
}


class StatsError(ValueError):
    """A data set that cannot be measured (missing, malformed): one line naming the file."""


# ----------------------------------------------------------------------------------------------
# finding recordings
# ----------------------------------------------------------------------------------------------
def find_recordings(path: str | Path) -> list[Path]:
    """The ``.csv`` of every recording under ``path``: a data set root (its split folders), a split folder,
    a recording's ``.csv`` or its prefix ``<name>.bag``."""
    p = Path(path)
    if p.is_file() or Path(f"{p}.csv").is_file():
        csv = p if p.suffix == ".csv" else Path(f"{p}.csv")
        if not csv.is_file():
            raise StatsError(f"{p}: not a DROW recording (.bag.csv)")
        return [csv]
    if not p.is_dir():
        raise StatsError(f"{p}: no such file or folder")
    found = drow.list_recordings(p)
    if not found:
        for sub in sorted(q for q in p.iterdir() if q.is_dir() and not q.name.startswith(".")):
            found += drow.list_recordings(sub)
    if not found:
        raise StatsError(f"{p}: no DROW recordings (*.bag.csv) in it or in its split folders")
    return found


def find_all_recordings(paths: Sequence[str | Path]) -> list[Path]:
    """:func:`find_recordings` of every path, in order; a recording that two paths reach (a root and its
    split, the same folder twice, a link to it) is refused rather than counted twice.

    Raises:
        StatsError: a path without recordings, or a recording reached twice (naming both paths).
    """
    seen: dict[str, str] = {}
    out = []
    for p in paths:
        for csv in find_recordings(p):
            key = os.path.realpath(csv)
            if key in seen:
                raise StatsError(f"{csv}: reached twice, through PATH {seen[key]!r} and {str(p)!r}: give every "
                                 "recording once")
            seen[key] = str(p)
            out.append(csv)
    return out


# ----------------------------------------------------------------------------------------------
# the accumulators
# ----------------------------------------------------------------------------------------------
@dataclass
class DatasetStats:
    """Running sums over recordings; :meth:`summary` turns them into the statistics."""

    recordings: int = 0
    scans: int = 0
    readings: int = 0
    invalid: int = 0
    bad_values: int = 0                  # zero, negative or non-finite
    smallest: float = math.inf
    invalid_long: int = 0                # invalid readings in runs >= LONG_RUN
    invalid_flicker: int = 0             # in runs <= FLICKER_MAX
    near_pairs: int = 0
    near_big: int = 0
    triples: int = 0
    spikes: int = 0
    steps: int = 0
    jitter: np.ndarray = field(default_factory=lambda: np.zeros(JITTER_BINS, np.int64))
    rates: list = field(default_factory=list)
    change_shares: list = field(default_factory=list)
    annotated_scans: int = 0
    persons: int = 0
    walkers: int = 0
    wheelchairs: int = 0
    beyond_10: int = 0
    beyond_15: int = 0
    odom_sum: float = 0.0
    odom_steps: int = 0
    valid_sum: float = 0.0               # sum and sum of squares of the valid readings, m, m^2
    valid_sq: float = 0.0
    near_beams: int = 0                  # beams near annotated objects / elsewhere on annotated scans,
    near_invalid: int = 0                # and how many of them are invalid
    else_beams: int = 0
    else_invalid: int = 0

    def summary(self) -> dict[str, Any]:
        """The statistics (shares as fractions, None where nothing was measured) and the counts."""
        def share(a: int, b: int) -> float | None:
            return a / b if b else None

        objects = self.persons + self.walkers + self.wheelchairs
        total = int(self.jitter.sum())
        median = None
        if total:
            k = int(np.searchsorted(np.cumsum(self.jitter), (total + 1) // 2))
            median = round(k * JITTER_BIN * 1000.0, 1)
        cs = self.change_shares
        n_valid = self.readings - self.invalid
        mean = self.valid_sum / n_valid if n_valid else None
        return {
            "scan_rate_hz": float(np.mean(self.rates)) if self.rates else None,
            "invalid_share": share(self.invalid, self.readings),
            "invalid_in_long_runs": share(self.invalid_long, self.invalid),
            "invalid_flickers": share(self.invalid_flicker, self.invalid),
            "spikes_per_valid_triple": share(self.spikes, self.triples),
            "steps_per_valid_triple": share(self.steps, self.triples),
            "median_jitter_under_10m_mm": median,
            "changes_over_0p5m_under_10m": share(self.near_big, self.near_pairs),
            "changes_over_0p5m_range": [min(cs), max(cs)] if cs else None,
            "smallest_reading_m": None if math.isinf(self.smallest) else self.smallest,
            "zero_negative_nonfinite": self.bad_values,
            "odometry_per_scan_cm": 100.0 * self.odom_sum / self.odom_steps if self.odom_steps else None,
            "annotated_scan_share": share(self.annotated_scans, self.scans),
            "persons_per_annotated_scan": share(self.persons, self.annotated_scans),
            "aid_users_per_annotated_scan": share(self.walkers + self.wheelchairs, self.annotated_scans),
            "annotations_beyond_10m": share(self.beyond_10, objects),
            "annotations_beyond_15m": share(self.beyond_15, objects),
            "mean_valid_reading_m": mean,
            "sd_valid_reading_m": math.sqrt(max(self.valid_sq / n_valid - mean * mean, 0.0)) if n_valid else None,
            "invalid_near_objects": share(self.near_invalid, self.near_beams),
            "invalid_elsewhere": share(self.else_invalid, self.else_beams),
            "counts": {"recordings": self.recordings, "scans": self.scans, "readings": self.readings,
                       "annotated_scans": self.annotated_scans, "persons": self.persons, "walkers": self.walkers,
                       "wheelchairs": self.wheelchairs},
        }


class _Runs:
    """Per-beam runs of invalid readings across blocks: closes runs as they end, keeps the open ones."""

    def __init__(self, n: int) -> None:
        self.open = np.zeros(n, np.int64)      # length of the run each beam is in at the end of the last block

    def add(self, invalid: np.ndarray, acc: DatasetStats) -> None:
        T, N = invalid.shape
        ended = (self.open > 0) & ~invalid[0]     # runs that ended exactly at the last block's end
        if ended.any():
            self._count(self.open[ended], acc)
        m = np.zeros((N, T + 2), np.int8)
        m[:, 1:-1] = invalid.T
        d = np.diff(m, axis=1)
        beam_s, start = np.nonzero(d == 1)
        beam_e, end = np.nonzero(d == -1)          # same order: runs are ordered by beam, then time
        length = end - start
        first = start == 0
        length[first] += self.open[beam_s[first]]
        last = end == T                            # still open at the block's end
        self._count(length[~last], acc)
        self.open[:] = 0
        self.open[beam_e[last]] = length[last]

    def close(self, acc: DatasetStats) -> None:
        self._count(self.open[self.open > 0], acc)
        self.open[:] = 0

    @staticmethod
    def _count(closed: np.ndarray, acc: DatasetStats) -> None:
        acc.invalid_long += int(closed[closed >= LONG_RUN].sum())
        acc.invalid_flicker += int(closed[closed <= FLICKER_MAX].sum())


def _malformed(csv: Path, ncols: int, e: Exception, after: int = 0) -> StatsError:
    """What pyarrow refused, by line: the first line (after line ``after``) whose field count differs from
    line 1's or that holds a field that is not a number; pyarrow's words where no line is found."""
    with open(csv, "rb") as f:
        for k, line in enumerate(f, 1):
            text = line.rstrip(b"\r\n")
            if k <= after or not text:           # (pyarrow skips empty lines)
                continue
            fields = text.split(b",")
            if len(fields) != ncols:
                return StatsError(f"{csv}: line {k}: {len(fields)} fields, line 1 has {ncols} (seq,time,r_0,...)")
            for j, x in enumerate(fields):
                try:
                    float(x)
                except ValueError:
                    return StatsError(f"{csv}: line {k}: field {j + 1} = {x.decode('ascii', 'replace')[:24]!r}: "
                                      "not a number")
    return StatsError(f"{csv}: after line {after}: {str(e).splitlines()[0]}")


def _check_seqs(csv: Path, block: np.ndarray, line0: int, last: int | None) -> np.ndarray:
    """The block's seqs (int64): whole numbers, each greater than the one before (``last``: the previous
    block's last), as every reader of the DROW format requires; ``line0`` is the block's first line."""
    col, t = block[:, 0], block[:, 1]
    bad = np.flatnonzero(~np.isfinite(col) | (col != np.floor(col)) | ~np.isfinite(t))
    if bad.size:
        k = int(bad[0])
        what = "seq" if not (np.isfinite(col[k]) and col[k] == np.floor(col[k])) else "time"
        raise StatsError(f"{csv}: line {line0 + k}: {what} = {float(block[k, 0 if what == 'seq' else 1])!r}: "
                         + ("not a whole number" if what == "seq" else "not a finite number"))
    seqs = col.astype(np.int64)
    prev = np.r_[last if last is not None else np.iinfo(np.int64).min, seqs[:-1]]
    bad = np.flatnonzero(seqs <= prev)
    if bad.size:
        k = int(bad[0])
        raise StatsError(f"{csv}: line {line0 + k}: seq {seqs[k]} after {prev[k]}: seqs must increase "
                         "(a repeated or out-of-order scan)")
    return seqs


def _blocks(csv: Path) -> Iterator[np.ndarray]:
    """The ``.csv`` as ``(rows, 2 + N)`` float64 blocks, streamed."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    try:
        with open(csv, "rb") as f:
            head = f.readline()
    except OSError as e:
        raise StatsError(f"{csv}: cannot read: {e.strerror or e}") from None
    if not head.strip():
        raise StatsError(f"{csv}: line 1: empty (no scans)")
    ncols = head.count(b",") + 1
    if ncols < 3:
        raise StatsError(f"{csv}: line 1: expected seq,time,r_0,...,r_(N-1), got {head[:80]!r}")
    names = [f"c{i}" for i in range(ncols)]
    try:
        reader = pcsv.open_csv(csv, read_options=pcsv.ReadOptions(column_names=names, block_size=BLOCK_BYTES),
                               parse_options=pcsv.ParseOptions(delimiter=","),
                               convert_options=pcsv.ConvertOptions(column_types={n: pa.float64() for n in names}))
    except pa.ArrowInvalid as e:                 # the first block is read at once
        raise _malformed(csv, ncols, e) from None
    rows = 0
    while True:
        try:
            batch = reader.read_next_batch()
        except StopIteration:
            return
        except pa.ArrowInvalid as e:
            raise _malformed(csv, ncols, e, after=rows) from None
        if batch.num_rows:
            rows += batch.num_rows
            yield np.stack([c.to_numpy(zero_copy_only=False) for c in batch.columns], axis=1)


def _annotated_objects(csv: Path) -> dict[int, np.ndarray]:
    """Annotated seq -> ``(k, 2)`` ``(r, phi)`` of every annotated object of any class (``k = 0``: none)."""
    try:
        ann_seqs, ann = drow.read_annotations(drow.recording_prefix(csv))
    except ValueError as e:
        raise StatsError(str(e)) from None
    return {int(s): np.concatenate([ann[k][i] for k in ann]) for i, s in enumerate(ann_seqs)}


def _add_near(seqs: np.ndarray, valid: np.ndarray, objects: dict[int, np.ndarray], acc: DatasetStats) -> None:
    """Invalid readings near annotated objects and elsewhere on the annotated scans among ``seqs``."""
    phi = drow.laser_phi(valid.shape[1])
    for k in np.flatnonzero(np.isin(seqs, np.fromiter(objects, np.int64, len(objects)))):
        obj = objects[int(seqs[k])]
        r = obj[:, 0]
        half = np.where(r > NEAR_OBJECT, np.arcsin(NEAR_OBJECT / np.maximum(r, NEAR_OBJECT)), np.inf)
        near = (np.abs(np.angle(np.exp(1j * (phi[None, :] - obj[:, 1:2])))) <= half[:, None]).any(axis=0)
        inv = ~valid[k]
        acc.near_beams += int(np.count_nonzero(near))
        acc.near_invalid += int(np.count_nonzero(inv & near))
        acc.else_beams += int(near.size - np.count_nonzero(near))
        acc.else_invalid += int(np.count_nonzero(inv & ~near))


def _add_scans(csv: Path, acc: DatasetStats, objects: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """The range statistics of one recording (``objects``: its annotated objects, :func:`_annotated_objects`);
    returns its seqs."""
    runs = None
    ctx = None                                   # the last two rows of ranges before this block
    seqs, first_t, last_t, n_scans = [], None, None, 0
    near_pairs0, near_big0 = acc.near_pairs, acc.near_big
    for block in _blocks(csv):
        seqs.append(_check_seqs(csv, block, n_scans + 1, int(seqs[-1][-1]) if seqs else None))
        if first_t is None:
            first_t = float(block[0, 1])
        last_t = float(block[-1, 1])
        r = block[:, 2:]
        T, N = r.shape
        n_scans += T
        if runs is None:
            runs = _Runs(N)
        elif N != runs.open.shape[0]:
            raise StatsError(f"{csv}: line {n_scans - T + 1}: {N} ranges, the lines before have {runs.open.shape[0]}")
        finite = np.isfinite(r)
        acc.bad_values += int(np.count_nonzero(~finite | (r <= 0)))
        valid = finite & (r > 0) & (r < INVALID_FROM)
        acc.readings += r.size
        acc.invalid += int(r.size - np.count_nonzero(valid))
        # per scan, then scan after scan (np.add.accumulate adds in order): the same sums whatever the block size
        rv = np.where(valid, r, 0.0)
        acc.valid_sum = float(np.add.accumulate(np.r_[acc.valid_sum, rv.sum(axis=1)])[-1])
        acc.valid_sq = float(np.add.accumulate(np.r_[acc.valid_sq, (rv * rv).sum(axis=1)])[-1])
        if objects:
            _add_near(seqs[-1], valid, objects, acc)
        if finite.any():
            acc.smallest = min(acc.smallest, float(np.min(r[finite])))
        runs.add(~valid, acc)
        full = r if ctx is None else np.concatenate([ctx[0], r])
        vfull = valid if ctx is None else np.concatenate([ctx[1], valid])
        if full.shape[0] >= 2:
            # the pairs that end in this block (the context's own pair was counted with the last block)
            p0 = max(full.shape[0] - T - 1, 0)
            a, b = full[p0:-1], full[p0 + 1:]
            pair = vfull[p0:-1] & vfull[p0 + 1:]
            near = pair & (a < NEAR)
            d = np.abs(b - a)[near]
            acc.near_pairs += int(d.size)
            acc.near_big += int(np.count_nonzero(d > BIG_CHANGE))
            acc.jitter += np.bincount(np.minimum(np.rint(d / JITTER_BIN).astype(np.int64), JITTER_BINS - 1),
                                      minlength=JITTER_BINS)
        if full.shape[0] >= 3:
            a, b, c = full[:-2], full[1:-1], full[2:]
            tri = vfull[:-2] & vfull[1:-1] & vfull[2:]
            ab, cb = np.abs(b - a) > SPIKE_JUMP, np.abs(c - b)
            acc.triples += int(np.count_nonzero(tri))
            acc.spikes += int(np.count_nonzero(tri & ab & (cb > SPIKE_JUMP) & (np.abs(c - a) <= SPIKE_BACK)))
            acc.steps += int(np.count_nonzero(tri & ab & (cb <= SPIKE_BACK)))
        ctx = (full[-2:], vfull[-2:])
    if runs is None:
        raise StatsError(f"{csv}: no scans")
    runs.close(acc)
    acc.scans += n_scans
    if n_scans > 1 and last_t > first_t:
        acc.rates.append((n_scans - 1) / (last_t - first_t))
    if acc.near_pairs > near_pairs0:
        acc.change_shares.append((acc.near_big - near_big0) / (acc.near_pairs - near_pairs0))
    return np.concatenate(seqs)


def _add_annotations(csv: Path, seqs: np.ndarray, acc: DatasetStats) -> None:
    prefix = drow.recording_prefix(csv)
    try:
        ann_seqs, ann = drow.read_annotations(prefix, seqs)
        odo = drow.read_odometry(prefix)
    except ValueError as e:
        raise StatsError(str(e)) from None
    acc.annotated_scans += int(ann_seqs.shape[0])
    for key, lists in ann.items():
        pts = np.concatenate([np.asarray(p).reshape(-1, 2) for p in lists]) if len(lists) else np.zeros((0, 2))
        setattr(acc, key, getattr(acc, key) + int(pts.shape[0]))
        acc.beyond_10 += int(np.count_nonzero(pts[:, 0] > 10.0))
        acc.beyond_15 += int(np.count_nonzero(pts[:, 0] > 15.0))
    if odo is not None and odo.shape[0] > 1:
        step = np.hypot(np.diff(odo[:, 2]), np.diff(odo[:, 3]))
        acc.odom_sum += float(step.sum())
        acc.odom_steps += int(step.shape[0])


def dataset_stats(paths: Sequence[str | Path], progress: bool = False) -> DatasetStats:
    """The statistics of every recording under ``paths`` (see :func:`find_recordings`), pooled.

    Raises:
        StatsError: a path without recordings, or a malformed file (naming the file and line).
    """
    csvs = find_all_recordings(paths)
    acc = DatasetStats()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(csvs), unit="recording", desc=PROG, file=sys.stderr, dynamic_ncols=True)
    try:
        for csv in csvs:
            seqs = _add_scans(csv, acc, _annotated_objects(csv))
            _add_annotations(csv, seqs, acc)
            acc.recordings += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return acc


# ----------------------------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------------------------
_ROWS = (  # key, label, how to show it
    ("scan_rate_hz", "scan rate (mean over recordings)", "hz"),
    ("invalid_share", "no-return readings", "pct"),
    ("invalid_in_long_runs", "  of them in runs >= 26 scans", "pct"),
    ("invalid_flickers", "  of them flickers (1-2 scans)", "pct"),
    ("spikes_per_valid_triple", "spikes (A-B-A) per valid triple", "pct2"),
    ("steps_per_valid_triple", "steps (A-B-B) per valid triple", "pct2"),
    ("median_jitter_under_10m_mm", "median scan-to-scan change under 10 m", "mm"),
    ("changes_over_0p5m_under_10m", "changes over 0.5 m under 10 m", "pct"),
    ("smallest_reading_m", "smallest reading", "m"),
    ("zero_negative_nonfinite", "zero, negative or non-finite readings", "int"),
    ("odometry_per_scan_cm", "robot odometry per scan", "cm"),
    ("annotated_scan_share", "annotated scans", "pct"),
    ("persons_per_annotated_scan", "persons per annotated scan", "f2"),
    ("aid_users_per_annotated_scan", "wheelchair and walker users per annotated scan", "f2"),
    ("annotations_beyond_10m", "annotations beyond 10 m", "pct"),
    ("annotations_beyond_15m", "annotations beyond 15 m", "pct"),
    ("mean_valid_reading_m", "mean valid reading", "m"),
    ("invalid_near_objects", "no-return readings near annotated objects", "pct2"),
    ("invalid_elsewhere", "  elsewhere on annotated scans", "pct2"),
)


def _show(v: Any, how: str) -> str:
    if v is None:
        return "-"
    return {"pct": lambda x: f"{100 * x:.1f} %", "pct2": lambda x: f"{100 * x:.2f} %", "hz": lambda x: f"{x:.2f} Hz",
            "mm": lambda x: f"{x:g} mm", "m": lambda x: f"{x:.2f} m", "cm": lambda x: f"{x:.2f} cm",
            "int": lambda x: f"{int(x):,}", "f2": lambda x: f"{x:.2f}"}[how](v)


def format_table(summary: dict[str, Any]) -> str:
    """The statistics beside DROW v2's published figures, as an aligned terminal table."""
    rows = []
    for key, label, how in _ROWS:
        ours = _show(summary.get(key), how)
        if key == "changes_over_0p5m_under_10m" and summary.get("changes_over_0p5m_range"):
            lo, hi = summary["changes_over_0p5m_range"]
            ours += f" ({100 * lo:.1f}-{100 * hi:.1f})"
        if key == "mean_valid_reading_m" and summary.get("sd_valid_reading_m") is not None:
            ours += f" (sd {summary['sd_valid_reading_m']:.2f})"
        rows.append((label, ours, DROW_V2[key][1]))
    head = ("statistic", "this data", "DROW v2")
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    line = lambda r: f"{r[0].ljust(w[0])}  {r[1].rjust(w[1])}  {r[2].rjust(w[2])}"  # noqa: E731
    c = summary["counts"]
    foot = (f"{c['recordings']} recordings, {c['scans']:,} scans, {c['readings']:,} readings, "
            f"{c['annotated_scans']:,} annotated scans ({c['persons']:,} persons, {c['walkers']:,} walkers, "
            f"{c['wheelchairs']:,} wheelchairs)")
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, rows), foot])


def _parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description="The realism statistics of DROW-format data (REALISM.md), "
                       "beside the published figures of the real DROW v2.")
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="data set roots (every split), split folders or recordings (.bag.csv)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write the statistics here (never one of the inputs, nor inside their folders)")
    p.add_argument("--force", action="store_true", help="replace an earlier --json of crowdsim-stats")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The ``crowdsim-stats`` command: 0 done, 2 bad input (one line naming it), 130 interrupted."""
    from detector.cli import run_main

    return run_main(PROG, _run, argv, interrupted="nothing was written")


JSON_FORMAT = f"{PROG}/1"


def _json_is_ours(path: Path) -> bool:
    """An earlier ``--json`` of this command (also one written before it carried its ``format``)."""
    from detector.cli import json_written_by

    if json_written_by(PROG)(path):
        return True
    if path.stat().st_size > 64 << 20:
        return False
    obj = json.loads(path.read_text(encoding="utf-8"))
    return isinstance(obj, dict) and set(obj) == {"paths", "statistics", "drow_v2"}


def _inputs(paths: Sequence[Path], csvs: Sequence[Path]) -> tuple[list[Path], list[Path]]:
    """What the command reads: the paths given and every file of every recording; and the input folders,
    inside which nothing is written: the folders given, each recording's folder, and the data set root
    above a split folder."""
    from detector.data.manifest import MANIFEST_FILE, PLAN_FILE, recording_files

    files = list(paths)
    folders = [p for p in paths if p.is_dir()]
    for csv in csvs:
        prefix = drow.recording_prefix(csv)
        files += recording_files(csv.parent, prefix.name[: -len(".bag")]).values()
        folders.append(csv.parent)
        root = csv.parent.parent
        if csv.parent.name in drow.SPLITS or (root / MANIFEST_FILE).exists() or (root / PLAN_FILE).exists():
            folders.append(root)
    return files, folders


def _run(argv: Sequence[str] | None) -> int:
    from detector.cli import Outputs, UsageError, check_new_output_file

    args = _parser().parse_args(argv)
    csvs = find_all_recordings(args.paths)            # every path found before any is read
    with Outputs() as made:
        if args.json is not None:
            files, folders = _inputs(args.paths, csvs)
            check_new_output_file("--json", args.json, inputs=files, folders=folders, force=args.force,
                                  ours=_json_is_ours, prog=PROG)
            made.probe("--json", args.json)           # a folder that cannot take it: found before the work
        acc = dataset_stats(csvs, progress=not args.no_progress)
        summary = acc.summary()
        if args.json is not None:
            try:
                write_json_atomic(made.add(args.json), {
                    "format": JSON_FORMAT, "paths": [str(p) for p in args.paths], "statistics": summary,
                    "drow_v2": {k: v[0] for k, v in DROW_V2.items()}}, indent=1)
            except OSError as e:
                raise UsageError(f"--json = {str(args.json)!r}: cannot be written: {e.strerror or e}") from None
    print(format_table(summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
