"""The DROW dataset format: reading and writing (numpy only; the training samples: :mod:`detector.data.samples`).

Layout (SPEC section 5): ``ROOT/{train,val,test}/<name>.bag.{csv,wp,wa,wc,odom2}``.

* ``.csv``: one line per scan, ``seq,time,r_0,...,r_{N-1}``; ``N`` is constant within a file (450
  for DROW). Seqs strictly ascending. Ranges are finite and non-negative.
* ``.wp`` / ``.wa`` / ``.wc`` (persons, walking aids, wheelchairs): one line per annotated scan,
  ``seq,`` then a JSON list of ``[r, phi]`` pairs (``seq,[]``: annotated, nothing of that class).
  Un-annotated scans are absent. The three files list the same seqs in the same ascending order,
  and every one of them is a seq of the ``.csv``.
* ``.odom2``: ``seq,time,x,y,phi`` (robot scanner pose; optional here).
* Sidecars: any other ``<name>.bag.<suffix>`` file, e.g. the simulator's per-beam labels in
  ``<name>.bag.labels.npz``; DROW readers only open the five files above, so they ignore them.

Writing is atomic per file (temporary name in the same directory, then ``os.replace``), and the
``.csv`` is always written last: **a recording is complete when its ``.csv`` exists** (an
existing ``.csv`` is removed before its recording is rewritten). Readers find recordings by their
``.csv`` and skip hidden temporaries.

Exactness: the published loaders parse the ``.csv`` into float64 and cast to float32. Ranges are
written with the fewest decimals whose float64 parse, cast to float32, gives back exactly the
float32 range (2.35 m is written ``2.35``), checked by parsing the written text back; a value no
short decimal reproduces is written as the exact float64 repr. Times, annotations and odometry are
written with ``repr`` of the float64, which round-trips exactly. Times should be seconds relative
to the recording start, because the published loaders read them as float32.
"""
from __future__ import annotations

import io
import json
import math
import os
import uuid
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

__all__ = [
    "PointLists", "Recording", "ANNOTATION_SUFFIXES", "RESERVED_SUFFIXES",
    "laser_phi", "write_recording", "read_recording", "read_annotations", "read_odometry", "list_recordings",
    "read_split", "read_sidecar", "npz_bytes", "recording_prefix", "DrowFormatError", "rphi_to_xy",
]

#: annotation class -> file suffix, in the order of the SPEC
ANNOTATION_SUFFIXES = {"persons": "wp", "walkers": "wa", "wheelchairs": "wc"}
_ANNOTATION_ALIASES = {"persons": "persons", "walkers": "walkers", "wheelchairs": "wheelchairs",
                       "wp": "persons", "wa": "walkers", "wc": "wheelchairs"}
RESERVED_SUFFIXES = frozenset({"csv", "wp", "wa", "wc", "odom2"})
SPLITS = ("train", "val", "test")
DROW_ANGLE_INCREMENT = math.radians(0.5)
_MAX_DECIMALS = 12


def laser_phi(num_beams: int = 450, angle_increment: float = DROW_ANGLE_INCREMENT) -> np.ndarray:
    """Beam angles ``(i - (N-1)/2) * inc``, (N,) float64, beam 0 rightmost (SPEC section 2).

    The same formula as ``crowdsim.sensor.scanner.ScannerSpec.beam_angles`` (detector must not import
    crowdsim). It is exactly antisymmetric (``phi[::-1] == -phi``), which makes left-right flips
    exact; the published ``np.linspace(-fov/2, fov/2, N)`` differs from it by at most 2.2e-16 rad and
    is antisymmetric only to that precision.
    """
    return (np.arange(num_beams, dtype=np.float64) - (num_beams - 1) / 2.0) * float(angle_increment)


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


class DrowFormatError(ValueError):
    """A malformed, truncated or inconsistent DROW file; the message names the file, the 1-based line and
    the offending value."""


# ----------------------------------------------------------------------------------------------
# data classes
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PointLists:
    """A list of (k_i, 2) float64 arrays stored flat: ``data`` (P, 2) and ``offsets`` (A+1,) int64.

    ``pl[i]`` is the (k_i, 2) read-only view of list ``i``; ``len(pl)`` is A.
    """

    data: np.ndarray
    offsets: np.ndarray

    def __post_init__(self) -> None:
        data = np.asarray(self.data, dtype=np.float64)
        if data.size == 0:
            data = data.reshape(0, 2)
        if data.ndim != 2 or data.shape[1] != 2:
            raise ValueError(f"PointLists: data must be (P, 2), got {data.shape}")
        offsets = np.asarray(self.offsets, dtype=np.int64)
        if offsets.ndim != 1 or offsets.size < 1 or offsets[0] != 0 or offsets[-1] != len(data) \
                or np.any(np.diff(offsets) < 0):
            raise ValueError(f"PointLists: offsets {offsets!r} do not partition {len(data)} points")
        object.__setattr__(self, "data", _readonly(data))
        object.__setattr__(self, "offsets", _readonly(offsets))

    @classmethod
    def from_arrays(cls, arrays: Iterable, what: str = "points") -> "PointLists":
        arrs = []
        for i, a in enumerate(arrays):
            a = np.asarray(a, dtype=np.float64)
            if a.size == 0:
                a = a.reshape(0, 2)
            if a.ndim != 2 or a.shape[1] != 2:
                raise ValueError(f"{what}[{i}]: expected a (k, 2) array of (r, phi), got shape {a.shape}")
            arrs.append(a)
        counts = np.array([len(a) for a in arrs], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        data = np.concatenate(arrs, axis=0) if arrs else np.zeros((0, 2))
        return cls(data, offsets)

    @classmethod
    def empty(cls, n: int) -> "PointLists":
        return cls(np.zeros((0, 2)), np.zeros(n + 1, dtype=np.int64))

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def __getitem__(self, i: int) -> np.ndarray:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"PointLists index {i} out of range for {n} lists")
        return self.data[self.offsets[i]:self.offsets[i + 1]]

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))

    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def to_list(self) -> list[np.ndarray]:
        return [self[i].copy() for i in range(len(self))]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PointLists):
            return NotImplemented
        return np.array_equal(self.offsets, other.offsets) and np.array_equal(self.data, other.data)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Recording:
    """One DROW recording (S scans of N beams, A annotated).

    Fields: ``name`` (without ``.bag``), ``seqs`` (S,) int64 ascending, ``times`` (S,) float64,
    ``scans`` (S, N) float32, ``annotated_seqs`` (A,) int64, ``persons`` / ``walkers`` /
    ``wheelchairs``: :class:`PointLists` of A (k, 2) float64 (r, phi) arrays, ``odometry``:
    (S', 5) float64 ``seq, time, x, y, phi`` or None, ``path``: the ``<dir>/<name>.bag`` prefix it
    was read from, or None. All arrays are read-only. Equality compares every array exactly.
    """

    name: str
    seqs: np.ndarray
    times: np.ndarray
    scans: np.ndarray
    annotated_seqs: np.ndarray
    persons: PointLists
    walkers: PointLists
    wheelchairs: PointLists
    odometry: np.ndarray | None = None
    path: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        seqs = np.asarray(self.seqs, dtype=np.int64)
        times = np.asarray(self.times, dtype=np.float64)
        scans = np.asarray(self.scans, dtype=np.float32)
        ann = np.asarray(self.annotated_seqs, dtype=np.int64).reshape(-1)
        if seqs.ndim != 1 or times.shape != seqs.shape or scans.ndim != 2 or scans.shape[0] != seqs.shape[0]:
            raise ValueError(f"Recording {self.name!r}: seqs {seqs.shape}, times {times.shape} and scans "
                             f"{scans.shape} must be (S,), (S,), (S, N)")
        if np.any(np.diff(seqs) <= 0):
            raise ValueError(f"Recording {self.name!r}: seqs must be strictly ascending")
        if np.any(np.diff(ann) <= 0):
            raise ValueError(f"Recording {self.name!r}: annotated_seqs must be strictly ascending")
        missing = ann[~np.isin(ann, seqs)]
        if missing.size:
            raise ValueError(f"Recording {self.name!r}: annotated seq {int(missing[0])} is not a scan seq")
        for attr in ("persons", "walkers", "wheelchairs"):
            v = getattr(self, attr)
            if not isinstance(v, PointLists):
                v = PointLists.from_arrays(v, f"{self.name}.{attr}")
                object.__setattr__(self, attr, v)
            if len(v) != len(ann):
                raise ValueError(f"Recording {self.name!r}: {attr} has {len(v)} lists for {len(ann)} annotated seqs")
        odo = self.odometry
        if odo is not None:
            odo = np.asarray(odo, dtype=np.float64)
            if odo.ndim != 2 or odo.shape[1] != 5:
                raise ValueError(f"Recording {self.name!r}: odometry must be (S', 5), got {odo.shape}")
            object.__setattr__(self, "odometry", _readonly(odo))
        for attr, arr in (("seqs", seqs), ("times", times), ("scans", scans), ("annotated_seqs", ann)):
            object.__setattr__(self, attr, _readonly(arr))
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    # sizes
    @property
    def num_scans(self) -> int:
        return int(self.scans.shape[0])

    @property
    def num_beams(self) -> int:
        return int(self.scans.shape[1])

    @property
    def num_annotated(self) -> int:
        return int(self.annotated_seqs.shape[0])

    def annotation_index(self) -> np.ndarray:
        """Row in ``scans`` of each annotated seq, (A,) int64."""
        return np.searchsorted(self.seqs, self.annotated_seqs).astype(np.int64)

    def row_of(self, seq: int) -> int:
        """Row in ``scans`` of a seq (ValueError if the recording has no such scan)."""
        j = int(np.searchsorted(self.seqs, seq))
        if j >= self.num_scans or self.seqs[j] != seq:
            raise ValueError(f"Recording {self.name!r}: no scan with seq {seq}")
        return j

    def annotations(self, i: int) -> dict[str, np.ndarray]:
        """The (k, 2) (r, phi) arrays of annotated scan ``i`` (0 <= i < A), by class."""
        return {"persons": self.persons[i], "walkers": self.walkers[i], "wheelchairs": self.wheelchairs[i]}

    def write(self, directory: str | Path, extra_suffixes: Mapping | None = None) -> Path:
        """Write this recording (see :func:`write_recording`) and return its prefix."""
        return write_recording(directory, self.name, self.seqs, self.times, self.scans,
                               {k: getattr(self, k).to_list() for k in ANNOTATION_SUFFIXES},
                               self.annotated_seqs, odometry=self.odometry, extra_suffixes=extra_suffixes)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Recording):
            return NotImplemented
        for f in fields(self):
            if f.name == "path":
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or a.dtype != b.dtype or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------
def _min_decimals(x64: np.ndarray, v32: np.ndarray) -> np.ndarray:
    """Fewest decimals d (0..12) such that float32(float64(round(x, d))) == v; -1 where none does."""
    flat64, flat32 = x64.ravel(), v32.ravel()
    dec = np.full(flat64.shape, -1, dtype=np.int64)
    idx = np.arange(flat64.size)
    for d in range(_MAX_DECIMALS + 1):
        if idx.size == 0:
            break
        p = 10.0 ** d
        cand = (np.round(flat64[idx] * p) / p).astype(np.float32)
        ok = cand == flat32[idx]
        dec[idx[ok]] = d
        idx = idx[~ok]
    return dec.reshape(x64.shape)


def _format_scan_lines(seqs: np.ndarray, times: np.ndarray, scans: np.ndarray) -> list[str]:
    s, n = scans.shape
    x64 = scans.astype(np.float64)
    dec = _min_decimals(x64, scans)
    inter = np.empty((s, 2 + 2 * n), dtype=object)
    inter[:, 0] = seqs.tolist()
    inter[:, 1] = [repr(float(t)) for t in times]
    inter[:, 2::2] = dec
    inter[:, 3::2] = x64
    fmt = "%d,%s," + ",".join(["%.*f"] * n)
    lines = []
    bad_rows = set(np.flatnonzero((dec < 0).any(axis=1)).tolist())
    for i, row in enumerate(inter.tolist()):
        if i in bad_rows:
            lines.append(_format_row_exact(row[0], row[1], x64[i], dec[i]))
        else:
            lines.append(fmt % tuple(row))
    # Check with the readers' own parse (float64, then float32); fix any value the rounding
    # shortcut above got wrong with the exact float64 repr.
    back = np.loadtxt(lines, delimiter=",", comments=None, ndmin=2, dtype=np.float64)
    wrong = back[:, 2:].astype(np.float32) != scans
    for i in np.flatnonzero(wrong.any(axis=1)):
        d = dec[i].copy()
        d[wrong[i]] = -1
        lines[i] = _format_row_exact(int(seqs[i]), repr(float(times[i])), x64[i], d)
    return lines


def _format_row_exact(seq: int, time_repr: str, x64_row: np.ndarray, dec_row: np.ndarray) -> str:
    parts = [repr(float(x)) if d < 0 else "%.*f" % (d, x) for x, d in zip(x64_row.tolist(), dec_row.tolist())]
    return f"{seq},{time_repr}," + ",".join(parts)


def _check_array(arr: np.ndarray, what: str, nonneg: bool = False) -> None:
    bad = ~np.isfinite(arr)
    if nonneg:
        bad |= arr < 0
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"write_recording: {what}{list(where)} = {arr[where]!r}: must be finite"
                         + (" and non-negative" if nonneg else ""))


def npz_bytes(arrays: Mapping[str, np.ndarray], compressed: bool = True) -> bytes:
    """The bytes of an ``.npz`` holding ``arrays`` (for a sidecar)."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def _sidecar_bytes(suffix: str, content) -> bytes:
    if isinstance(content, bytes):
        return content
    if isinstance(content, str):
        return content.encode("utf-8")
    if isinstance(content, Mapping):
        return npz_bytes(content)
    raise ValueError(f"write_recording: extra_suffixes[{suffix!r}] must be bytes, str or a mapping of arrays, "
                     f"got {type(content).__name__}")


def _validate_suffix(suffix: str) -> str:
    s = suffix[1:] if suffix.startswith(".") else suffix
    if not s or "/" in s or "\\" in s or s in RESERVED_SUFFIXES or s.startswith(".") or s.endswith(".tmp"):
        raise ValueError(f"sidecar suffix {suffix!r} is reserved or not a plain file suffix "
                         f"(reserved: {sorted(RESERVED_SUFFIXES)})")
    return s


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def recording_prefix(path: str | Path) -> Path:
    """``<dir>/<name>.bag`` for a prefix, a ``.csv`` path, or ``<dir>/<name>`` without ``.bag``."""
    p = Path(path)
    s = str(p)
    if s.endswith(".bag.csv"):
        return Path(s[:-4])
    if s.endswith(".bag"):
        return p
    if Path(s + ".bag.csv").exists() or not Path(s + ".csv").exists():
        return Path(s + ".bag")
    return p


def _check_scan_arrays(name: str, seqs, times, scans) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``seqs`` (S,) int64 strictly ascending, ``times`` (S,) float64 finite, ``scans`` (S, N) float32 finite, >= 0."""
    seqs_a = np.asarray(seqs)
    if seqs_a.ndim != 1 or (seqs_a.size and not np.issubdtype(seqs_a.dtype, np.integer)
                            and not np.all(np.asarray(seqs_a, dtype=np.float64) == np.round(seqs_a))):
        raise ValueError(f"write_recording: seqs must be a 1-D array of integers, got {seqs_a.dtype} {seqs_a.shape}")
    seqs_a = seqs_a.astype(np.int64)
    times_a = np.asarray(times, dtype=np.float64)
    scans_a = np.asarray(scans, dtype=np.float32)
    if scans_a.ndim != 2 or scans_a.shape[0] != seqs_a.shape[0] or times_a.shape != seqs_a.shape \
            or scans_a.shape[0] == 0 or scans_a.shape[1] == 0:
        raise ValueError(f"write_recording {name!r}: need seqs (S,), times (S,), scans (S, N) with S, N >= 1; got "
                         f"{seqs_a.shape}, {times_a.shape}, {scans_a.shape}")
    if np.any(np.diff(seqs_a) <= 0):
        i = int(np.flatnonzero(np.diff(seqs_a) <= 0)[0]) + 1
        raise ValueError(f"write_recording {name!r}: seqs[{i}] = {seqs_a[i]} is not greater than "
                         f"seqs[{i-1}] = {seqs_a[i-1]}")
    _check_array(times_a, "times")
    _check_array(scans_a, "scans", nonneg=True)
    return seqs_a, times_a, scans_a


def _check_annotations(name: str, annotations: Mapping[str, Sequence] | None, annotated_seqs,
                       seqs: np.ndarray) -> tuple[np.ndarray, dict[str, list[np.ndarray]]]:
    """``(annotated seqs (A,) int64, {class: A (k, 2) arrays})`` of :func:`write_recording`'s arguments, checked."""
    ann_seqs = np.asarray([] if annotated_seqs is None else annotated_seqs).astype(np.int64).reshape(-1)
    if annotations is None:
        annotations = {}
    per_class: dict[str, list[np.ndarray]] = {}
    for key, lists in annotations.items():
        cls = _ANNOTATION_ALIASES.get(key)
        if cls is None or cls in per_class:
            raise ValueError(f"write_recording {name!r}: annotation key {key!r} unknown or repeated; "
                             f"use {sorted(ANNOTATION_SUFFIXES)} or {sorted(ANNOTATION_SUFFIXES.values())}")
        pl = PointLists.from_arrays(lists, f"annotations[{key!r}]")
        if len(pl) != len(ann_seqs):
            raise ValueError(f"write_recording {name!r}: annotations[{key!r}] has {len(pl)} lists for "
                             f"{len(ann_seqs)} annotated seqs")
        _check_array(pl.data, f"annotations[{key!r}] points")
        if np.any(pl.data[:, 0] < 0):
            raise ValueError(f"write_recording {name!r}: annotations[{key!r}] holds a negative range "
                             f"{pl.data[pl.data[:, 0] < 0][0, 0]!r}")
        per_class[cls] = pl.to_list()
    if np.any(np.diff(ann_seqs) <= 0):
        raise ValueError(f"write_recording {name!r}: annotated_seqs must be strictly ascending, "
                         f"got {ann_seqs.tolist()[:10]}...")
    missing = ann_seqs[~np.isin(ann_seqs, seqs)]
    if missing.size:
        raise ValueError(f"write_recording {name!r}: annotated seq {int(missing[0])} is not one of the scan seqs")
    return ann_seqs, per_class


def _odometry_text(name: str, odometry) -> str:
    """The ``.odom2`` lines of an (S', 5) ``seq, time, x, y, phi`` table, checked."""
    odo = np.asarray(odometry, dtype=np.float64)
    if odo.ndim != 2 or odo.shape[1] != 5:
        raise ValueError(f"write_recording {name!r}: odometry must be (S', 5) seq,time,x,y,phi; got {odo.shape}")
    _check_array(odo, "odometry")
    if np.any(odo[:, 0] != np.round(odo[:, 0])):
        raise ValueError(f"write_recording {name!r}: odometry seqs must be integers")
    return "".join("%d,%r,%r,%r,%r\n" % (int(r[0]), r[1], r[2], r[3], r[4]) for r in odo.tolist())


def _write_files(directory: Path, files: list[tuple[Path, bytes]]) -> None:
    """Write every ``(path, bytes)`` to a temporary name, then rename them in order; the last one (the ``.csv``) is
    removed first, so that the recording counts as incomplete until it is back. No temporary survives a failure."""
    directory.mkdir(parents=True, exist_ok=True)
    csv_path = files[-1][0]
    tmps: list[tuple[Path, Path]] = []
    try:
        for path, data in files:
            tmp = _tmp_path(path)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            tmps.append((tmp, path))
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        # the recording is incomplete from here until its csv is back
        try:
            os.unlink(csv_path)
        except FileNotFoundError:
            pass
        while tmps:
            tmp, path = tmps[0]
            os.replace(tmp, path)
            tmps.pop(0)
    finally:
        for tmp, _ in tmps:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass


def write_recording(
    directory: str | Path,
    name: str,
    seqs,
    times,
    scans,
    annotations: Mapping[str, Sequence] | None,
    annotated_seqs,
    odometry=None,
    extra_suffixes: Mapping[str, bytes | str | Mapping[str, np.ndarray]] | None = None,
) -> Path:
    """Write one recording in DROW format and return its prefix ``<directory>/<name>.bag``.

    Args:
        directory: the split folder (created if missing).
        name: recording name, without ``.bag``.
        seqs: (S,) integers, strictly ascending.
        times: (S,) float seconds (relative to the recording start: readers use float32).
        scans: (S, N) ranges, stored as float32; finite and >= 0.
        annotations: ``{"persons"|"wp": [...], "walkers"|"wa": [...], "wheelchairs"|"wc": [...]}``,
            each a list of A (k, 2) (r, phi) arrays, one per annotated seq; a missing class is empty
            everywhere. None: no annotations (the three files are still written, empty).
        annotated_seqs: (A,) strictly ascending seqs of ``seqs``.
        odometry: (S', 5) ``seq, time, x, y, phi`` or None (then no ``.odom2`` is written).
        extra_suffixes: sidecars ``{suffix: bytes | str | {name: array}}`` written to
            ``<name>.bag.<suffix>`` (a mapping of arrays is stored as ``.npz``).

    Files are written to temporary names and renamed, the ``.csv`` last (see the module docstring).
    """
    directory = Path(directory)
    if name.endswith(".bag"):
        name = name[:-4]
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"write_recording: bad recording name {name!r}")
    seqs_a, times_a, scans_a = _check_scan_arrays(name, seqs, times, scans)
    ann_seqs, per_class = _check_annotations(name, annotations, annotated_seqs, seqs_a)

    files: list[tuple[Path, bytes]] = []
    prefix = directory / f"{name}.bag"
    for suffix, content in (extra_suffixes or {}).items():
        s = _validate_suffix(suffix)
        files.append((Path(f"{prefix}.{s}"), _sidecar_bytes(suffix, content)))
    for cls, suf in ANNOTATION_SUFFIXES.items():
        lists = per_class.get(cls, [np.zeros((0, 2))] * len(ann_seqs))
        text = "".join(f"{int(s)},{json.dumps(a.tolist())}\n" for s, a in zip(ann_seqs.tolist(), lists))
        files.append((Path(f"{prefix}.{suf}"), text.encode("ascii")))
    if odometry is not None:
        files.append((Path(f"{prefix}.odom2"), _odometry_text(name, odometry).encode("ascii")))
    csv_text = "\n".join(_format_scan_lines(seqs_a, times_a, scans_a)) + "\n"
    files.append((Path(f"{prefix}.csv"), csv_text.encode("ascii")))
    _write_files(directory, files)
    return prefix


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------
def _err(path: Path, line: int, what: str, value) -> "DrowFormatError":
    return DrowFormatError(f"{path}: line {line}: {what}: {value!r}")


def _check_line_end(path: Path, data: bytes) -> None:
    """Every line of a DROW file ends with a line end: a last line without one is a cut-off file, whose
    last number may be a prefix of the written one (``29.96`` cut to ``29.9``), so it is refused."""
    if data and not data.endswith(b"\n"):
        last = data[data.rfind(b"\n") + 1:]
        raise _err(path, _count_lines(data), "the last line has no line end: the file is truncated (an interrupted "
                                             "copy or write?)", last[:80].decode("ascii", "replace"))


def _split_lines(path: Path, data: bytes) -> list[str]:
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise _err(path, line, "non-ASCII byte", data[e.start:e.start + 1]) from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def _count_lines(data: bytes) -> int:
    return data.count(b"\n") + (1 if data and not data.endswith(b"\n") else 0)


def _diagnose_table(path: Path, data: bytes, ncols: int | None, what: str) -> DrowFormatError:
    """The first malformed line of a numeric table (slow; only runs once the fast parse failed)."""
    for i, ln in enumerate(_split_lines(path, data), start=1):
        parts = ln.split(",")
        if ncols is None:
            ncols = len(parts)
        if len(parts) != ncols:
            return _err(path, i, f"expected {ncols} comma-separated fields ({what}), got {len(parts)}", ln[:80])
        for p in parts:
            try:
                float(p)
            except ValueError:
                return _err(path, i, "not a number", p)
    return DrowFormatError(f"{path}: could not be parsed as a table of numbers")


def _parse_table(path: Path, min_cols: int, what: str, exact_cols: int | None = None) -> np.ndarray:
    """A comma-separated numeric file as (rows, cols) float64 with every line checked."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DrowFormatError(f"{path}: cannot read: {e}") from None
    nlines = _count_lines(data)
    _check_line_end(path, data)
    if nlines == 0:
        return np.zeros((0, exact_cols or min_cols))
    try:
        with warnings.catch_warnings():   # "input contained no data": a blank file, reported below by line
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(path, delimiter=",", comments=None, ndmin=2, dtype=np.float64, encoding="ascii")
    except (ValueError, UnicodeDecodeError):
        raise _diagnose_table(path, data, exact_cols, what) from None
    if table.shape[0] != nlines:  # loadtxt skipped blank lines: find the first
        for i, ln in enumerate(_split_lines(path, data), start=1):
            if not ln.strip():
                raise _err(path, i, "empty line", ln)
        raise DrowFormatError(f"{path}: {table.shape[0]} rows parsed from {nlines} lines")
    ncols = table.shape[1]
    if (exact_cols is not None and ncols != exact_cols) or ncols < min_cols:
        raise _err(path, 1, f"expected {exact_cols or f'at least {min_cols}'} fields ({what}), got {ncols}",
                   _split_lines(path, data[:4096])[0][:80])
    return table


def _first_bad(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _check_seqs(path: Path, col: np.ndarray, ascending: bool) -> np.ndarray:
    bad = ~np.isfinite(col) | (col != np.round(col)) | (np.abs(col) > 2.0 ** 53)
    if bad.any():
        i = _first_bad(bad)[0]
        raise _err(path, i + 1, "seq is not an integer", float(col[i]))
    seqs = col.astype(np.int64)
    if ascending and seqs.size > 1:
        nd = np.flatnonzero(np.diff(seqs) <= 0)
        if nd.size:
            i = int(nd[0]) + 1
            raise _err(path, i + 1, f"seq is not greater than the previous seq {int(seqs[i - 1])}", int(seqs[i]))
    return seqs


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    table = _parse_table(path, 3, "seq,time,r_0,...,r_{N-1}")
    if table.shape[0] == 0:
        raise DrowFormatError(f"{path}: no scans")
    bad = ~np.isfinite(table[:, 1:])
    if bad.any():
        i, j = _first_bad(bad)
        raise _err(path, i + 1, f"non-finite {'time' if j == 0 else f'range r_{j - 1}'}", float(table[i, j + 1]))
    neg = table[:, 2:] < 0
    if neg.any():
        i, j = _first_bad(neg)
        raise _err(path, i + 1, f"negative range r_{j}", float(table[i, j + 2]))
    seqs = _check_seqs(path, table[:, 0], ascending=True)
    return seqs, np.ascontiguousarray(table[:, 1]), table[:, 2:].astype(np.float32)


def _read_annotation_file(path: Path) -> tuple[np.ndarray, PointLists]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DrowFormatError(f"{path}: cannot read: {e}") from None
    _check_line_end(path, data)
    seqs: list[int] = []
    arrays: list[np.ndarray] = []
    for i, ln in enumerate(_split_lines(path, data), start=1):
        head, sep, tail = ln.partition(",")
        if not sep:
            raise _err(path, i, "expected 'seq,[[r, phi], ...]'", ln[:80])
        try:
            seq = int(head)
        except ValueError:
            raise _err(path, i, "seq is not an integer", head) from None
        try:
            obj = json.loads(tail)
        except ValueError:
            raise _err(path, i, "not a JSON list", tail[:80]) from None
        if not isinstance(obj, list) or not all(
                isinstance(p, list) and len(p) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in obj):
            raise _err(path, i, "expected a JSON list of [r, phi] number pairs", tail[:80])
        arr = np.array(obj, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(arr)):
            raise _err(path, i, "non-finite annotation", tail[:80])
        if np.any(arr[:, 0] < 0):
            raise _err(path, i, "negative annotation range", float(arr[arr[:, 0] < 0][0, 0]))
        if seqs and seq <= seqs[-1]:
            raise _err(path, i, f"seq is not greater than the previous seq {seqs[-1]}", seq)
        seqs.append(seq)
        arrays.append(arr)
    return np.array(seqs, dtype=np.int64), PointLists.from_arrays(arrays)


def _read_annotations(prefix: Path, csv_path: Path, scan_seqs: np.ndarray, check: bool = True):
    paths = {cls: Path(f"{prefix}.{suf}") for cls, suf in ANNOTATION_SUFFIXES.items()}
    exist = {cls: p.exists() for cls, p in paths.items()}
    if not any(exist.values()):
        return np.zeros(0, dtype=np.int64), {cls: PointLists.empty(0) for cls in paths}
    if not all(exist.values()):
        missing = [str(p) for cls, p in paths.items() if not exist[cls]]
        raise DrowFormatError(f"{prefix}: annotation file(s) missing: {missing}")
    parsed = {cls: _read_annotation_file(p) for cls, p in paths.items()}
    ref_cls = "persons"
    ref_seqs = parsed[ref_cls][0]
    for cls in ("walkers", "wheelchairs"):
        s = parsed[cls][0]
        m = min(len(s), len(ref_seqs))
        diff = np.flatnonzero(s[:m] != ref_seqs[:m])
        if diff.size:
            i = int(diff[0])
            raise _err(paths[cls], i + 1, f"seq differs from {paths[ref_cls].name} line {i + 1} "
                                          f"(seq {int(ref_seqs[i])})", int(s[i]))
        if len(s) != len(ref_seqs):
            longer, other = (paths[cls], paths[ref_cls]) if len(s) > len(ref_seqs) else (paths[ref_cls], paths[cls])
            extra = (s if len(s) > len(ref_seqs) else ref_seqs)[m]
            raise _err(longer, m + 1, f"seq has no line in {other.name} ({m} lines there)", int(extra))
    absent = ~np.isin(ref_seqs, scan_seqs) if check else np.zeros(len(ref_seqs), bool)
    if absent.any():
        i = int(np.flatnonzero(absent)[0])
        raise _err(paths[ref_cls], i + 1, f"seq is not a scan of {csv_path.name}", int(ref_seqs[i]))
    return ref_seqs, {cls: parsed[cls][1] for cls in paths}


def _read_odometry(path: Path) -> np.ndarray | None:
    if not path.exists():
        return None
    table = _parse_table(path, 5, "seq,time,x,y,phi", exact_cols=5)
    bad = ~np.isfinite(table)
    if bad.any():
        i, j = _first_bad(bad)
        raise _err(path, i + 1, "non-finite value", float(table[i, j]))
    _check_seqs(path, table[:, 0], ascending=False)
    return table


def read_annotations(prefix: str | Path, scan_seqs: np.ndarray | None = None
                     ) -> tuple[np.ndarray, dict[str, PointLists]]:
    """The annotation files of one recording: ``(annotated seqs (A,), {"persons"|"walkers"|"wheelchairs":
    PointLists of (k, 2) [r, phi]})``; empty when the recording has none. With ``scan_seqs``, every
    annotated seq must be one of them. Raises ValueError naming the file and line, as :func:`read_recording`."""
    prefix = recording_prefix(prefix)
    seqs = np.asarray(scan_seqs, dtype=np.int64) if scan_seqs is not None else None
    if seqs is None:
        ann_seqs, ann = _read_annotations(prefix, Path(f"{prefix}.csv"), np.zeros(0, np.int64), check=False)
    else:
        ann_seqs, ann = _read_annotations(prefix, Path(f"{prefix}.csv"), seqs)
    return ann_seqs, ann


def read_odometry(prefix: str | Path) -> np.ndarray | None:
    """A recording's ``.odom2`` as an ``(S, 5)`` float64 table ``seq, time, x, y, phi``, or None without one."""
    return _read_odometry(Path(f"{recording_prefix(prefix)}.odom2"))


def read_recording(path: str | Path) -> Recording:
    """Read one recording from its prefix ``<dir>/<name>.bag`` (or its ``.csv`` path).

    Raises DrowFormatError (a ValueError) naming the file, the 1-based line and the offending value for a malformed
    line, a non-ascending seq, annotation files that disagree, or an annotated seq that is not a scan.
    """
    prefix = recording_prefix(path)
    csv_path = Path(f"{prefix}.csv")
    if not csv_path.exists():
        raise DrowFormatError(f"{csv_path}: no such recording (a recording is complete once its .csv exists)")
    seqs, times, scans = _read_csv(csv_path)
    ann_seqs, ann = _read_annotations(prefix, csv_path, seqs)
    odo = _read_odometry(Path(f"{prefix}.odom2"))
    name = prefix.name[:-4] if prefix.name.endswith(".bag") else prefix.name
    return Recording(name=name, seqs=seqs, times=times, scans=scans, annotated_seqs=ann_seqs,
                     persons=ann["persons"], walkers=ann["walkers"], wheelchairs=ann["wheelchairs"],
                     odometry=odo, path=prefix)


def list_recordings(split_dir: str | Path) -> list[Path]:
    """The ``.csv`` paths of the complete recordings in a split folder, sorted by name."""
    d = Path(split_dir)
    if not d.is_dir():
        raise DrowFormatError(f"{d}: not a directory")
    return sorted(p for p in d.glob("*.bag.csv") if not p.name.startswith(".") and p.is_file())


def read_split(root: str | Path, split: str) -> list[Recording]:
    """Every recording of ``ROOT/<split>``, sorted by name."""
    return [read_recording(p) for p in list_recordings(Path(root) / split)]


def read_sidecar(prefix: str | Path, suffix: str, *, raw: bool = False):
    """A sidecar ``<prefix>.<suffix>``: a dict of arrays for ``.npz`` (unless ``raw``), else its bytes."""
    s = _validate_suffix(suffix)
    p = Path(f"{recording_prefix(prefix)}.{s}")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise DrowFormatError(f"{p}: cannot read sidecar: {e}") from None
    if raw or not s.endswith(".npz") and s != "npz":
        return data
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - any decoding failure is a bad file
        raise DrowFormatError(f"{p}: not a valid .npz: {e}") from None


def rphi_to_xy(rphi: np.ndarray) -> np.ndarray:
    """``(N, 2)`` laser-frame points ``(x, y)`` of ``(N, 2)`` polar ``(r, phi)`` (DROW's annotation form), float64."""
    rphi = np.asarray(rphi, dtype=np.float64).reshape(-1, 2)
    return np.stack([rphi[:, 0] * np.cos(rphi[:, 1]), rphi[:, 0] * np.sin(rphi[:, 1])], axis=1)
