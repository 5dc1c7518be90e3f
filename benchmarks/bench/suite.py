"""The bench's suites and the recordings they stream.

* the built-in suites (:data:`SUITES`, each a fixed ``crowdsim-generate`` configuration), simulated once into
  a cache folder named after everything that defines them (:func:`suite_dir`) and verified against their
  manifest on every use (:func:`ensure_suite`);
* ``--suite``, opened once (:func:`open_suite`): a built-in name or a folder made by ``crowdsim-generate
  --annotate all``, checked when it is opened;
* the recordings a suite streams (:func:`suite_sequences`), as :class:`BenchSequence` rows read by
  :func:`load_sequences` (also the real DROW split's reader).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection

import numpy as np

from crowdsim.sensor.scanner import ScannerSpec, get_scanner
from detector.cli import UsageError, check_int
from detector.data import drow, sidecar
from detector.eval.scored import read_scored
from detector.data.manifest import (MANIFEST_FILE, PLAN_FILE, DatasetError, check_dataset, dataset_problems,
                                    read_metadata)

#: the console script, the prefix of every line it says
PROG = "crowdsim-bench"

SUITE_VERSION = 6          # 3: named suites (default and large DROW-like, crowd), at least 12 recordings each;
                           # 4: the default 12 recordings (16 x 25 scans took 6.5 min for --stride 3 on 2 cores);
                           # 5: large sized to AP0.5 +-2 points (benchmarks.suite_size), 1,620 recordings;
                           # 6: burn-in once at the largest stride, every later scan scored; denser default
                           #    scenes; the sidecar's person attributes (the bench's breakdowns)
#: a stream's first scans are not scored, at any stride: DROW (T=5) needs four earlier scans of its stream and
#: DR-SPAAM's template four to settle, so the first ``BURN_IN_PER_STRIDE x (largest stride)`` scans of every
#: recording are streamed but never scored (:func:`burn_in_for`), and every scan after them is
BURN_IN_PER_STRIDE = 4
#: every built-in suite has at least this many recordings (the unit of the bootstrap); a user's folder
#: with fewer is scored with a warning
MIN_RECORDINGS = 12


def burn_in_for(strides) -> int:
    """The scans of each recording streamed but not scored when the bench runs ``strides``: one burn-in, at the
    largest stride (:data:`BURN_IN_PER_STRIDE` of its scans), so the same scans are scored at every stride."""
    return BURN_IN_PER_STRIDE * max(strides)


@dataclass(frozen=True)
class BuiltinSuite:
    """A named benchmark suite: a fixed ``crowdsim-generate`` configuration (test split, every scan annotated).

    Fields:
        name: what ``--suite`` takes.
        scenes: ``"drow-like"`` (the care-facility presets and every other default of ``crowdsim-generate``,
            :mod:`crowdsim.scenes.care`) or ``"crowd"`` (the crowd presets hall, corridor, crossing, doorway, aisle,
            round-robin, nothing randomised but the layouts).
        recordings: number of recordings (at least :data:`MIN_RECORDINGS`).
        scans: scans per recording, the first ``--burn-in`` (:func:`burn_in_for`) of them unscored.
        seed: the data set's seed.
        about: one line for ``--help``: what the suite is for and how long ``--stride 3`` takes on it.
        density: DROW-like scenes: the crowd size's range relative to the care presets (``crowdsim-generate
            --density``; None: the generator's default, DROW's 0.8 persons a scan).
        moving_fraction: DROW-like scenes: the share of recordings with a moving robot (``--moving-fraction``).
    """

    name: str
    scenes: str
    recordings: int
    scans: int
    seed: int
    about: str
    density: tuple[float, float] | None = None
    moving_fraction: float | None = None

    def __post_init__(self) -> None:
        if self.scenes not in ("drow-like", "crowd"):
            raise ValueError(f"BuiltinSuite {self.name!r}: field scenes = {self.scenes!r}: must be 'drow-like' or "
                             "'crowd'")
        for f in ("recordings", "scans", "seed"):
            check_int(f"BuiltinSuite {self.name!r}: field {f}", getattr(self, f), lo=0 if f == "seed" else 1)

    def config(self):
        """The suite's :class:`crowdsim.generate.GenerateConfig`."""
        from crowdsim.generate import GenerateConfig, Randomisation

        common = dict(recordings=self.recordings, scans=self.scans, split=(0.0, 0.0, 1.0), annotate="all",
                      seed=self.seed)
        if self.scenes == "drow-like":
            # crowdsim-generate's defaults: the care presets, a mostly parked robot, randomised crowd size,
            # speeds, shins and scanner: `crowdsim-generate DIR --split 0,0,1 --annotate all --recordings R
            # --scans S --seed SEED [--density LO,HI] [--moving-fraction F]` writes the same files
            extra = {}
            if self.density is not None:
                extra["randomisation"] = dataclasses.replace(Randomisation(), density=tuple(self.density))
            if self.moving_fraction is not None:
                extra["moving_fraction"] = self.moving_fraction
            return GenerateConfig(**common, **extra)
        # the crowd presets as suite v2 had them: the robot parked in half the recordings, only the layouts random
        return GenerateConfig(**common, scenarios=("hall", "corridor", "crossing", "doorway", "aisle"),
                              scanner="drow", robot="mixed", moving_fraction=0.5, min_beams=0, annotate_range=15.0,
                              randomisation=Randomisation(density=(1.0, 1.0), speed=(1.0, 1.0), leg_radius=None,
                                                          noise=None, bias=None, dropout=None))

    def first(self, recordings: int) -> BuiltinSuite:
        """The suite's first ``recordings`` recordings (``--recordings``): the same files as the whole suite's first
        ones, since every recording of a test-only suite is planned from (seed, index) alone
        (:func:`crowdsim.generate.plan_recordings`); cached in a folder of their own."""
        if recordings >= self.recordings:
            return self
        return dataclasses.replace(self, recordings=recordings)

    @property
    def is_prefix(self) -> bool:
        return self.recordings != SUITES[self.name].recordings if self.name in SUITES else False

    def label(self) -> str:
        """``"default v6"``, or ``"large v6 (its first 200 recordings)"``."""
        return f"{self.name} v{SUITE_VERSION}" + (f" (its first {self.recordings} recordings)" if self.is_prefix
                                                   else "")

    def describe(self) -> str:
        """``"default (12 DROW-like recordings x 25 scans): ..."``, for ``--help``."""
        scenes = {"drow-like": "DROW-like", "crowd": "crowd"}.get(self.scenes, self.scenes)
        return f"{self.name} ({self.recordings} {scenes} recordings x {self.scans} scans): {self.about}"


#: The built-in suites, by ``--suite`` name. Changing one changes its numbers: bump :data:`SUITE_VERSION`
#: (the cache folder is named after it, so an old cache is never mixed with a new suite). The runtimes are
#: ``crowdsim-bench --stride 3 --suite NAME`` from an empty cache, the four shipped detectors, float32, on
#: the project's 2-core AMD EPYC with other jobs beside it (README).
SUITES: dict[str, BuiltinSuite] = {s.name: s for s in (
    BuiltinSuite("default", "drow-like", 16, 32, 20270401,
                 "the default, sized to the 5-minute budget of --stride 3 on 2 CPU cores (README): DROW-like in "
                 "every sensor statistic, about three times DROW's persons a scan for power",
                 density=(2.5, 3.5), moving_fraction=0.5),
    BuiltinSuite("large", "drow-like", 1620, 40, 20270302,
                 "AP0.5 intervals within 2 points either side (sized by benchmarks.suite_size on 120 of its "
                 "recordings); --strides 1,2,3,4,5 takes about 70 h on 2 CPU cores: a GPU's work"),
    BuiltinSuite("crowd", "crowd", 15, 50, 20261213,
                 "the crowd presets, 3 recordings each (the first 6 are suite v2's)"),
    BuiltinSuite("track", "drow-like", 12, 48, 20270501,
                 "--track's default: the default's scenes in longer recordings (36 scored scans each at stride "
                 "1, 12 in each of the three streams at stride 3), so that tracks can form and break",
                 density=(2.5, 3.5), moving_fraction=0.5),
)}
DEFAULT_SUITE = "default"
#: ``--precision int8``'s calibration data (:func:`benchmarks.bench.methods.onnx_method`): DROW-like scenes of their
#: own seed, never a suite that is scored, and not a ``--suite`` choice
CALIBRATION_SUITE = BuiltinSuite("calibration", "drow-like", 4, 30, 20270399,
                                 "int8 calibration scans (not a benchmark suite)")


def _builtin(suite: str | BuiltinSuite) -> BuiltinSuite:
    return SUITES[suite] if isinstance(suite, str) else suite


def suite_config(name: str | BuiltinSuite = DEFAULT_SUITE):
    """The :class:`crowdsim.generate.GenerateConfig` of built-in suite ``name`` (:data:`SUITES`, or a
    :class:`BuiltinSuite`, e.g. the first recordings of one: :meth:`BuiltinSuite.first`)."""
    return _builtin(name).config()


def default_cache_dir() -> Path:
    base = os.environ.get("CROWDSIM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "crowdsim")
    return Path(base) / "bench"


def suite_dir(cache_dir: Path, name: str | BuiltinSuite = DEFAULT_SUITE) -> Path:
    """The cache folder of built-in suite ``name``: named after it, its version and a hash of everything that
    defines it (configuration, scanner, package version), so a changed suite is never read from an old cache."""
    import crowdsim

    suite = _builtin(name)
    cfg = suite.config()
    key = json.dumps({"config": cfg.to_dict(), "scanner": get_scanner(cfg.scanner).to_dict(),
                      "version": crowdsim.__version__}, sort_keys=True)
    return cache_dir / f"suite-{suite.name}-v{SUITE_VERSION}-{hashlib.sha256(key.encode()).hexdigest()[:10]}"


def note(msg: str) -> None:
    """One line on stderr, prefixed by the program's name (a warning, a detector that failed, the cache's news)."""
    print(f"{PROG}: {msg}", file=sys.stderr)


def _clear_suite(root: Path) -> None:
    """Delete every file of a cached suite that cannot be verified (only the files crowdsim-generate writes)."""
    for name in (MANIFEST_FILE, PLAN_FILE, "run_log.json"):
        (root / name).unlink(missing_ok=True)
    for split in drow.SPLITS:
        if (root / split).is_dir():
            for f in (root / split).glob("*.bag.*"):
                f.unlink()


def ensure_suite(cache_dir: Path, name: str | BuiltinSuite = DEFAULT_SUITE, progress: bool = True,
                 say: Callable[[str], None] = note) -> Path:
    """Built-in suite ``name``'s DROW-format folder, simulated once and verified against its manifest on every use.

    The manifest holds the SHA-256 of every file (:mod:`detector.data.manifest`): a missing or altered file makes
    that recording re-simulated (``crowdsim-generate`` resumes it, with a line saying so), never scored as it
    is. A manifest that cannot be read, or one without checksums (written by an older crowdsim), makes the
    whole suite re-simulated.

    Raises:
        ValueError: the suite cannot be simulated, or is still damaged afterwards (the message says what to delete).
    """
    from crowdsim.generate import generate

    suite = _builtin(name)
    root = suite_dir(cache_dir, suite)
    try:
        meta = read_metadata(root)
    except DatasetError as e:
        say(f"{e}; re-simulating the cached suite")
        _clear_suite(root)
        meta = None
    if meta is not None and meta[0] == "manifest":
        if not all(isinstance(r, dict) and "files" in r for r in meta[1].get("recordings") or [None]):
            say(f"the cached suite in {root} has no checksums (an older crowdsim wrote it); re-simulating it")
            _clear_suite(root)
        elif not dataset_problems(root):
            return root
    elif meta is None:
        say(f"simulating the benchmark suite {suite.label()} once into {root}")
    # generate() re-simulates what is missing or altered (it says which) and rewrites the manifest
    generate(root, suite.config(), workers=1, progress=progress, say=lambda m: say(f"cached suite: {m}"))
    left = dataset_problems(root)
    if left:
        raise DatasetError(f"{root}: the cached suite is still damaged after re-simulating it ({left[0]}); "
                           f"delete {root} to rebuild it")
    return root


@dataclass(frozen=True)
class Suite:
    """What ``--suite`` names: a built-in suite (:data:`SUITES`) or a folder made by ``crowdsim-generate
    --annotate all``. Both are read and scored the same way (:func:`suite_sequences`).

    Fields:
        name: the built-in suite's name, or the folder as given.
        builtin: the built-in suite, or None for a folder.
        root: a folder's data set root (the folder with ``manifest.json``); None for a built-in suite
            until it is simulated (:func:`ensure_suite`).
        recordings: ``(split, name)`` of every recording scored, in order (a folder's; () for a built-in one).
    """

    name: str
    builtin: BuiltinSuite | None = None
    root: Path | None = None
    recordings: tuple[tuple[str, str], ...] = ()

    @property
    def num_recordings(self) -> int:
        """Recordings scored (a built-in suite's before it is read: its configuration's)."""
        return len(self.recordings) if self.recordings or self.builtin is None else self.builtin.recordings

    def label(self) -> str:
        """How the header names it: ``"suite default v3"`` or ``"suite <folder>"``."""
        return f"suite {self.builtin.label()}" if self.builtin is not None else f"suite {self.name}"


def first_recordings(suite: Suite, n: int | None) -> Suite:
    """``--recordings N``: the first ``n`` recordings of ``suite`` (a built-in one: :meth:`BuiltinSuite.first`; a
    folder: the first its manifest lists); ``None``: all of them."""
    if n is None:
        return suite
    if suite.builtin is not None:
        return dataclasses.replace(suite, builtin=suite.builtin.first(n))
    return dataclasses.replace(suite, recordings=suite.recordings[:n])


def open_suite(text: str) -> Suite:
    """``--suite``: a built-in suite's name, or a folder made by ``crowdsim-generate --annotate all`` (its root,
    with ``manifest.json``, or one of its split folders), checked here: finished, every file as written
    (:func:`detector.data.manifest.check_dataset`), every scan annotated, the DROW scanner's beams and rate.

    Raises:
        UsageError: neither a built-in name nor such a folder, or a folder of another kind (the line says why).
        DatasetError: an unfinished run, unreadable metadata, or a recording missing or altered.
    """
    if text in SUITES:
        return Suite(text, SUITES[text])
    where = f"--suite = {text!r}"
    path = Path(text)
    if not path.is_dir():
        raise UsageError(f"{where}: neither a built-in suite ({', '.join(SUITES)}) nor a folder")
    root, split = path, None
    meta = read_metadata(path)
    if meta is None and path.name in drow.SPLITS and path.parent != path:
        root, split, meta = path.parent, path.name, read_metadata(path.parent)
    if meta is None:
        raise UsageError(f"{where}: not a data set made by crowdsim-generate (no {MANIFEST_FILE} in it"
                         + (" or its parent)" if path.name in drow.SPLITS else ")")
                         + "; make one with crowdsim-generate DIR --annotate all")
    check_dataset(root, drow.SPLITS if split is None else [split])   # unfinished, missing or altered: refused
    manifest = meta[1]
    config = manifest.get("config") if isinstance(manifest.get("config"), dict) else {}
    if config.get("annotate") != "all":
        raise UsageError(f"{where}: made with crowdsim-generate --annotate {config.get('annotate')}, not --annotate "
                         "all (the bench scores every scan after the burn-in, so each needs its ground truth)")
    _check_scanner(where, manifest.get("scanner_spec"))
    recs = _manifest_recordings(manifest, split)
    if not recs:
        raise UsageError(f"{where}: no recordings in " + (f"its {split} split" if split else "its manifest"))
    return Suite(str(text), None, root, recs)


def _check_scanner(where: str, spec: Any) -> None:
    """The shipped detectors read the DROW scanner's scans: refuse a folder simulated with other beams or rate."""
    drow_spec = get_scanner("drow")
    try:
        spec = ScannerSpec.from_dict(spec, source=f"{where}: its manifest's scanner_spec")
    except ValueError as e:
        raise UsageError(str(e)) from None
    if spec.num_beams != drow_spec.num_beams or not np.allclose(spec.beam_angles(), drow_spec.beam_angles()) \
            or not math.isclose(spec.scan_period, drow_spec.scan_period):
        raise UsageError(f"{where}: simulated with a {spec.num_beams}-beam scanner at "
                         f"{math.degrees(spec.angle_increment):g} deg, {spec.scan_period:g} s a scan; the bench runs "
                         f"the DROW scanner's {drow_spec.num_beams} beams at "
                         f"{math.degrees(drow_spec.angle_increment):g} deg, {drow_spec.scan_period:g} s")


def _manifest_recordings(manifest: dict[str, Any], split: str | None = None) -> tuple[tuple[str, str], ...]:
    """``(split, name)`` of every recording a manifest lists (of ``split``, or of every split), split by split."""
    return tuple((r["split"], r["name"]) for s in drow.SPLITS if split in (None, s)
                 for r in manifest["recordings"] if r["split"] == s)


def suite_sequences(suite: Suite, cache_dir: Path, *, max_scans: int | None, burn_in: int,
                    progress: bool = True) -> tuple[Suite, list[BenchSequence]]:
    """The recordings of ``suite`` as :class:`BenchSequence` rows, with beam counts: a built-in suite simulated
    into ``cache_dir`` if needed, then read exactly like a user's folder (the recordings its manifest lists,
    split by split). Returns the suite with its ``root`` and ``recordings`` filled in.
    """
    if suite.builtin is not None:
        root = ensure_suite(cache_dir, suite.builtin, progress=progress)
        suite = Suite(suite.name, suite.builtin, root, _manifest_recordings(read_metadata(root)[1]))
    seqs: list[BenchSequence] = []
    try:
        for split in dict.fromkeys(s for s, _ in suite.recordings):
            names = {n for s, n in suite.recordings if s == split}
            seqs += load_sequences(suite.root / split, with_beams=True, max_scans=max_scans, burn_in=burn_in,
                                   names=names)
    except ValueError as e:
        fix = (f"delete {suite.root} to re-simulate it" if suite.builtin is not None else
               "run the crowdsim-generate command that made it again")
        raise ValueError(f"{e} (the suite's folder is damaged: {fix})") from None
    return suite, seqs


# ----------------------------------------------------------------------------------------------
# one benchmark sequence (a recording) with its ground truth
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BenchSequence:
    """One recording as the benchmark uses it: every scan, and ground truth on the annotated ones.

    It is a :class:`detector.eval.streaming.AnnotatedRecording` (``name``, ``seqs``, ``scans``, ``persons``,
    ``annotation_index()``), like a :class:`detector.data.drow.Recording`, so the bench and ``crowdsim-eval`` share
    one streaming loop (:func:`detector.eval.streaming.detect_recordings`).
    """

    name: str
    scans: np.ndarray            # (S, N) float32
    seqs: np.ndarray             # (S,) the recording's seq numbers
    annotated_rows: np.ndarray   # (A,) rows of the scored (annotated) scans
    persons: list                # A arrays (k, 2) of (r, phi)
    beams: list | None           # A arrays (k,) beams hitting each person, or None (real data)
    truth: sidecar.SceneTruth | None = None   # the simulator's exact truth (simulated suites), else None
    odometry: np.ndarray | None = None        # (S, 3) each scan's odometry pose (x, y, theta), else None

    def annotation_index(self) -> np.ndarray:
        return self.annotated_rows


def load_sequences(split_dir: Path, with_beams: bool, max_scans: int | None = None,
                   burn_in: int = 0, names: Collection[str] | None = None) -> list[BenchSequence]:
    """Every recording of a DROW-format split (or those ``names``, in the split's order), read by
    :func:`detector.eval.scored.read_scored` (crowdsim-eval's reader): with the crowdsim sidecar (``with_beams``,
    required: a simulated suite), also each person's beam count and the simulator's truth
    (:class:`detector.data.sidecar.SceneTruth`); without it, none read (the real DROW split).

    ``burn_in``: annotated scans in the first rows are not scored. ``max_scans`` keeps only the first
    scans of each recording (for smoke runs).
    """
    paths = drow.list_recordings(split_dir)
    if names is not None:
        paths = [p for p in paths if p.name[: -len(".bag.csv")] in names]
        if len(paths) != len(names):
            raise ValueError(f"{split_dir}: {len(names) - len(paths)} of its {len(names)} recordings are missing")
    recs = read_scored(paths, burn_in=burn_in, max_scans=max_scans, sidecars="required" if with_beams else "ignored")
    seqs = [BenchSequence(r.name, r.scans, r.seqs, r.rows, r.persons, r.beams, r.truth, r.odometry) for r in recs]
    if not seqs:
        raise ValueError(f"{split_dir}: no DROW recordings (*.bag.csv) found")
    return seqs
