"""Simulator throughput: the laser, the world, the Gymnasium env, and memory over a long run.

Run single-core, as the figures are meant (numpy must not spread over threads)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim
    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim --quick                  # about a minute
    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim --sections laser,world   # some sections
    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim --sections laser --baseline HEAD  # before/after

Every section prints a table and ratios against a baseline measured in the same run. Times are given as
wall clock and as CPU time (``time.process_time``, the steadier figure on a shared machine: it leaves out
the time the process waited for a core).

- ``laser``: scans per second of ``crowdsim.sensor.measurement.measure`` against the number of pedestrians (10, 50,
  200), time skew and the echo model with reflectivity on/off (labels always on: every scan carries
  per-beam labels), and of
  the pymunk oracle (baseline). Scene: a room of 20 m x 12 m with 30 wall segments (4 outer walls, 5
  boxes, 6 free walls), P persons = 2P leg circles (radius 5-7 cm, random velocities of a walking
  person's legs, up to about 3 m/s for a swing leg) at random places, the DROW preset scanner near the
  middle, moving and turning. ``pymunk`` is 450 x ``space.segment_query_first`` with static shapes and
  the laser ShapeFilter plus the label lookup, without skew (pymunk sees one state of the world at a
  time); with skew pymunk needs the legs moved and reindexed before each beam (one scan: it is slow).
  ``--baseline REV|DIR`` also times the ``measure`` of another version (a git revision of this repository,
  or a directory holding its ``raycast.py`` and ``scanner.py``) on the same scenes, in ``--rounds`` timing
  runs interleaved with this version's (the order alternating), prints the median speed ratio of the
  paired rounds with its 95 % bootstrap interval (the steadier figure on a shared machine), and checks that
  both give bitwise-equal scans where the model did not change.
- ``world``: ``World.advance`` (physics, crowd, gait) and ``World.step`` (plus the scan and its ground
  truth) steps per second for the ``hall``, ``crossing`` and ``aisle`` presets at 10/50/200 pedestrians
  where the preset can place them; baselines: ``advance`` (the laser's share of a step) and real time.
  ``--baseline REV`` also times ``World.step`` of that git revision (exported with ``git archive`` into a
  temporary folder) against this version's, each in a child process of its own, in ``--rounds`` back-to-back
  rounds (the order alternating) over the same stretches of simulated time from the same preset, seed and
  crowd size, and prints the median change with its 95 % bootstrap interval over rounds (the scans differ
  by design where the sensor model changed: no equality check).
- ``env``: ``CrowdEnv.step`` steps per second (episodes reset as they end), directly, through
  ``gymnasium.make``, and as ``gymnasium.make_vec`` sync and async x2 (total env steps per second; the
  async CPU time includes the workers'); baseline: the direct single env.
- ``memory``: resident set size (``/proc/self/statm``) every 10,000 of 100,000 ``World.step`` calls and
  its growth after the first block (the baseline); when it grows more than 5 MB, the top allocation
  growth under ``tracemalloc`` over one more block.
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import importlib
import importlib.abc
import importlib.util
import math
import os
import re
import subprocess
import sys
import time
import types
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from detector.data.labels import NO_OBJECT, Part
from crowdsim.sensor.raycast import polygon_edges
from crowdsim.sensor.scanner import ScannerSpec
from crowdsim.sensor.measurement import SweepGeometry, measure, sweep_rays

ROOM_W, ROOM_H = 20.0, 12.0
GOAL_SCANS_PER_S = 2000.0     # the goal: 50 persons, skew + echoes + reflectivity + labels, one core

# pymunk categories as in STACK.md
WALL_CAT, LEG_CAT, LASER_CAT = 0x1, 0x2, 0x10


# --- scenes --------------------------------------------------------------------------------------
def room_walls(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """30 wall segments: outer walls (4), 5 boxes (20 edges), 6 free-standing walls."""
    a, b = polygon_edges(np.array([[0, 0], [ROOM_W, 0], [ROOM_W, ROOM_H], [0, ROOM_H]], float))
    seg_a, seg_b = [a], [b]
    for _ in range(5):
        c = rng.uniform([2, 2], [ROOM_W - 2, ROOM_H - 2])
        w, h = rng.uniform(0.4, 1.5, 2)
        a, b = polygon_edges(c + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2)
        seg_a.append(a)
        seg_b.append(b)
    p = rng.uniform([1, 1], [ROOM_W - 1, ROOM_H - 1], (6, 2))
    ang = rng.uniform(0, 2 * math.pi, 6)
    q = p + rng.uniform(0.5, 3.0, 6)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    seg_a.append(p)
    seg_b.append(np.clip(q, 0.1, [ROOM_W - 0.1, ROOM_H - 0.1]))
    return np.concatenate(seg_a), np.concatenate(seg_b)


def room_scene(seed: int, persons: int, *, moving_scanner: bool = True) -> SweepGeometry:
    """A room with ``persons`` two-legged people at random places (legs 8-30 cm apart)."""
    rng = np.random.default_rng(seed)
    seg_a, seg_b = room_walls(rng)
    pose = np.array([ROOM_W / 2 + rng.uniform(-1, 1), ROOM_H / 2 + rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)])
    centers = rng.uniform([0.5, 0.5], [ROOM_W - 0.5, ROOM_H - 0.5], (persons, 2))
    # keep people off the scanner itself
    near = np.hypot(*(centers - pose[:2]).T) < 0.6
    centers[near] += 1.0
    heading = rng.uniform(-math.pi, math.pi, persons)
    side = np.stack([-np.sin(heading), np.cos(heading)], 1) * rng.uniform(0.04, 0.15, (persons, 1))
    legs = np.concatenate([centers + side, centers - side])           # left legs, then right legs
    speed = rng.uniform(0.0, 1.6, persons)
    walk = np.stack([np.cos(heading), np.sin(heading)], 1) * speed[:, None]
    swing = rng.random(persons) < 0.5                                  # one leg swings at ~2.3x body speed
    v_left = np.where(swing[:, None], 2.3 * walk, 0.0 * walk)
    v_right = np.where(swing[:, None], 0.0 * walk, 2.3 * walk)
    ids = np.arange(persons, dtype=np.int64)
    twist = (0.6, -0.3, 0.5) if moving_scanner else (0.0, 0.0, 0.0)
    return SweepGeometry(
        seg_a=seg_a, seg_b=seg_b, circ_center=legs, circ_velocity=np.concatenate([v_left, v_right]),
        circ_radius=rng.uniform(0.05, 0.07, 2 * persons), circ_object=np.concatenate([ids, ids]),
        circ_part=np.concatenate([np.full(persons, int(Part.LEFT_LEG)), np.full(persons, int(Part.RIGHT_LEG))]),
        scanner_pose=pose, scanner_twist=twist)


# --- the pymunk oracle ---------------------------------------------------------------------------
class PymunkLaser:
    """450 x ``segment_query_first`` on a pymunk space holding the walls (static) and the legs."""

    def __init__(self, geometry: SweepGeometry, kinematic_legs: bool = False):
        import pymunk

        self.pymunk = pymunk
        self.space = space = pymunk.Space()
        wall_filter = pymunk.ShapeFilter(categories=WALL_CAT)
        leg_filter = pymunk.ShapeFilter(categories=LEG_CAT, mask=LASER_CAT)
        self.laser_filter = pymunk.ShapeFilter(categories=LASER_CAT, mask=WALL_CAT | LEG_CAT)
        shapes = []
        for a, b in zip(geometry.seg_a.tolist(), geometry.seg_b.tolist()):
            s = pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0)
            s.filter = wall_filter
            shapes.append(s)
        self.bodies = []
        for c, r in zip(geometry.circ_center.tolist(), geometry.circ_radius.tolist()):
            if kinematic_legs:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = tuple(c)
                s = pymunk.Circle(body, r)
                space.add(body)
                self.bodies.append(body)
            else:
                s = pymunk.Circle(space.static_body, r, tuple(c))
            s.filter = leg_filter
            shapes.append(s)
        space.add(*shapes)
        self.index = {s: i for i, s in enumerate(shapes)}
        self.geometry = geometry

    def scan(self, origins: np.ndarray, directions: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, hit) as ``crowdsim.sensor.raycast.cast_rays`` returns them (inf / -1 for no hit)."""
        B = origins.shape[0]
        t = np.full(B, np.inf)
        hit = np.full(B, -1, dtype=np.int64)
        q = self.space.segment_query_first
        index = self.index
        ends = origins + directions * max_range
        for j, (o, e) in enumerate(zip(origins.tolist(), ends.tolist())):
            info = q(tuple(o), tuple(e), 0.0, self.laser_filter)
            if info is not None:
                t[j] = info.alpha * max_range
                hit[j] = index[info.shape]
        return t, hit

    def scan_skewed(self, origins: np.ndarray, directions: np.ndarray, dt: np.ndarray,
                    max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """Per beam: move every leg to where it is at that beam's time, reindex, query (kinematic legs)."""
        if not self.bodies:
            raise ValueError("PymunkLaser.scan_skewed needs kinematic_legs=True")
        B = origins.shape[0]
        t = np.full(B, np.inf)
        hit = np.full(B, -1, dtype=np.int64)
        c0 = self.geometry.circ_center
        v = self.geometry.circ_velocity
        ends = origins + directions * max_range
        for j in range(B):
            pos = (c0 + v * dt[j]).tolist()
            for body, p in zip(self.bodies, pos):
                body.position = tuple(p)
                self.space.reindex_shapes_for_body(body)
            info = self.space.segment_query_first(tuple(origins[j].tolist()), tuple(ends[j].tolist()), 0.0,
                                                  self.laser_filter)
            if info is not None:
                t[j] = info.alpha * max_range
                hit[j] = self.index[info.shape]
        return t, hit


def pymunk_labels(geometry: SweepGeometry, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    S = geometry.num_segments
    obj = np.concatenate([np.full(S, NO_OBJECT), geometry.circ_object, [NO_OBJECT]])[hit]
    part = np.concatenate([np.full(S, int(Part.WALL)), geometry.circ_part, [int(Part.NOTHING)]]).astype(np.int8)[hit]
    return obj, part


# --- timing helpers ------------------------------------------------------------------------------
def _calibrate(fn: Callable[[], object], min_time: float) -> int:
    """Calls per timing run so that one run lasts about ``min_time`` s."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        el = time.perf_counter() - t0
        if el >= min_time / 4 or n >= 1 << 20:
            break
        n *= 2
    return max(1, int(n * (min_time / max(el, 1e-9))))


def per_call(fn: Callable[[], object], min_time: float = 0.3, repeats: int = 5) -> tuple[float, float]:
    """Seconds per call, best of ``repeats`` runs of at least ``min_time`` s each: (wall clock, CPU time).

    On a shared machine the CPU time (``time.process_time``) is the steadier figure: it leaves out the
    time this process waited for a core (both still include cache contention).
    """
    return per_call_many([fn], min_time, repeats)[0]


def per_call_many(fns: Sequence[Callable[[], object]], min_time: float = 0.3,
                  repeats: int = 5, rounds: list | None = None) -> list[tuple[float, float]]:
    """:func:`per_call` of several functions with their timing runs interleaved, so that a change in the
    machine's load during the measurement affects them alike (for ratios between them); the order of the
    functions alternates from one repeat to the next. ``rounds``: a list that gets, per repeat, the CPU
    seconds per call of every function (for paired ratios, :func:`paired_ratio`)."""
    ns = [_calibrate(fn, min_time) for fn in fns]
    best = [[math.inf, math.inf] for _ in fns]
    for r in range(repeats):
        cpu = [0.0] * len(fns)
        order = range(len(fns)) if r % 2 == 0 else reversed(range(len(fns)))
        for k in order:
            fn, n = fns[k], ns[k]
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                fn()
            cpu[k] = (time.process_time() - c0) / n
            best[k][0] = min(best[k][0], (time.perf_counter() - t0) / n)
            best[k][1] = min(best[k][1], cpu[k])
        if rounds is not None:
            rounds.append(cpu)
    return [(w, c) for w, c in best]


def _row(persons: int, method: str, variant: str, wall: float, cpu: float) -> dict:
    return {"section": "laser", "persons": persons, "method": method, "variant": variant,
            "ms/scan": wall * 1e3, "scans/s": 1.0 / wall, "cpu ms/scan": cpu * 1e3, "cpu scans/s": 1.0 / cpu}


# --- a baseline version of the scanner -----------------------------------------------------------
_BASELINE_MODULES = ("raycast", "echoes", "materials", "ground_truth", "measurement", "scanner")
# where a version keeps them, newest layout first: the concept subpackage, then the flat package of the versions
# from before the regrouping
_BASELINE_LAYOUTS = ("crowdsim/sensor", "crowdsim")
# what a baseline hands back; a version with a measurement module defines them there (its scanner module
# re-exported them until the regrouping; after it, it does not)
_MEASUREMENT_NAMES = ("measure", "Scan", "SweepGeometry", "sweep_rays", "sweep_offsets")
# modules outside the laser's that a baseline imports from the current tree, where they have moved since
_MOVED_MODULES = {"detector.drow": "detector.data.drow"}


class _SourceModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports private modules from source text (so that a baseline's circular imports work as usual)."""

    def __init__(self, sources: dict[str, tuple[str, str]]) -> None:
        self.sources = sources                        # module name -> (file label, source)

    def find_spec(self, fullname, path, target=None):  # noqa: D102
        return importlib.util.spec_from_loader(fullname, self) if fullname in self.sources else None

    def create_module(self, spec):                    # noqa: D102
        return None

    def exec_module(self, module) -> None:            # noqa: D102
        label, src = self.sources[module.__name__]
        exec(compile(src, label, "exec"), module.__dict__)


def _git_show(ref: str, path: str) -> subprocess.CompletedProcess:
    root = Path(__file__).resolve().parents[1]
    try:
        return subprocess.run(["git", "-C", str(root), "show", f"{ref}:{path}"], capture_output=True, text=True)
    except OSError as e:                             # no git
        return subprocess.CompletedProcess([], 1, "", str(e))


def _baseline_sources(ref: str | os.PathLike) -> dict[str, str]:
    """The laser modules' sources of ``ref`` (see :func:`load_baseline`), by module name, all from one layout
    (the first that has ``raycast.py``: a version never mixes the two)."""
    path = Path(ref)
    srcs: dict[str, str] = {}
    if path.is_dir():
        # the files themselves, or a checkout of either layout
        where = next((d for d in (path, *(path / p for p in _BASELINE_LAYOUTS)) if (d / "raycast.py").is_file()), path)
        for name in _BASELINE_MODULES:
            f = where / f"{name}.py"
            if f.is_file():
                srcs[name] = f.read_text()
        for name in ("raycast", "scanner"):
            if name not in srcs:
                raise ValueError(f"--baseline {ref}: no {name}.py in that directory")
        return srcs
    errors = []
    for layout in _BASELINE_LAYOUTS:
        res = _git_show(str(ref), f"{layout}/raycast.py")
        if res.returncode == 0:
            break
        errors.append(res.stderr.strip())
    else:
        wanted = " or ".join(f"{p}/raycast.py" for p in _BASELINE_LAYOUTS)
        raise ValueError(f"--baseline {ref}: neither a directory nor a git revision with {wanted}: "
                         f"{'; '.join(dict.fromkeys(errors))}")
    srcs["raycast"] = res.stdout
    for name in _BASELINE_MODULES:
        if name != "raycast":
            res = _git_show(str(ref), f"{layout}/{name}.py")
            if res.returncode == 0:
                srcs[name] = res.stdout
            elif name == "scanner":
                raise ValueError(f"--baseline {ref}: no {layout}/scanner.py at that revision: {res.stderr.strip()}")
    return srcs


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:                              # its parent package is gone too
        return False


def _rewrite_imports(src: str, private: dict[str, str]) -> str:
    """``src`` with its imports of the laser modules (both layouts: ``crowdsim.sensor.NAME`` and
    ``crowdsim.NAME``) pointing at the private modules ``private`` (name -> module), and at the current
    ``crowdsim.sensor.NAME`` for those the version lacks. Every statement stays on its line, so that a
    baseline's tracebacks name its own line numbers."""
    pkg = r"crowdsim(?:\.sensor)?"
    # the laser modules the version lacks are the current ones, wherever it imported them from
    target = {**{n: f"crowdsim.sensor.{n}" for n in _BASELINE_MODULES}, **private}
    for n, m in target.items():
        src = re.sub(rf"\bfrom {pkg}\.{n} import\b", f"from {m} import", src)
        src = re.sub(rf"^([ \t]*)import {pkg}\.{n} as (\w+)", rf"\1import {m} as \2", src, flags=re.M)
    for was, now in _MOVED_MODULES.items():
        if not _importable(was):
            src = re.sub(rf"\bfrom {re.escape(was)} import\b", f"from {now} import", src)

    def names(match: re.Match) -> str:
        # ``from crowdsim(.sensor) import a, b as c``: the laser modules among the names become imports of the
        # private (or current) ones, the others stay as they were
        kept, repl = [], []
        for item in match["names"].split(","):
            words = item.split()
            alias = words[2] if len(words) == 3 and words[1] == "as" else words[0]
            if words[0] in target and len(words) in (1, 3):
                repl.append(f"import {target[words[0]]} as {alias}")
            else:
                kept.append(item.strip())
        if not repl:
            return match[0]
        if kept:
            repl.insert(0, f"from {match['pkg']} import {', '.join(kept)}")
        return match["indent"] + "; ".join(repl) + match["tail"]

    return re.sub(rf"^(?P<indent>[ \t]*)from (?P<pkg>{pkg}) import (?P<names>\w+(?: as \w+)?(?:, *\w+(?: as \w+)?)*)"
                  r"(?P<tail>[ \t]*(?:#.*)?)$", names, src, flags=re.M)


def load_baseline(ref: str | os.PathLike) -> types.ModuleType:
    """The ``crowdsim.sensor.scanner`` module of another version, with its own laser modules, and with that
    version's ``measure``, ``Scan``, ``SweepGeometry``, ``sweep_rays`` (and ``sweep_offsets``): from its
    ``measurement`` module where it has one (the scanner module no longer re-exports them), else its scanner's.

    ``ref``: a directory holding ``raycast.py`` and ``scanner.py`` (and, for versions that have them,
    ``echoes.py``, ``materials.py``, ``ground_truth.py``, ``measurement.py``), or a checkout holding them in
    ``crowdsim/sensor/`` or (before the regrouping into subpackages) ``crowdsim/``; or a git revision of this
    repository, read the same way with ``git show`` (which changes nothing). The files are loaded as private
    modules that import one another (their classes are distinct from the current ones: convert specs and
    geometries with :func:`to_baseline`); a module the version lacks is the current one.
    """
    srcs = _baseline_sources(ref)
    tag = "_perf_baseline_" + re.sub(r"\W", "_", str(ref))
    private = {n: f"{tag}_{n}" for n in srcs}
    finder = _SourceModules({private[n]: (f"<baseline {ref}>/{n}.py", _rewrite_imports(s, private))
                             for n, s in srcs.items()})
    sys.meta_path.insert(0, finder)
    try:
        sc = importlib.import_module(private["scanner"])
        meas = importlib.import_module(private["measurement"]) if "measurement" in private else None
    finally:
        sys.meta_path.remove(finder)
    if meas is not None:
        for name in _MEASUREMENT_NAMES:
            if hasattr(meas, name):
                setattr(sc, name, getattr(meas, name))
    sc.baseline_ref = str(ref)
    return sc


def _baseline_changes(base: types.ModuleType, time_skew: bool, echoes: bool) -> dict:
    """Spec changes of the baseline for a variant: its mixed pixels stand for the echo model in a version
    from before it (crowdsim 0.1)."""
    known = {f.name for f in dataclasses.fields(base.ScannerSpec)}
    out: dict = {} if time_skew else {"time_skew": False}
    if not echoes:
        out.update({"mixed_pixels": False} if "mixed_pixels" in known
                   else {"echoes": False, "reflectivity_limit": False})
    return out


def to_baseline(base: types.ModuleType, spec_changes: dict, geometry: SweepGeometry) -> tuple:
    """The baseline's default spec with ``spec_changes``, and ``geometry`` as the baseline's own class (the
    fields it knows: an older version has no reflectivities or glass)."""
    known = {f.name for f in dataclasses.fields(base.SweepGeometry)}
    g = base.SweepGeometry(**{f.name: getattr(geometry, f.name) for f in dataclasses.fields(geometry)
                              if f.name in known})
    return dataclasses.replace(base.ScannerSpec(), **spec_changes), g


def _same_scan(a, b) -> bool:
    """Bitwise equality of two scans (also the sign of zeros)."""
    for f in ("ranges", "exact_ranges", "beam_object", "beam_part"):   # (an older Scan has no beam_return)
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
            return False
    return a.time == b.time


# --- sections ------------------------------------------------------------------------------------
# Each returns (rows, notes): rows are dicts of one table, notes the ratio lines printed under it.

def bench_laser(quick: bool = False, persons_list: Iterable[int] = (10, 50, 200), *,
                baseline: str | types.ModuleType | None = None, n_scenes: int | None = None,
                min_time: float | None = None, repeats: int | None = None,
                pymunk_skew: bool = True, rounds: int | None = None) -> tuple[list[dict], list[str]]:
    """Scans/s of ``measure`` and of the pymunk oracle (the baseline) against the number of pedestrians.
    With ``baseline``, at least ``rounds`` interleaved timing runs per variant (default 15, --quick 5) and
    the median speed ratio per round with its 95 % bootstrap interval."""
    rows: list[dict] = []
    notes: list[str] = []
    n_scenes = n_scenes or (3 if quick else 8)
    min_time = (0.1 if quick else 0.3) if min_time is None else min_time
    repeats = (3 if quick else 5) if repeats is None else repeats
    base = load_baseline(baseline) if isinstance(baseline, (str, os.PathLike)) else baseline
    base_rounds = (5 if quick else 15) if rounds is None else rounds
    drow = ScannerSpec()
    plain = dict(echoes=False, reflectivity_limit=False)
    # (label, this version's spec, the baseline's spec as changes to its default, whether scans must agree):
    # the echo model and the reflectivity limit replaced the mixed pixels, so those variants are timed against
    # the baseline's mixed pixels without an equality check; without them both give the same scans
    variants = [("skew+echoes+refl.", drow, (True, True), False),
                ("skew, no echoes", drow.replace(**plain), (True, False), True),
                ("no skew+echoes+refl.", drow.replace(time_skew=False), (False, True), False),
                ("no skew, no echoes", drow.replace(time_skew=False, **plain), (False, False), True)]
    if base is not None and "mixed_pixels" not in {f.name for f in dataclasses.fields(base.ScannerSpec)}:
        variants = [(lab, sp, ch, True) for lab, sp, ch, _ in variants]   # the same model: scans must agree
    for persons in persons_list:
        scenes = [room_scene(100 + i, persons) for i in range(n_scenes)]
        for label, spec, base_changes, comparable in variants:
            rng = np.random.default_rng(0)
            it = iter(range(1 << 62))
            fns = [lambda: measure(spec, scenes[next(it) % n_scenes], 0.0, rng)]  # noqa: E731
            if base is not None:
                pairs = [to_baseline(base, _baseline_changes(base, *base_changes), g) for g in scenes]
                b_rng = np.random.default_rng(0)
                b_it = iter(range(1 << 62))

                def old(pairs=pairs, b_rng=b_rng, b_it=b_it):
                    bs, bg = pairs[next(b_it) % n_scenes]
                    return base.measure(bs, bg, 0.0, b_rng)

                fns.append(old)
                if comparable:
                    same = all(_same_scan(measure(spec, g, 0.5, np.random.default_rng(k)),
                                          base.measure(bs, bg, 0.5, np.random.default_rng(k)))
                               for k, (g, (bs, bg)) in enumerate(zip(scenes, pairs)))
                    notes.append(f"{persons:4d} persons, {label}: scans bitwise equal to the baseline's "
                                 f"({n_scenes} scenes): {'yes' if same else 'NO'}")
            per_round: list = []
            times = per_call_many(fns, min_time, repeats if base is None else max(repeats, base_rounds),
                                  rounds=per_round)
            rows.append(_row(persons, "numpy measure", label, *times[0]))
            if base is not None:
                rows.append(_row(persons, f"baseline {base.baseline_ref}", label, *times[1]))
                # speed ratio per round (the baseline's time over ours), paired: the steadier figure
                med, lo, hi = paired_ratio([r[1] for r in per_round], [r[0] for r in per_round])
                rows[-2].update({"vs baseline": med, "vs baseline lo": lo, "vs baseline hi": hi})
        # pymunk oracle, no skew (static shapes), with labels
        lasers = [PymunkLaser(g) for g in scenes[: max(1, min(2, n_scenes), n_scenes // 4)]]
        spec = drow.replace(time_skew=False)
        rays = [sweep_rays(spec, g)[:2] for g in scenes[: len(lasers)]]
        it = iter(range(1 << 62))

        def oracle() -> None:
            k = next(it) % len(lasers)
            _, hit = lasers[k].scan(rays[k][0], rays[k][1], spec.max_range)
            pymunk_labels(lasers[k].geometry, hit)

        rows.append(_row(persons, "pymunk oracle", "no skew", *per_call(oracle, min_time, repeats=min(3, repeats))))
        if pymunk_skew:   # legs moved and reindexed per beam (one scan is enough to see the cost)
            g = scenes[0]
            kin = PymunkLaser(g, kinematic_legs=True)
            o, d, dt, _ = sweep_rays(drow, g)
            t0, c0 = time.perf_counter(), time.process_time()
            kin.scan_skewed(o, d, dt, drow.max_range)
            rows.append(_row(persons, "pymunk oracle", "skew (per-beam)", time.perf_counter() - t0,
                             time.process_time() - c0))
    notes[:0] = _laser_ratios(rows)
    return rows, notes


def _laser_ratios(rows: list[dict]) -> list[str]:
    out = []
    pick = {(r["persons"], r["method"], r["variant"]): r for r in rows}
    for r in rows:
        if r["method"] != "numpy measure":
            continue
        p, v = r["persons"], r["variant"]
        o = pick.get((p, "pymunk oracle", "no skew"))
        if o is not None and v == "skew+echoes+refl.":
            out.append(f"{p:4d} persons: numpy {v} runs {o['cpu ms/scan'] / r['cpu ms/scan']:.2f}x as many scans/s "
                       f"(CPU time) as the pymunk oracle without skew")
        for (p2, m, v2), b in pick.items():
            if p2 == p and v2 == v and m.startswith("baseline"):
                out.append(f"{p:4d} persons, {v}: {b['cpu ms/scan'] / r['cpu ms/scan']:.2f}x the scans/s of the "
                           f"{m} (CPU time, best runs; wall {b['ms/scan'] / r['ms/scan']:.2f}x); per round "
                           f"{r['vs baseline']:.3f}x [{r['vs baseline lo']:.3f}, {r['vs baseline hi']:.3f}] "
                           f"(median of paired rounds, 95 % bootstrap interval)")
    goal = pick.get((50, "numpy measure", "skew+echoes+refl."))
    if goal is not None:
        ok = goal["cpu scans/s"] >= GOAL_SCANS_PER_S
        out.append(f"goal >= {GOAL_SCANS_PER_S:.0f} scans/s (CPU) at 50 persons, skew + echoes + reflectivity + labels: "
                   f"{goal['cpu scans/s']:.0f} -> {'met' if ok else 'NOT met'}")
    return out


# --- a baseline version of the whole simulator, in a child process -----------------------------------
_WORLD_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import importlib.util
import crowdsim
if importlib.util.find_spec("crowdsim.sim") is not None:      # the concept subpackages
    from crowdsim.scenes.presets import make_scenario
    from crowdsim.sim.world import World
else:                                                          # a version from before the regrouping
    from crowdsim.scenario import make_scenario
    from crowdsim.world import World
print(json.dumps({"file": crowdsim.__file__}), flush=True)
worlds = {}
for line in sys.stdin:
    name, n, seed, calls = line.split()
    key = (name, int(n), int(seed))
    if key not in worlds:
        worlds[key] = World(make_scenario(name, seed=int(seed), num_pedestrians=int(n)), seed=int(seed))
        for _ in range(3):
            worlds[key].step()
    w = worlds[key]
    c0 = time.process_time()
    for _ in range(int(calls)):
        w.step()
    print(json.dumps({"cpu": (time.process_time() - c0) / int(calls)}), flush=True)
"""


class WorldChild:
    """``World.step`` of one version of crowdsim (a source folder), timed on request in a child process.

    Each (preset, crowd size, seed) gets one world in the child, built on first use and stepped 3 times; every
    request then times the next ``calls`` steps. Two children asked the same sequence of requests time the same
    stretches of simulated time, from the same start: the comparison of two versions is symmetric (same
    interpreter start-up, same process layout, same simulation state at every round)."""

    def __init__(self, src_dir: str | os.PathLike, label: str, cleanup: bool = False) -> None:
        import json

        self.dir = str(src_dir)
        self.ref = label
        self._cleanup = cleanup
        self._json = json
        self.proc = subprocess.Popen([sys.executable, "-c", _WORLD_CHILD, self.dir], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=self.dir)
        first = self._json.loads(self.proc.stdout.readline())
        if not first["file"].startswith(self.dir):
            raise RuntimeError(f"the {label} child imported crowdsim from {first['file']}, not from {self.dir}")

    @classmethod
    def from_git(cls, ref: str) -> "WorldChild":
        """A child running git revision ``ref`` of this repository (exported with ``git archive``)."""
        import io
        import tarfile
        import tempfile

        root = Path(__file__).resolve().parents[1]
        res = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", ref], capture_output=True)
        if res.returncode != 0:
            raise ValueError(f"--baseline {ref}: not a git revision of this repository: "
                             f"{res.stderr.decode(errors='replace').strip()}")
        d = tempfile.mkdtemp(prefix="crowdsim-baseline-")
        with tarfile.open(fileobj=io.BytesIO(res.stdout)) as tar:
            tar.extractall(d, filter="data")
        return cls(d, ref, cleanup=True)

    def step_cpu(self, name: str, persons: int, seed: int, calls: int) -> float:
        """CPU seconds per ``World.step`` over the next ``calls`` steps of that world."""
        self.proc.stdin.write(f"{name} {persons} {seed} {calls}\n")
        self.proc.stdin.flush()
        return float(self._json.loads(self.proc.stdout.readline())["cpu"])

    def close(self) -> None:
        import shutil

        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        if self._cleanup:
            shutil.rmtree(self.dir, ignore_errors=True)


def paired_ratio(ours: Sequence[float], theirs: Sequence[float], seed: int = 0,
                 resamples: int = 2000) -> tuple[float, float, float]:
    """Median of the per-round ratios ``ours / theirs`` and a 95 % percentile-bootstrap interval of it
    (rounds resampled with replacement, fixed ``seed``): the change of one version against another from
    rounds timed back to back, so that a load change on a shared machine hits both alike."""
    r = np.asarray(ours, dtype=np.float64) / np.asarray(theirs, dtype=np.float64)
    rng = np.random.default_rng(seed)
    meds = np.median(r[rng.integers(0, r.size, (resamples, r.size))], axis=1)
    lo, hi = np.quantile(meds, [0.025, 0.975])
    return float(np.median(r)), float(lo), float(hi)


def bench_world(quick: bool = False, persons_list: Iterable[int] = (10, 50, 200), *,
                scenarios: Sequence[str] = ("hall", "crossing", "aisle"), min_time: float | None = None,
                repeats: int | None = None, seed: int = 0, baseline: str | None = None,
                rounds: int | None = None) -> tuple[list[dict], list[str]]:
    """``World.advance`` and ``World.step`` steps/s per preset and crowd size (presets that cannot place
    that many pedestrians are skipped, with a note); with ``baseline`` (a git revision) also that
    revision's ``World.step`` against this version's, each in a child process (:class:`WorldChild`), in
    ``rounds`` back-to-back rounds (the order alternating), with the median change and its 95 % interval."""
    base = mine = None
    try:
        if baseline:
            base = WorldChild.from_git(baseline)
            mine = WorldChild(Path(__file__).resolve().parents[1], "this version")
        rounds = (3 if quick else 9) if rounds is None else rounds
        return _bench_world(quick, persons_list, scenarios, min_time, repeats, seed, base, mine, rounds)
    finally:
        for child in (base, mine):
            if child is not None:
                child.close()


def _bench_world(quick, persons_list, scenarios, min_time, repeats, seed, base, mine, rounds):
    from crowdsim.scenes.presets import make_scenario
    from crowdsim.sim.world import World

    min_time = (0.1 if quick else 0.4) if min_time is None else min_time
    repeats = (2 if quick else 3) if repeats is None else repeats
    rows, notes = [], []
    World(make_scenario("empty", seed=seed, num_pedestrians=1), seed=seed)   # first-use costs (caches, imports)
    for name in scenarios:
        for n in persons_list:
            try:
                scn = make_scenario(name, seed=seed, num_pedestrians=n)
            except ValueError as e:
                notes.append(f"{name} with {n} pedestrians: skipped, the preset cannot place them ({e})")
                continue
            t0, c0 = time.perf_counter(), time.process_time()
            w = World(scn, seed=seed)
            build_wall, build_cpu = time.perf_counter() - t0, time.process_time() - c0
            for _ in range(3):
                w.step()
            (aw, ac), (sw, scpu) = per_call_many([w.advance, w.step], min_time, repeats)
            period = w.scanner.scan_period
            row = {"section": "world", "scenario": name, "persons": n,
                   "advance steps/s": 1 / aw, "step steps/s": 1 / sw,
                   "cpu advance ms": ac * 1e3, "cpu step ms": scpu * 1e3,
                   "cpu steps/s": 1 / scpu, "laser share": 1 - ac / scpu,
                   "x real time": period / scpu, "build ms": build_wall * 1e3,
                   "cpu build ms": build_cpu * 1e3}
            if base is not None:
                calls = _calibrate(w.step, min_time)
                ours, theirs = [], []
                for k in range(rounds):                  # back to back, the order alternating
                    pair = (mine, base) if k % 2 == 0 else (base, mine)
                    got = {id(c): c.step_cpu(name, n, seed, calls) for c in pair}
                    ours.append(got[id(mine)])
                    theirs.append(got[id(base)])
                med, lo, hi = paired_ratio(ours, theirs, seed=seed)
                row.update({"cpu step ms (child)": float(np.median(ours)) * 1e3,
                            "baseline cpu step ms": float(np.median(theirs)) * 1e3,
                            "change %": 100 * (med - 1), "change lo %": 100 * (lo - 1),
                            "change hi %": 100 * (hi - 1)})
                notes.append(f"{name:9s} {n:4d} pedestrians: World.step {np.median(ours) * 1e3:.3f} ms vs "
                             f"{np.median(theirs) * 1e3:.3f} ms at {base.ref} (CPU, {rounds} rounds of {calls} "
                             f"steps, same simulated stretch): {100 * (med - 1):+.1f} % "
                             f"[{100 * (lo - 1):+.1f}, {100 * (hi - 1):+.1f}]")
            rows.append(row)
    if base is not None:
        worst = max((r for r in rows if "change %" in r), key=lambda r: r["change %"], default=None)
        if worst is not None:
            notes.append(f"slowest against {base.ref}: {worst['scenario']} {worst['persons']} pedestrians, "
                         f"{worst['change %']:+.1f} % [{worst['change lo %']:+.1f}, {worst['change hi %']:+.1f}] "
                         f"(median change of World.step per round, 95 % bootstrap interval over rounds)")
    for r in rows:
        ratio = 1 / (1 - r["laser share"])
        notes.append(f"{r['scenario']:9s} {r['persons']:4d} pedestrians: a step costs {ratio:.2f}x "
                     f"an advance (scan + ground truth {100 * r['laser share']:.0f}% of it); "
                     f"{r['x real time']:.1f}x real time (CPU)")
    return rows, notes


def _proc_cpu(pids: Iterable[int]) -> float:
    """User + system CPU seconds of other processes so far (``/proc/<pid>/stat``; 0 for a gone one)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])      # utime, stime (fields 14 and 15)
    return total / tick


def bench_env(quick: bool = False, persons_list: Iterable[int] = (), *, scenario: str = "hall",
              persons: int = 25, steps: int | None = None, num_envs: int = 2,
              modes: Sequence[str] = ("direct", "make", "sync", "async"),
              seed: int = 0) -> tuple[list[dict], list[str]]:
    """Env steps/s, episodes reset as they end (``persons_list`` is ignored: one crowd size).

    ``modes``: ``direct`` (``CrowdEnv`` itself, the baseline), ``make`` (``gymnasium.make``: the wrappers),
    ``sync`` / ``async`` (``gymnasium.make_vec`` with ``num_envs`` envs; async forks workers, so a script
    using it needs an ``if __name__ == "__main__":`` guard under the spawn start method).
    """
    import gymnasium as gym

    from crowdsim.env import CrowdEnv     # (its package's import registers crowdsim/Crowd-v0)

    steps = (200 if quick else 1500) if steps is None else steps
    rows, notes = [], []
    rng = np.random.default_rng(seed)
    period = ScannerSpec().scan_period
    for mode in modes:
        if mode in ("direct", "make"):
            env = CrowdEnv(scenario=scenario, num_pedestrians=persons) if mode == "direct" else \
                gym.make("crowdsim/Crowd-v0", scenario=scenario, num_pedestrians=persons)
            env.reset(seed=seed)
            actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
            resets = 0
            t0, c0 = time.perf_counter(), time.process_time()
            for a in actions:
                _, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset()
                    resets += 1
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            env.close()
            n_envs, total = 1, steps
        elif mode in ("sync", "async"):
            vec = gym.make_vec("crowdsim/Crowd-v0", num_envs=num_envs, vectorization_mode=mode,
                               scenario=scenario, num_pedestrians=persons)
            vec.reset(seed=seed)
            iters = max(1, steps // num_envs)
            actions = rng.uniform(-1, 1, (iters, num_envs, 2)).astype(np.float32)
            pids = [p.pid for p in getattr(vec, "processes", [])]
            resets = 0
            t0, c0, k0 = time.perf_counter(), time.process_time(), _proc_cpu(pids)
            for a in actions:
                _, _, term, trunc, _ = vec.step(a)
                resets += int(np.count_nonzero(term | trunc))     # (autoreset: on the next step)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0 + _proc_cpu(pids) - k0
            vec.close()
            n_envs, total = num_envs, iters * num_envs
        else:
            raise ValueError(f"bench_env: unknown mode {mode!r}: use direct, make, sync or async")
        label = {"direct": "CrowdEnv", "make": "gymnasium.make"}.get(mode, f"make_vec {mode} x{num_envs}")
        rows.append({"section": "env", "mode": label, "envs": n_envs, "env steps": total, "resets": resets,
                     "steps/s": total / wall, "cpu ms/step": cpu / total * 1e3,
                     "x real time": total / wall * period})
    base = rows[0] if rows and rows[0]["mode"] == "CrowdEnv" else None
    if base is not None:
        for r in rows[1:]:
            notes.append(f"{r['mode']:20s} {r['steps/s'] / base['steps/s']:.2f}x the env steps/s (wall) of one "
                         f"CrowdEnv; CPU per step {r['cpu ms/step'] / base['cpu ms/step']:.2f}x")
    notes.append(f"({scenario}, {persons} pedestrians, random actions; {os.cpu_count()} cores, load average "
                 f"{os.getloadavg()[0]:.2f})")
    return rows, notes


def rss_mb() -> float:
    """Resident set size of this process in MiB, from ``/proc/self/statm`` (no psutil)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def bench_memory(quick: bool = False, persons_list: Iterable[int] = (), *, steps: int | None = None,
                 every: int | None = None, scenario: str = "hall", persons: int = 10, seed: int = 0,
                 threshold_mb: float = 5.0, top: int = 10, trace_steps: int = 2000) -> tuple[list[dict], list[str]]:
    """RSS every ``every`` of ``steps`` ``World.step`` calls (``persons_list`` is ignored). The baseline is
    the first sample (after one block, which holds the warm-up allocations); when the RSS grows by more
    than ``threshold_mb`` after it, ``min(every, trace_steps)`` more steps run under ``tracemalloc`` and its
    top growth is listed."""
    from crowdsim.env import make_world

    steps = (10_000 if quick else 100_000) if steps is None else steps
    every = max(1, steps // 10) if every is None else every
    w = make_world(scenario, seed=seed, num_pedestrians=persons)
    gc.collect()
    rows, notes = [], []
    start = rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(1, steps + 1):
        w.step()
        if i % every == 0 or i == steps:
            t1, c1 = time.perf_counter(), time.process_time()
            rss = rss_mb()
            rows.append({"section": "memory", "steps": i, "rss MB": rss, "growth MB": rss - start,
                         "steps/s": (i - (rows[-1]["steps"] if rows else 0)) / (t1 - t0),
                         "cpu steps/s": (i - (rows[-1]["steps"] if rows else 0)) / max(c1 - c0, 1e-9)})
            t0, c0 = t1, c1
    first, last = rows[0], rows[-1]
    growth = last["rss MB"] - first["rss MB"]
    for r in rows:
        r["since first MB"] = r["rss MB"] - first["rss MB"]
    per = growth / max(1, last["steps"] - first["steps"]) * 10_000
    notes.append(f"RSS {start:.1f} MB before the run, {first['rss MB']:.1f} MB after {first['steps']} steps "
                 f"(baseline), {last['rss MB']:.1f} MB after {last['steps']}: growth {growth:+.2f} MB "
                 f"({per:+.3f} MB per 10,000 steps) -> {'flat' if growth <= threshold_mb else 'GROWING'} "
                 f"(threshold {threshold_mb} MB)")
    if growth > threshold_mb:
        import tracemalloc

        n_trace = min(every, trace_steps)               # tracemalloc slows the steps down several times
        tracemalloc.start(10)
        snap0 = tracemalloc.take_snapshot()
        for _ in range(n_trace):
            w.step()
        snap1 = tracemalloc.take_snapshot()
        tracemalloc.stop()
        stats = snap1.compare_to(snap0, "lineno")
        notes.append(f"tracemalloc, top {top} growth over {n_trace} more steps:")
        for s in stats[:top]:
            notes.append(f"  {s.size_diff / 1024:+10.1f} KiB {s.count_diff:+8d} blocks  {s.traceback[0]}")
    return rows, notes


SECTIONS: dict[str, Callable[..., tuple[list[dict], list[str]]]] = {
    "laser": bench_laser, "world": bench_world, "env": bench_env, "memory": bench_memory}
ALIASES = {"scanner": "laser"}


def print_table(rows: list[dict]) -> None:
    if not rows:
        return
    cols = list(dict.fromkeys(k for r in rows for k in r))
    fmt = lambda v: (f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}") if isinstance(v, float) else str(v)  # noqa: E731
    cells = [[fmt(r.get(c, "")) for c in cols] for r in rows]
    width = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, width)))
    for x in cells:
        print("  ".join(v.ljust(w) for v, w in zip(x, width)))


def _sections(text: Sequence[str]) -> list[str]:
    names = [ALIASES.get(s, s) for part in text for s in part.split(",") if s]
    bad = [s for s in names if s not in SECTIONS]
    if bad:
        raise SystemExit(f"perf_sim: unknown section(s) {bad}; sections: {', '.join(SECTIONS)}")
    return names


def main(argv: list[str] | None = None) -> dict[str, tuple[list[dict], list[str]]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer scenes, shorter timing runs, 10,000 memory steps")
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS),
                    help=f"comma- or space-separated subset of: {', '.join(SECTIONS)}")
    ap.add_argument("--persons", nargs="*", type=int, default=[10, 50, 200], help="crowd sizes (laser, world)")
    ap.add_argument("--baseline", default=None, help="laser: also time this version's measure (git revision or "
                                                     "directory with raycast.py and scanner.py); world: also "
                                                     "time this git revision's World.step")
    ap.add_argument("--rounds", type=int, default=None,
                    help="with --baseline: paired timing rounds per laser variant (default 15, --quick 5) and per world "
                         "preset and size (default 9, --quick 3)")
    ap.add_argument("--memory-steps", type=int, default=None, help="World.step calls of the memory section")
    ap.add_argument("--env-steps", type=int, default=None, help="env steps per mode of the env section")
    args = ap.parse_args(argv)
    threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    print(f"# perf_sim: numpy {np.__version__}, threads env {threads}, cpu count {os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.2f}")
    if threads["OMP_NUM_THREADS"] != "1":
        print("# note: run with OMP_NUM_THREADS=1 for single-core figures")
    # a baseline directory holds the laser's modules only: the world section needs a git revision
    world_base = None if args.baseline is None or Path(args.baseline).is_dir() else args.baseline
    if args.baseline is not None and world_base is None and "world" in _sections(args.sections):
        print(f"# note: --baseline {args.baseline} is a directory: the world section runs without a baseline")
    extra = {"laser": {"baseline": args.baseline, "rounds": args.rounds}, "world": {"baseline": world_base, "rounds": args.rounds},
             "memory": {"steps": args.memory_steps},
             "env": {"steps": args.env_steps}}
    out = {}
    for name in _sections(args.sections):
        t0 = time.perf_counter()
        rows, notes = SECTIONS[name](quick=args.quick, persons_list=args.persons, **extra.get(name, {}))
        print(f"\n## {name}  ({time.perf_counter() - t0:.0f} s)")
        print_table(rows)
        for line in notes:
            print(f"# {line}")
        sys.stdout.flush()
        out[name] = (rows, notes)
    print(f"\n# load average after: {os.getloadavg()[0]:.2f}")
    return out


if __name__ == "__main__":
    main()
