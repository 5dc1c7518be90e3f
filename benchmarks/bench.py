"""``crowdsim-bench``: sampling-rate robustness of person detectors against exact ground truth.

    crowdsim-bench --stride 3                 # stride 1 and 3 on the default suite (DROW-like scenes)
    crowdsim-bench --strides 1,2,3,4,5        # the paper's Table V
    crowdsim-bench --stride 3 --suite large   # tighter intervals (see SUITES); --suite crowd: the crowd presets
    crowdsim-bench --stride 3 --suite data/my_scenes   # your own: crowdsim-generate data/my_scenes --annotate all
    crowdsim-bench --stride 3 --drow-dir ~/data/DROW-v2     # ... beside the real DROW test split
    crowdsim-bench --stride 3 --ckpt mine=runs/dr_spaam.pt  # add your own checkpoint (or .onnx model) as a row
    crowdsim-bench --stride 3 --detector mine=my_pkg.det:make --detector-arg mine:threshold=0.3   # any detector
    crowdsim-bench --list-detectors                          # built-ins and installed crowdsim.detectors plug-ins

What it measures (the paper's Table V, on simulated data): a scanner running at 1/s of its rate
delivers every s-th scan. For each stride s the detectors see exactly that stream:

* the simulated suite has every scan labelled from the exact ground truth: a built-in suite (``--suite``
  ``default``, ``large`` or ``crowd``: :data:`SUITES`, simulated once with ``crowdsim-generate`` and
  cached on disk) or a folder a user made with ``crowdsim-generate --annotate all`` (:func:`open_suite`),
  read and scored the same way (:func:`suite_sequences`). At stride s each recording splits into the s
  interleaved streams with offsets 0..s-1, which together cover every scan once, so the *same* scans
  are scored at every stride, each in the every-s-th stream that ends at it. DR-SPAAM carries its
  template along the stream, DROW3 sees single scans, DROW (T=5) the last five scans of the stream.
  The first :data:`BURN_IN` scans of each recording are streamed but never scored, at any stride, so
  that up to stride 5 every scored scan has its full context.
* the real DROW test split (``--drow-dir``) is annotated sparsely, so each annotated scan is scored
  with the scans before it at stride s as its context (:data:`detector.eval_cli.DEFAULT_CONTEXT` scans,
  or DROW's own T: enough to fill DROW's buffer and to warm DR-SPAAM's template), as the paper did.

Scoring is the DROW protocol (:mod:`detector.evaluation`) at 0.3 m and 0.5 m. Persons hit by fewer
than ``--min-beams`` beams cannot be seen at all; they are "don't care" through the evaluation's
ignore mask (never missed, and a detection on them is neither right nor wrong). ``--min-beams 0`` is
the plain DROW rule where everyone counts. Real DROW has no beam counts, so there everyone counts.
As in DROW's person evaluation, only persons are ground truth: walker and wheelchair users are
neither targets nor don't-care (the shipped detectors are trained to leave them out).

Every row is a :mod:`detector.protocol` detector (the shipped networks and the leg detector included), run
through :func:`detector.eval_cli.detect_recordings`: ``reset()`` per stream, ``observe()`` for unscored
scans, ``__call__`` for scored ones, or the batched ``detect_streams`` when the detector has it. FPS is scored
scans per second of detector time (the whole call: cutout, network, post-processing); context and unscored
scans are not timed. A detector that fails (import, factory, a wrong or non-finite output, an exception) is
reported in one line, its rows are marked ``"status": "failed"`` and the exit status is 1.

Outputs in ``--out``: ``results.json``, ``results.csv``, ``pr_stride<s>.png`` (precision-recall at
0.5 m, one curve per method), and with ``--rerun FILE.rrd`` a recording of the scans, the ground truth
and every method's detections.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Collection, Sequence

import numpy as np

from crowdsim.ground_truth import AgentClass
from crowdsim.scanner import get_scanner
from detector import drow
from detector.evaluation import DEFAULT_MIN_BEAMS, evaluate
from detector.jsonio import write_json_atomic
from detector.protocol import (BUILTIN, ENTRY_POINT_GROUP, CheckedDetector, DetectorError, DetectorSpec, is_stateless,
                               installed_detectors, parse_detector_arg, parse_detector_option, resolve)

PROG = "crowdsim-bench"
RADII = (0.3, 0.5)


# ----------------------------------------------------------------------------------------------
# the suites: built-in (simulated once, cached) or a user's folder
# ----------------------------------------------------------------------------------------------
SUITE_VERSION = 5          # 3: named suites (default and large DROW-like, crowd), at least 12 recordings each;
                           # 4: the default 12 recordings (16 x 25 scans took 6.5 min for --stride 3 on 2 cores);
                           # 5: large sized to AP0.5 +-2 points (benchmarks.suite_size), 1,620 recordings
#: the first scans of every suite recording are streamed but never scored, at any stride, so that each
#: scored scan has a full context (DROW's five scans, four earlier templates for DR-SPAAM) up to stride 5
BURN_IN = 20
#: every built-in suite has at least this many recordings (the unit of the bootstrap); a user's folder
#: with fewer is scored with a warning
MIN_RECORDINGS = 12


@dataclass(frozen=True)
class BuiltinSuite:
    """A named benchmark suite: a fixed ``crowdsim-generate`` configuration (test split, every scan annotated).

    Fields:
        name: what ``--suite`` takes.
        scenes: ``"drow-like"`` (the care-facility presets and every other default of ``crowdsim-generate``,
            :mod:`crowdsim.care`) or ``"crowd"`` (the crowd presets hall, corridor, crossing, doorway, aisle,
            round-robin, nothing randomised but the layouts).
        recordings: number of recordings (at least :data:`MIN_RECORDINGS`).
        scans: scans per recording, the first ``--burn-in`` (:data:`BURN_IN`) of them unscored.
        seed: the data set's seed.
        about: one line for ``--help``: what the suite is for and how long ``--stride 3`` takes on it.
    """

    name: str
    scenes: str
    recordings: int
    scans: int
    seed: int
    about: str

    def __post_init__(self) -> None:
        from detector._checks import check_int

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
            # --scans S --seed SEED` writes the same files
            return GenerateConfig(**common)
        # the crowd presets as suite v2 had them: the robot parked in half the recordings, only the layouts random
        return GenerateConfig(**common, scenarios=("hall", "corridor", "crossing", "doorway", "aisle"),
                              scanner="drow", robot="mixed", moving_fraction=0.5, min_beams=0, annotate_range=15.0,
                              randomisation=Randomisation(density=(1.0, 1.0), speed=(1.0, 1.0), leg_radius=None,
                                                          noise=None, bias=None, dropout=None))

    def describe(self) -> str:
        """``"default (12 DROW-like recordings x 25 scans): ..."``, for ``--help``."""
        scenes = {"drow-like": "DROW-like", "crowd": "crowd"}.get(self.scenes, self.scenes)
        return f"{self.name} ({self.recordings} {scenes} recordings x {self.scans} scans): {self.about}"


#: The built-in suites, by ``--suite`` name. Changing one changes its numbers: bump :data:`SUITE_VERSION`
#: (the cache folder is named after it, so an old cache is never mixed with a new suite). The runtimes are
#: ``crowdsim-bench --stride 3 --suite NAME`` from an empty cache, the four shipped detectors, float32, on
#: the project's 2-core AMD EPYC with other jobs beside it (README).
SUITES: dict[str, BuiltinSuite] = {s.name: s for s in (
    BuiltinSuite("default", "drow-like", 12, 25, 20270301,
                 "the default, sized to the 5-minute budget of --stride 3 on 2 CPU cores (README)"),
    BuiltinSuite("large", "drow-like", 1620, 40, 20270302,
                 "AP0.5 intervals within 2 points either side (sized by benchmarks.suite_size on 120 of its "
                 "recordings); --strides 1,2,3,4,5 takes about 70 h on 2 CPU cores: a GPU's work"),
    BuiltinSuite("crowd", "crowd", 15, 50, 20261213,
                 "the crowd presets, 3 recordings each (the first 6 are suite v2's)"),
)}
DEFAULT_SUITE = "default"


def suite_config(name: str = DEFAULT_SUITE):
    """The :class:`crowdsim.generate.GenerateConfig` of built-in suite ``name`` (:data:`SUITES`)."""
    return SUITES[name].config()


def default_cache_dir() -> Path:
    base = os.environ.get("CROWDSIM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "crowdsim")
    return Path(base) / "bench"


def suite_dir(cache_dir: Path, name: str = DEFAULT_SUITE) -> Path:
    """The cache folder of built-in suite ``name``: named after it, its version and a hash of everything that
    defines it (configuration, scanner, package version), so a changed suite is never read from an old cache."""
    import hashlib

    import crowdsim

    cfg = suite_config(name)
    key = json.dumps({"config": cfg.to_dict(), "scanner": get_scanner(cfg.scanner).to_dict(),
                      "version": crowdsim.__version__}, sort_keys=True)
    return cache_dir / f"suite-{name}-v{SUITE_VERSION}-{hashlib.sha256(key.encode()).hexdigest()[:10]}"


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr)


def _clear_suite(root: Path) -> None:
    """Delete every file of a cached suite that cannot be verified (only the files crowdsim-generate writes)."""
    from detector.manifest import MANIFEST_FILE, PLAN_FILE

    for name in (MANIFEST_FILE, PLAN_FILE, "run_log.json"):
        (root / name).unlink(missing_ok=True)
    for split in drow.SPLITS:
        if (root / split).is_dir():
            for f in (root / split).glob("*.bag.*"):
                f.unlink()


def ensure_suite(cache_dir: Path, name: str = DEFAULT_SUITE, progress: bool = True,
                 say: Callable[[str], None] = _say) -> Path:
    """Built-in suite ``name``'s DROW-format folder, simulated once and verified against its manifest on every use.

    The manifest holds the SHA-256 of every file (:mod:`detector.manifest`): a missing or altered file makes
    that recording re-simulated (``crowdsim-generate`` resumes it, with a line saying so), never scored as it
    is. A manifest that cannot be read, or one without checksums (written by an older crowdsim), makes the
    whole suite re-simulated.

    Raises:
        ValueError: the suite cannot be simulated, or is still damaged afterwards (the message says what to delete).
    """
    from crowdsim.generate import generate
    from detector.manifest import DatasetError, dataset_problems, read_metadata

    root = suite_dir(cache_dir, name)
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
        say(f"simulating the benchmark suite {name} v{SUITE_VERSION} once into {root}")
    # generate() re-simulates what is missing or altered (it says which) and rewrites the manifest
    generate(root, suite_config(name), workers=1, progress=progress, say=lambda m: say(f"cached suite: {m}"))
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
        return f"suite {self.name} v{SUITE_VERSION}" if self.builtin is not None else f"suite {self.name}"


def open_suite(text: str) -> Suite:
    """``--suite``: a built-in suite's name, or a folder made by ``crowdsim-generate --annotate all`` (its root,
    with ``manifest.json``, or one of its split folders), checked here: finished, every file as written
    (:func:`detector.manifest.check_dataset`), every scan annotated, the DROW scanner's beams and rate.

    Raises:
        UsageError: neither a built-in name nor such a folder, or a folder of another kind (the line says why).
        DatasetError: an unfinished run, unreadable metadata, or a recording missing or altered.
    """
    from detector._checks import UsageError
    from detector.manifest import MANIFEST_FILE, check_dataset, read_metadata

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
    recs = tuple((r["split"], r["name"]) for s in drow.SPLITS for r in manifest["recordings"]
                 if r["split"] == s and (split is None or s == split))
    if not recs:
        raise UsageError(f"{where}: no recordings in " + (f"its {split} split" if split else "its manifest"))
    return Suite(str(text), None, root, recs)


def _check_scanner(where: str, spec: Any) -> None:
    """The shipped detectors read the DROW scanner's scans: refuse a folder simulated with other beams or rate."""
    from crowdsim.scanner import ScannerSpec
    from detector._checks import UsageError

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


def suite_sequences(suite: Suite, cache_dir: Path, *, max_scans: int | None, burn_in: int,
                    progress: bool = True) -> tuple[Suite, list[BenchSequence]]:
    """The recordings of ``suite`` as :class:`BenchSequence` rows, with beam counts: a built-in suite simulated
    into ``cache_dir`` if needed, then read exactly like a user's folder (the recordings its manifest lists,
    split by split). Returns the suite with its ``root`` and ``recordings`` filled in.
    """
    from detector.manifest import MANIFEST_FILE

    if suite.builtin is not None:
        root = ensure_suite(cache_dir, suite.name, progress=progress)
        manifest = json.loads((root / MANIFEST_FILE).read_text())
        suite = Suite(suite.name, suite.builtin, root,
                      tuple((r["split"], r["name"]) for s in drow.SPLITS for r in manifest["recordings"]
                            if r["split"] == s))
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

    It is a :class:`detector.eval_cli.AnnotatedRecording` (``name``, ``seqs``, ``scans``, ``persons``,
    ``annotation_index()``), like a :class:`detector.drow.Recording`, so the bench and ``crowdsim-eval`` share
    one streaming loop (:func:`detector.eval_cli.detect_recordings`).
    """

    name: str
    scans: np.ndarray            # (S, N) float32
    seqs: np.ndarray             # (S,) the recording's seq numbers
    annotated_rows: np.ndarray   # (A,) rows of the scored (annotated) scans
    persons: list                # A arrays (k, 2) of (r, phi)
    beams: list | None           # A arrays (k,) beams hitting each person, or None (real data)

    def annotation_index(self) -> np.ndarray:
        return self.annotated_rows


def load_sequences(split_dir: Path, with_beams: bool, max_scans: int | None = None,
                   burn_in: int = 0, names: Collection[str] | None = None) -> list[BenchSequence]:
    """Read every recording of a DROW-format split (or those ``names``); with the crowdsim sidecar, also each
    person's beam count.

    ``burn_in``: annotated scans in the first rows are not scored. ``max_scans`` keeps only the first
    scans of each recording (for smoke runs).
    """
    from crowdsim.generate import SIDECAR_SUFFIX

    seqs = []
    paths = drow.list_recordings(split_dir)
    if names is not None:
        paths = [p for p in paths if p.name[: -len(".bag.csv")] in names]
        if len(paths) != len(names):
            raise ValueError(f"{split_dir}: {len(names) - len(paths)} of its {len(names)} recordings are missing")
    for csv_path in paths:
        rec = drow.read_recording(csv_path)
        rows = rec.annotation_index()
        persons = [rec.persons[i] for i in range(rec.num_annotated)]
        beams = None
        if with_beams:
            side = drow.read_sidecar(drow.recording_prefix(csv_path), SIDECAR_SUFFIX)
            m = side["agent_written"] & (side["agent_class"] == int(AgentClass.PERSON))
            for s, p in zip(rec.annotated_seqs, persons):        # the same persons, in the same order
                mine = side["agent_rphi"][m & (side["agent_seq"] == s)]
                if not np.array_equal(mine, np.asarray(p).reshape(-1, 2)):
                    raise ValueError(f"{csv_path}: the sidecar's persons of seq {s} differ from the .wp file's")
            beams = drow.person_beams(side, rec.annotated_seqs, persons)
        end = rec.num_scans if max_scans is None else max_scans
        keep = (rows >= burn_in) & (rows < end)
        rows, persons = rows[keep], [p for p, k in zip(persons, keep) if k]
        beams = None if beams is None else [b for b, k in zip(beams, keep) if k]
        seqs.append(BenchSequence(rec.name, rec.scans[:end], rec.seqs[:end], rows, persons, beams))
    if not seqs:
        raise ValueError(f"{split_dir}: no DROW recordings (*.bag.csv) found")
    return seqs


# ----------------------------------------------------------------------------------------------
# methods
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Method:
    """A row of the table: a name and the detector it runs (any :mod:`detector.protocol` detector).

    ``model`` is the network family (``"DR-SPAAM"``, ``"DROW3"``, ``"DROW"``) of the shipped models and
    ``--ckpt`` rows, which also get the run's ``--precision`` and ``--device``; ``None`` for other detectors.
    """

    name: str
    spec: DetectorSpec
    model: str | None = None

    @property
    def source(self) -> str:
        """Where the detector comes from, for results.json."""
        t = self.spec.target
        try:
            path = resolve(t)
        except DetectorError:
            return t
        return t if path == t else f"{t} ({path})"

    def build(self, precision: str, device: str, beam_angles: np.ndarray, scan_period: float) -> CheckedDetector:
        extra = {"precision": precision, "device": device} if self.model is not None else {}
        return self.spec.build(beam_angles, scan_period, **extra)


SHIPPED_NAMES = {"DR-SPAAM": "DR-SPAAM", "DROW3": "DROW3", "DROW": "DROW (T=5)", "legs": "legs"}


def default_methods(names: Sequence[str] | None = None) -> list[Method]:
    """The shipped detectors (all, or those named by key or table name): the three networks and the
    training-free leg detector; a missing network is an error."""
    from detector.pretrained import PRETRAINED, pretrained_path

    keys = list(SHIPPED_NAMES)
    if names is not None:
        lookup = {**{k: k for k in keys}, **{v: k for k, v in SHIPPED_NAMES.items()}}
        unknown = [n for n in names if n not in lookup]
        if unknown:
            from detector._checks import UsageError

            raise UsageError(f"--methods = {','.join(names)!r}: unknown {unknown}; shipped detectors: {','.join(keys)}")
        keys = [lookup[n] for n in names]
    out = []
    for key in keys:
        model = None
        if key in PRETRAINED:
            pretrained_path(key)                  # a missing file fails here, not mid-run
            model = PRETRAINED[key][1]
        out.append(Method(SHIPPED_NAMES[key], DetectorSpec(SHIPPED_NAMES[key], key), model))
    return out


def method_from_checkpoint(name: str, path: Path) -> Method:
    """A user's checkpoint: the model comes from its metadata, or from its keys (DR-SPAAM has a gate)."""
    from detector.protocol import checkpoint_model

    model, _ = checkpoint_model(str(path))
    return Method(name, DetectorSpec(name, f"ckpt:{path}"), model)


def checkpoint_row_name(path: str) -> str:
    """A ``--ckpt PATH`` row's name: the checkpoint's ``name`` (``crowdsim-train`` writes it: ``"DR-AM"``,
    ``"DR-SPAAM (frozen gate)"``), else the file's stem."""
    from detector._checks import UsageError
    from detector.checkpoint import CheckpointError, load_checkpoint

    if str(path).endswith(".onnx"):
        return Path(path).stem
    try:
        saved = load_checkpoint(path).get("name")
    except (CheckpointError, OSError) as e:
        raise UsageError(f"--ckpt = {path!r}: not NAME=PATH or a readable checkpoint PATH ({e})") from None
    return saved if isinstance(saved, str) and saved else Path(path).stem


def methods_from_options(detectors: Sequence[str], detector_args: Sequence[str]) -> list[Method]:
    """``--detector NAME=TARGET`` rows with their ``--detector-arg NAME:key=value`` keyword arguments."""
    named = [parse_detector_option(d) for d in detectors]
    kwargs: dict[str, dict[str, Any]] = {n: {} for n, _ in named}
    for text in detector_args:
        n, key, value = parse_detector_arg(text)
        if n not in kwargs:
            raise ValueError(f"--detector-arg {text!r}: no --detector named {n!r} (named: {', '.join(kwargs) or 'none'})")
        kwargs[n][key] = value
    if len(kwargs) != len(named):
        dup = sorted({n for n, _ in named if [m for m, _ in named].count(n) > 1})
        raise ValueError(f"--detector: the row name {dup[0]!r} is given twice")
    from detector.pretrained import PRETRAINED

    builtin_model = {k: PRETRAINED[k][1] for k in PRETRAINED}
    for n, t in named:
        try:
            resolve(t)              # an unknown name is bad input (exit 2); a broken plug-in fails its row
        except DetectorError as e:
            from detector._checks import UsageError

            raise UsageError(f"--detector = {n + '=' + t!r}: {e}") from None
    return [Method(n, DetectorSpec(n, t, kwargs[n]), builtin_model.get(t)) for n, t in named]


def list_detectors() -> str:
    """The ``--list-detectors`` text: the built-in detectors, then the installed ``crowdsim.detectors`` plug-ins."""
    lines = ["built in:"] + [f"  {n:<20} {t}" for n, t in BUILTIN.items()]
    installed = installed_detectors()
    lines.append(f"installed plug-ins (entry points '{ENTRY_POINT_GROUP}'):")
    lines += [f"  {n:<20} {t}" for n, t in installed.items()] or ["  (none)"]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# running the detectors
# ----------------------------------------------------------------------------------------------
@dataclass
class Detections:
    """Detections of one method at one stride, for the scored scans of every sequence, and its speed."""

    xy: list = field(default_factory=list)       # per scored scan (K, 2)
    cls: list = field(default_factory=list)      # per scored scan (K,)
    calls: int = 0                               # scored detector calls
    seconds: float = 0.0                         # time in those calls (the whole call: cutout, network, grouping)

    def add(self, xy, cls):
        self.xy.append(np.asarray(xy, np.float64).reshape(-1, 2))
        self.cls.append(np.asarray(cls, np.float64).reshape(-1))


def run_method(det, seqs: Sequence[BenchSequence], stride: int, context: int, out: Detections,
               tick: Callable[[int], None]) -> None:
    """Detections of ``det`` (a :mod:`detector.protocol` detector) on the annotated scans of every sequence
    at temporal ``stride``, through :func:`detector.eval_cli.detect_recordings` (batched streams when the
    detector has them).

    ``context = 0``: the ``stride`` interleaved every-s-th streams of each sequence (simulated suite);
    ``context = K``: each annotated scan after the ``K - 1`` scans before it at ``stride`` (real DROW).
    Only the scored calls are timed: FPS is the cost of one scored scan in a stream.
    """
    from detector.eval_cli import StreamTiming, detect_recordings

    timing = StreamTiming()
    per_seq = detect_recordings(det, seqs, stride=stride, context=context, timing=timing, tick=tick)
    for dets in per_seq:
        for xy, cls in dets:
            out.add(xy, cls)
    out.calls += timing.calls
    out.seconds += timing.seconds


# ----------------------------------------------------------------------------------------------
# scoring
# ----------------------------------------------------------------------------------------------
def ground_truth_arrays(seqs: Sequence[BenchSequence], min_beams: int):
    """Stacked DROW-protocol ground truth (xy, frame ids, ignore mask) of all annotated scans, in order."""
    gt_xy, gt_frames, ignore = [], [], []
    frame = 0
    for s in seqs:
        for i in range(len(s.annotated_rows)):
            p = np.asarray(s.persons[i], np.float64).reshape(-1, 2)
            gt_xy.append(np.stack([p[:, 0] * np.cos(p[:, 1]), p[:, 0] * np.sin(p[:, 1])], axis=1))
            gt_frames.append(np.full(len(p), frame, np.int64))
            if s.beams is not None and min_beams > 0:
                ignore.append(np.asarray(s.beams[i]) < min_beams)
            else:
                ignore.append(np.zeros(len(p), bool))
            frame += 1
    cat = lambda a, shape: np.concatenate(a) if a else np.zeros(shape)  # noqa: E731
    return cat(gt_xy, (0, 2)), cat(gt_frames, (0,)).astype(np.int64), cat(ignore, (0,)).astype(bool)


def score(dets: Detections, gt_xy, gt_frames, gt_ignore, num_frames: int):
    n = len(dets.xy)
    if n != num_frames:
        raise RuntimeError(f"{n} scans with detections but {num_frames} scored scans")
    det_frames = np.concatenate([np.full(len(x), f, np.int64) for f, x in enumerate(dets.xy)]) if n else np.zeros(0, np.int64)
    det_xy = np.concatenate(dets.xy) if n else np.zeros((0, 2))
    det_cls = np.concatenate(dets.cls) if n else np.zeros(0)
    return evaluate(det_xy, det_cls, det_frames, gt_xy, gt_frames, radii=RADII,
                    gt_ignore=gt_ignore if gt_ignore.any() else None)


# ----------------------------------------------------------------------------------------------
# uncertainty: bootstrap intervals over recordings (detector.intervals)
# ----------------------------------------------------------------------------------------------
def recording_groups(seqs: Sequence[BenchSequence], min_beams: int) -> tuple[np.ndarray, np.ndarray]:
    """The bootstrap's units: ``(rec_of_frame (F,), counted (G,))``, the recording of every scored scan (in
    :func:`ground_truth_arrays`' order) and each recording's counted (not don't-care) persons."""
    frames = np.array([len(s.annotated_rows) for s in seqs], np.int64)
    rec_of_frame = np.repeat(np.arange(len(seqs)), frames)
    _, gt_frames, ignore = ground_truth_arrays(seqs, min_beams)
    return rec_of_frame, np.bincount(rec_of_frame[gt_frames[~ignore]], minlength=len(seqs))


def detection_recordings(dets: Detections, rec_of_frame: np.ndarray) -> np.ndarray:
    """``(D,)`` the recording of every detection, in :func:`score`'s input order."""
    det_frames = np.repeat(np.arange(len(dets.xy)), [len(x) for x in dets.xy]) if dets.xy else np.zeros(0, np.int64)
    return rec_of_frame[det_frames]


def _intervals(rows: list[dict], results: dict, all_dets: dict, datasets, strides: list[int], methods, label: str,
               args) -> list[dict]:
    """Fill every row's ``*_lo`` / ``*_hi`` (95 % bootstrap over recordings) and return the paired differences
    of AP0.5: each pair of methods at each stride, and each method's change from stride 1."""
    from detector.intervals import METRICS, bootstrap_scores, percentile_interval, resample_counts

    samples: dict[tuple[str, int, str], dict[float, np.ndarray]] = {}
    by_result: dict[int, dict[float, np.ndarray]] = {}      # a stateless detector's one result, every stride
    by_key = {(r["data"], r["stride"], r["method"]): r for r in rows}
    out: list[dict] = []
    for data, seqs, simulated in datasets:
        rec_of_frame, counted = recording_groups(seqs, args.min_beams if simulated else 0)
        counts = resample_counts(len(seqs), args.bootstrap, args.seed)      # the same resamples for every row
        for stride in strides:
            for m in methods:
                res = results.get((data, stride, m.name))
                if res is None:
                    continue
                row = by_key[(data, stride, m.name + label)]
                per_r = by_result.get(id(res))
                if per_r is None:
                    group = detection_recordings(all_dets[(data, stride, m.name)], rec_of_frame)
                    per_r = by_result[id(res)] = {r: bootstrap_scores(res[r].curve, group, counted, counts)
                                                  for r in RADII}
                for r in RADII:
                    b, est = per_r[r], res[r]
                    for col, name in enumerate(METRICS):
                        key = f"{name}_{r}"
                        if f"{key}_lo" in row:
                            iv = percentile_interval(getattr(est, name), b[:, col])
                            row[f"{key}_lo"], row[f"{key}_hi"] = _num(iv.lo), _num(iv.hi)
                samples[(data, stride, m.name)] = per_r
        for stride in strides:
            names = [m.name for m in methods if (data, stride, m.name) in samples]
            for i, a in enumerate(names):
                for b in names[i + 1:]:
                    out.append(_difference(data, f"{a} - {b}", stride, stride, a, b, results, samples))
        if 1 in strides:
            for m in methods:
                for stride in strides:
                    if stride != 1 and (data, stride, m.name) in samples and (data, 1, m.name) in samples:
                        out.append(_difference(data, f"{m.name}: stride {stride} - stride 1", stride, 1, m.name,
                                               m.name, results, samples))
    return out


def _difference(data: str, what: str, sa: int, sb: int, a: str, b: str, results, samples) -> dict:
    from detector.intervals import paired_interval

    ra, rb = results[(data, sa, a)][0.5], results[(data, sb, b)][0.5]
    iv = paired_interval(ra.ap, rb.ap, samples[(data, sa, a)][0.5][:, 0], samples[(data, sb, b)][0.5][:, 0])
    return {"data": data, "stride": sa, "difference": what, "metric": "ap_0.5", "estimate": _num(iv.estimate),
            "lo": _num(iv.lo), "hi": _num(iv.hi), "resolved": None if math.isnan(iv.lo) else not iv.spans_zero}


def _num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _fmt_differences(diffs: list[dict], args, datasets) -> str:
    pts = lambda v: "-" if v is None else f"{100 * v:+.1f}"  # noqa: E731
    n = ", ".join(f"{len(s)} recordings of {d}" + (f" ({args.suite.label()})" if d == "sim" else "")
                  for d, s, _ in datasets)
    lines = [f"paired differences of AP0.5, 95 % bootstrap intervals ({args.bootstrap} resamples of the {n}, "
             f"seed {args.seed}); 'not resolved': the interval contains 0; 'identical': the same scores on every scan"]
    w = max(len(x["difference"]) for x in diffs)
    for x in diffs:
        same = x["estimate"] == x["lo"] == x["hi"] == 0.0
        verdict = "  identical" if same else ("" if x["resolved"] in (None, True) else "  not resolved")
        lines.append(f"{x['data']:<4}  s={x['stride']}  {x['difference']:<{w}}  {pts(x['estimate'])} "
                     f"[{pts(x['lo'])}, {pts(x['hi'])}]{verdict}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------------------------
def _fmt_table(rows: list[dict]) -> str:
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
    ci = any(r.get("ap_0.5_lo") is not None for r in rows)
    head = ["data", "stride", "method", "AP0.3", "AP0.5"] + (["95 % interval"] if ci else []) + ["peak-F1", "EER",
                                                                                                 "FPS"]
    body = [[r["data"], str(r["stride"]), r["method"], pct(r["ap_0.3"]), pct(r["ap_0.5"])]
            + ([f"[{pct(r['ap_0.5_lo'])}, {pct(r['ap_0.5_hi'])}]" if r.get("ap_0.5_lo") is not None else "-"]
               if ci else [])
            + [pct(r["peak_f1_0.5"]), pct(r["eer_0.5"]), "FAILED" if r.get("status") == FAILED else f"{r['fps']:.1f}"]
            for r in rows]
    w = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i < 3 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, body)])


def _side_by_side(rows: list[dict], datas: list[str]) -> str:
    """AP0.5 and peak-F1 of every (stride, method) on each data set, in adjacent columns."""
    by = {(r["data"], r["stride"], r["method"]): r for r in rows}
    keys = sorted({(r["stride"], r["method"]) for r in rows}, key=lambda k: (k[0], [r["method"] for r in rows].index(k[1])))
    head = ["stride", "method"] + [f"{c} {d}" for d in datas for c in ("AP0.5", "F1")]
    body = []
    for stride, method in keys:
        cells = [str(stride), method]
        for d in datas:
            r = by.get((d, stride, method))
            pct = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
            cells += [pct(r["ap_0.5"]), pct(r["peak_f1_0.5"])] if r else ["-", "-"]
        body.append(cells)
    w = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i < 2 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, body)])


OK, FAILED = "ok", "failed"
#: a row's keys, in the CSV's column order
ROW_KEYS = ("data", "suite", "stride", "method", "status", "precision", "fps", "calls", "scored_scans",
            "ap_0.3", "peak_f1_0.3", "eer_0.3", "ap_0.5", "peak_f1_0.5", "eer_0.5", "ap_0.3_lo", "ap_0.3_hi",
            "ap_0.5_lo", "ap_0.5_hi", "peak_f1_0.5_lo", "peak_f1_0.5_hi", "eer_0.5_lo", "eer_0.5_hi", "num_gt",
            "num_ignored", "num_dropped_0.5", "error")


def _row(data: str, stride: int, method: str, res, dets: Detections, num_ignored: int) -> dict:
    row = {k: None for k in ROW_KEYS}
    row.update({"data": data, "stride": stride, "method": method, "status": OK,
                "fps": dets.calls / dets.seconds if dets.seconds > 0 else float("nan"),
                "calls": dets.calls, "scored_scans": len(dets.xy)})
    for r in RADII:
        d = res[r].to_dict()          # NaN (nobody to find) becomes None
        row[f"ap_{r}"], row[f"peak_f1_{r}"], row[f"eer_{r}"] = d["ap"], d["peak_f1"], d["eer"]
    row["num_gt"] = res[0.5].num_gt
    row["num_ignored"] = num_ignored
    row["num_dropped_0.5"] = res[0.5].num_dropped
    return row


def _failed_row(data: str, stride: int, method: str, error: str) -> dict:
    """A row whose detector could not be built or failed on a scan: no scores, the reason in ``error``."""
    row = {k: None for k in ROW_KEYS}
    row.update({"data": data, "stride": stride, "method": method, "status": FAILED, "error": error})
    return row


def _plot(path: Path, stride: int, curves: dict[str, Any], data: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.2), dpi=120)
    for name, res in curves.items():
        r5 = res[0.5]
        ax.plot(r5.curve.recalls, r5.curve.precisions, label=f"{name} (AP0.5 {100 * r5.ap:.1f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_title(f"{data}, stride {stride}, association radius 0.5 m")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------------------------
# the command
# ----------------------------------------------------------------------------------------------
def _parse_strides(args) -> list[int]:
    from detector._checks import check_int, parse_int_list

    if args.strides is not None:
        strides = parse_int_list("--strides", args.strides, lo=1)
    else:
        strides = [1, check_int("--stride", args.stride, lo=1)]
    return sorted(set(strides))


def _suite_help() -> str:
    return ("the simulated recordings to score (every scan after --burn-in, at every stride). A built-in suite, "
            "simulated once into --cache: " + "; ".join(s.describe() for s in SUITES.values())
            + ". Or a folder made by crowdsim-generate --annotate all (your own scenes): its root (with "
            "manifest.json: every recording its manifest lists, all splits) or one split folder (that split's), "
            "streamed and scored exactly like a built-in suite; refused if unfinished or altered, not --annotate "
            f"all, or not the DROW scanner's beams and rate; fewer than {MIN_RECORDINGS} recordings: a warning "
            f"(wide intervals). Default: {DEFAULT_SUITE}")


def _parser() -> argparse.ArgumentParser:
    from detector._cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0].replace("``", ""))
    p.add_argument("--stride", type=int, default=3, help="temporal stride to test (stride 1 is always added)")
    p.add_argument("--strides", default=None, help="comma-separated strides, e.g. 1,2,3,4,5 (overrides --stride)")
    p.add_argument("--out", type=Path, default=Path("bench_out"), help="folder for results.json/.csv and plots")
    p.add_argument("--suite", default=None, metavar="NAME_OR_PATH", help=_suite_help())
    p.add_argument("--cache", type=Path, default=None,
                   help="where the built-in suites are cached (default: $CROWDSIM_CACHE, else ~/.cache/crowdsim)")
    p.add_argument("--min-beams", type=int, default=DEFAULT_MIN_BEAMS,
                   help="persons hit by fewer beams are don't-care (0: the plain DROW rule, everyone counts)")
    p.add_argument("--drow-dir", type=Path, default=None, help="real DROW data set root (its --drow-split is scored)")
    p.add_argument("--drow-split", default="test", help="the split of --drow-dir to score")
    p.add_argument("--no-sim", action="store_true", help="skip the simulated suite (only with --drow-dir)")
    p.add_argument("--ckpt", action="append", default=[], metavar="[NAME=]PATH",
                   help="add a checkpoint as a row (without NAME: the name in its metadata, e.g. DR-AM)")
    p.add_argument("--detector", action="append", default=[], metavar="NAME=TARGET",
                   help="add any detector as a row: TARGET is package.module:factory, an installed "
                        f"'{ENTRY_POINT_GROUP}' entry point or a built-in name (see --list-detectors)")
    p.add_argument("--detector-arg", action="append", default=[], metavar="NAME:key=value",
                   help="keyword argument of --detector NAME's factory (value: a JSON literal, else a string)")
    p.add_argument("--list-detectors", action="store_true", help="list the built-in and installed detectors and exit")
    p.add_argument("--methods", default=None,
                   help="comma-separated subset of the shipped detectors: DR-SPAAM,DROW3,DROW,legs")
    p.add_argument("--no-shipped", action="store_true", help="run only the --ckpt / --detector rows")
    p.add_argument("--precision", choices=("float32", "bfloat16"), default="float32",
                   help="the networks' arithmetic; bfloat16 rows are marked [bf16] and differ from float32's by a "
                        "few tenths of a point (fast only with bf16 units: AMX / AVX512-BF16, or a GPU)")
    p.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    p.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd", help="record scans, truth and detections")
    p.add_argument("--burn-in", type=int, default=BURN_IN,
                   help="the suite (built-in or a folder): the first scans of each recording are streamed but "
                        "not scored")
    p.add_argument("--max-scans", type=int, default=None,
                   help="use only the first N scans of each sequence (quick smoke runs; not the benchmark)")
    p.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                   help="resamples of the recordings for the 95 %% intervals of every score and of the paired "
                        "differences (0: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resamples (the same intervals every run)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check every option, checkpoint and output path, without simulating or scoring anything.

    Adds ``strides`` (sorted list) and ``methods`` (:class:`Method` rows) to the namespace, and turns ``suite``
    into a :class:`Suite` (None with ``--no-sim``).

    Raises:
        ValueError (UsageError, CheckpointError, DatasetError): naming the option or file and the value.
    """
    from detector._checks import UsageError, check_int, check_output_dir, check_output_file
    from detector.detector import parse_device

    args = _parser().parse_args(argv)
    if args.list_detectors:                  # nothing else is checked: the list is printed and that is all
        return args
    args.strides = _parse_strides(args)
    check_int("--min-beams", args.min_beams, lo=0)
    check_int("--bootstrap", args.bootstrap, lo=0)
    check_int("--seed", args.seed, lo=0)
    check_int("--burn-in", args.burn_in, lo=0)
    if args.max_scans is not None:
        check_int("--max-scans", args.max_scans, lo=1)
        if not args.no_sim and args.burn_in >= args.max_scans:
            raise UsageError(f"--burn-in = {args.burn_in} with --max-scans = {args.max_scans}: no scan would be "
                             "scored (the first --burn-in scans of each recording are not)")
    if args.no_sim and args.drow_dir is None:
        raise UsageError("--no-sim needs --drow-dir (there would be nothing to score)")
    if args.drow_dir is not None and not (args.drow_dir / args.drow_split).is_dir():
        raise UsageError(f"--drow-dir = {str(args.drow_dir)!r}: no folder {args.drow_split!r} in it (--drow-split)")
    if args.no_sim and args.suite is not None:
        raise UsageError(f"--suite = {args.suite!r} with --no-sim: --no-sim skips the suite")
    args.suite = None if args.no_sim else open_suite(DEFAULT_SUITE if args.suite is None else args.suite)
    try:
        parse_device(args.device)
    except ValueError as e:
        raise UsageError(f"--device = {args.device!r}: {e}") from None
    check_output_dir("--out", args.out)
    if args.cache is not None:
        check_output_dir("--cache", args.cache)
    if args.rerun is not None:
        check_output_file("--rerun", args.rerun, suffix=".rrd")
    if args.no_shipped:
        if args.methods is not None:
            raise UsageError(f"--methods = {args.methods!r}: chooses shipped models, but --no-shipped leaves them out")
        methods = []
    else:
        names = None if args.methods is None else [m.strip() for m in args.methods.split(",") if m.strip()]
        if names == []:
            raise UsageError(f"--methods = {args.methods!r}: names no model; shipped detectors: DR-SPAAM,DROW3,DROW,legs")
        methods = default_methods(names)
    for spec in args.ckpt:
        name, sep, path = spec.partition("=")
        if not sep and spec:                 # PATH alone: the row is named by the checkpoint's metadata
            name, path = checkpoint_row_name(spec), spec
        if not name or not path:
            raise UsageError(f"--ckpt = {spec!r}: expected NAME=PATH or PATH")
        methods.append(method_from_checkpoint(name, Path(path)))
    methods += methods_from_options(args.detector, args.detector_arg)
    if not methods:
        raise UsageError("no detectors to run: --no-shipped and no --ckpt NAME=PATH or --detector NAME=TARGET")
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise UsageError(f"two rows are named {sorted({n for n in names if names.count(n) > 1})[0]!r}: "
                         "give each --ckpt / --detector its own NAME")
    args.methods = methods
    return args


def main(argv: Sequence[str] | None = None) -> int:
    from detector._cli import run_main

    def body(argv) -> int:
        args = parse_args(argv)
        if args.list_detectors:
            print(list_detectors())
            return 0
        return _run(args)

    return run_main(PROG, body, argv, interrupted="nothing was written to --out; the simulated suite stays cached")


def _header(args, precision: str, datasets) -> str:
    """The opening line: what runs where, and on how much data (so a table is never read without it)."""
    from detector._cli import torch_summary

    parts = []
    for data, seqs, simulated in datasets:
        gt_ignore = ground_truth_arrays(seqs, args.min_beams if simulated else 0)[2]
        size = (f"{len(seqs)} recordings, {sum(s.scans.shape[0] for s in seqs):,} scans, "
                f"{sum(len(s.annotated_rows) for s in seqs):,} scored, {int((~gt_ignore).sum()):,} of "
                f"{len(gt_ignore):,} persons counted")
        parts.append(f"{args.suite.label()} ({size}"
                     + (f"; >= {args.min_beams} beams" if args.min_beams else "") + ")" if simulated
                     else f"{data} ({size})")
    return (f"{PROG}: {precision} on {torch_summary(args.device)}; " + "; ".join(parts)
            + f"; strides {','.join(map(str, args.strides))}; {len(args.methods)} methods")


def _run(args) -> int:
    from tqdm import tqdm

    from detector.eval_cli import context_rows
    from detector.manifest import check_dataset

    strides, methods, precision = args.strides, args.methods, args.precision
    datasets: list[tuple[str, list[BenchSequence], bool]] = []
    t_start = time.perf_counter()
    if args.suite is not None:
        if args.suite.builtin is None and args.suite.num_recordings < MIN_RECORDINGS:
            _say(f"warning: {args.suite.label()} has {args.suite.num_recordings} recordings, fewer than "
                 f"{MIN_RECORDINGS}: its intervals over recordings are wide")
        args.suite, seqs = suite_sequences(args.suite, args.cache or default_cache_dir(), max_scans=args.max_scans,
                                           burn_in=args.burn_in, progress=not args.quiet)
        datasets.append(("sim", seqs, True))
    t_data = time.perf_counter() - t_start
    if args.drow_dir is not None:
        check_dataset(args.drow_dir, [args.drow_split])
        split_dir = args.drow_dir / args.drow_split
        datasets.append((f"DROW {args.drow_split}",
                         load_sequences(split_dir, with_beams=False, max_scans=args.max_scans), False))
    for data, seqs, _ in datasets:
        if not sum(len(s.annotated_rows) for s in seqs):
            raise ValueError(f"{data}: no annotated scan to score (--burn-in = {args.burn_in}, "
                             f"--max-scans = {args.max_scans}; its recordings have "
                             f"{max(s.scans.shape[0] for s in seqs)} scans at most)")
    # Both the simulated suite and DROW use the S300 as DROW recorded it; the scanner spec is the one
    # source of its beam angles and scan period.
    scanner = get_scanner("drow")
    beam_angles = scanner.beam_angles()
    print(_header(args, precision, datasets), flush=True)

    rows: list[dict] = []
    walls = {m.name: 0.0 for m in methods}  # wall time of each method, every scan it was fed (unscored ones too)
    results: dict[tuple[str, int, str], Any] = {}
    all_dets: dict[tuple[str, int, str], Detections] = {}
    from detector.eval_cli import DEFAULT_CONTEXT

    # One detector per method; every stream starts with its reset(). A detector that cannot be built or
    # fails on a scan is reported in one line and its rows are marked failed; the other rows still run.
    detectors: dict[str, CheckedDetector] = {}
    failed: dict[str, str] = {}
    for m in methods:
        try:
            detectors[m.name] = m.build(precision, args.device, beam_angles, scanner.scan_period)
        except DetectorError as e:
            failed[m.name] = str(e)
            print(f"{PROG}: {e}", file=sys.stderr)
    label = "" if precision == "float32" else " [bf16]"
    for data, seqs, simulated in datasets:
        gt = ground_truth_arrays(seqs, args.min_beams if simulated else 0)
        once: dict[str, tuple] = {}          # stateless detectors: scored once, the same at every stride
        for stride in strides:
            for m in methods:
                if m.name in failed:
                    rows.append(_failed_row(data, stride, m.name + label, failed[m.name]))
                    continue
                det = detectors[m.name]
                if m.name in once:               # (the same scans are scored at every stride)
                    dets, res = once[m.name]
                    results[(data, stride, m.name)] = res
                    all_dets[(data, stride, m.name)] = dets
                    rows.append(_row(data, stride, m.name + label, res, dets, int(gt[2].sum())))
                    continue
                # real DROW: DROW's own T scans, else the paper's 10 (enough for any temporal detector)
                context = 0 if simulated else DEFAULT_CONTEXT.get(m.model, getattr(det.det, "num_scans", 10))
                work = sum(s.scans.shape[0] if simulated else
                           sum(len(context_rows(int(r), stride, context)) for r in s.annotated_rows) for s in seqs)
                dets = Detections()
                t0 = time.perf_counter()
                try:
                    with tqdm(total=work, desc=f"{data} s={stride} {m.name}", unit="scan", disable=args.quiet,
                              leave=False, file=sys.stderr) as bar:
                        run_method(det, seqs, stride, context, dets, bar.update)
                except DetectorError as e:
                    failed[m.name] = str(e)
                    print(f"{PROG}: {e}", file=sys.stderr)
                    rows.append(_failed_row(data, stride, m.name + label, failed[m.name]))
                    continue
                walls[m.name] += time.perf_counter() - t0
                res = score(dets, *gt, num_frames=sum(len(x.annotated_rows) for x in seqs))
                if is_stateless(det):
                    once[m.name] = (dets, res)
                results[(data, stride, m.name)] = res
                all_dets[(data, stride, m.name)] = dets
                rows.append(_row(data, stride, m.name + label, res, dets, int(gt[2].sum())))

    suite = args.suite
    for r in rows:
        r["precision"] = precision                 # failed rows too: what the run used
        r["suite"] = suite.name if r["data"] == "sim" else None
    differences: list[dict] = []
    if args.bootstrap:
        differences = _intervals(rows, results, all_dets, datasets, strides,
                                 [m for m in methods if m.name not in failed], label, args)
    args.out.mkdir(parents=True, exist_ok=True)
    print(_fmt_table(rows))
    if differences:
        print("\n" + _fmt_differences(differences, args, datasets))
    if len(datasets) > 1:
        print("\n" + _side_by_side(rows, [d for d, _, _ in datasets]))
    t_total = time.perf_counter() - t_start
    rest = t_total - t_data - sum(walls.values())
    print(f"\ntime (wall): data {t_data:.1f} s; " + ", ".join(f"{n} {w:.1f} s" for n, w in walls.items())
          + f"; the rest (loading the detectors, scoring, intervals) {rest:.1f} s; {t_total:.1f} s in all")
    info = {"suite": None if suite is None else {
                "name": suite.name, "builtin": suite.builtin is not None, "root": str(suite.root),
                "version": SUITE_VERSION if suite.builtin is not None else None,
                "recordings": suite.num_recordings},
            "suite_version": SUITE_VERSION if suite is not None and suite.builtin is not None else None,
            "strides": strides, "min_beams": args.min_beams, "burn_in": args.burn_in,
            "wall_s": {"data": t_data, "methods": walls, "total": t_total},
            "bootstrap": {"resamples": args.bootstrap, "seed": args.seed, "level": 0.95, "unit": "recording"},
            "differences": differences,
            "precision": precision, "device": args.device,
            "methods": [{"name": m.name, "model": m.model, "source": m.source, "kwargs": dict(m.spec.kwargs),
                         "status": FAILED if m.name in failed else OK, "error": failed.get(m.name)} for m in methods],
            "datasets": {d: {"sequences": len(s), "scans": int(sum(x.scans.shape[0] for x in s)),
                             "scored_scans": int(sum(len(x.annotated_rows) for x in s)),
                             "persons": int(sum(sum(len(p) for p in x.persons) for x in s))}
                         for d, s, _ in datasets},
            "results": rows}
    write_json_atomic(args.out / "results.json", info)
    tmp = args.out / "results.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ROW_KEYS))
        w.writeheader()
        w.writerows([{k: ("" if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                     for r in rows])
    os.replace(tmp, args.out / "results.csv")
    for data, _, _ in datasets:
        tag = "" if data == "sim" else "_" + data.replace(" ", "_").lower()
        for stride in strides:
            _plot(args.out / f"pr_stride{stride}{tag}.png", stride,
                  {m.name + label: results[(data, stride, m.name)] for m in methods if (data, stride, m.name) in results},
                  data)
    if args.rerun is not None:
        _record(args.rerun, datasets, strides, [m for m in methods if m.name not in failed], all_dets,
                args.min_beams)
    print(f"\nwrote {args.out / 'results.json'}, {args.out / 'results.csv'} and "
          f"{len(strides) * len(datasets)} precision-recall plots to {args.out}/")
    if failed:
        print(f"{PROG}: {len(failed)} detector(s) failed: {', '.join(failed)} (rows marked failed)", file=sys.stderr)
        return 1
    return 0


def _record(path: Path, datasets, strides, methods, all_dets, min_beams: int) -> None:
    """Scored scans, ground truth and every method's detections (laser frame), one rerun frame per scan.

    The first data set only (the simulated suite, or DROW with ``--no-sim``). Entities: ``laser/scan``
    (points), ``laser/truth`` (persons: green counted, grey don't-care), ``detections/s<stride>/<method>``
    (centres of detections scoring >= 0.5, label = score). Timeline ``frame``: the scored scans in turn.
    """
    import rerun as rr

    data, seqs, simulated = datasets[0]
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("crowdsim-bench")
    rec.save(str(path))
    with rec:
        frame = 0
        for seq in seqs:
            phi = drow.laser_phi(seq.scans.shape[1])
            for i, row in enumerate(seq.annotated_rows):
                rec.set_time("frame", sequence=frame)
                r = seq.scans[row].astype(np.float64)
                rec.log("laser/scan", rr.Points2D(np.stack([r * np.cos(phi), r * np.sin(phi)], 1), radii=0.02,
                                                  colors=[120, 120, 120]))
                p = np.asarray(seq.persons[i]).reshape(-1, 2)
                xy = np.stack([p[:, 0] * np.cos(p[:, 1]), p[:, 0] * np.sin(p[:, 1])], 1)
                ignored = (np.asarray(seq.beams[i]) < min_beams) if (simulated and seq.beams is not None) else \
                    np.zeros(len(xy), bool)
                colors = np.where(ignored[:, None], [[150, 150, 150]], [[40, 170, 60]]).astype(np.uint8)
                rec.log("laser/truth", rr.Points2D(xy, radii=0.3 if len(xy) else None, colors=colors,
                                                   labels=["don't care" if g else "person" for g in ignored]))
                for stride in strides:
                    for m in methods:
                        d = all_dets[(data, stride, m.name)]
                        keep = d.cls[frame] >= 0.5
                        rec.log(f"detections/s{stride}/{_entity(m.name)}",
                                rr.Points2D(d.xy[frame][keep], radii=0.08,
                                            labels=[f"{c:.2f}" for c in d.cls[frame][keep]]))
                frame += 1


def _entity(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


if __name__ == "__main__":
    sys.exit(main())
