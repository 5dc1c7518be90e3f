"""``crowdsim-generate``: synthetic DROW-format data sets with exact per-beam labels, at scale.

Example (the defaults give a data set shaped like DROW's: the DROW scanner, an aisle/hall/corridor mix,
a mostly moving robot, DROW's sparse annotation)::

    crowdsim-generate data/sim --recordings 20 --scans 1000 --workers 2

writes::

    data/sim/{train,val,test}/<name>.bag.{csv,wp,wa,wc,odom2}   DROW files (detector.data.drow writes them)
    data/sim/{train,val,test}/<name>.bag.labels.npz             per-beam labels (sidecar, see below)
    data/sim/{train,val,test}/<name>.bag.mcap                   with --mcap: a ROS 2 bag (crowdsim.io.ros2)
    data/sim/manifest.json                                      configuration, seeds, version, counts
    data/sim/run_log.json                                       run details: workers, backend, host, timings

Determinism: recording ``i`` is simulated from ``np.random.SeedSequence(seed, spawn_key=(i,))`` alone
(its scenario seed, world seed, robot mode and randomised parameters are drawn from it in a fixed order),
so every data file and ``manifest.json`` are byte-identical whatever ``--workers`` or ``--backend``; only
``run_log.json`` differs between runs.

Resuming: a recording is complete once its ``.csv`` exists (detector.data.drow writes it last, every file
atomically). Re-running the same command skips complete recordings and simulates the rest; the result
is byte-identical to an uninterrupted run. A different configuration in the same folder is refused, and so is
a folder holding files of anything but this command's own run (the real DROW data, your own files: no
``manifest.json`` or plan file of it), whose recordings would mix with the new ones. A fresh run that fails
or is interrupted before any recording is complete leaves nothing behind (not even the folders it made), so
the corrected command starts afresh. Sizes (``--recordings``, ``--scans``, scans x beams of the scanner per
recording, the scanner file's fields) are bounded before anything is written, each message giving the bound.

Annotation (SPEC section 5): ``--annotate drow`` (default) annotates DROW's sparse scheme, every 5th scan
of every 4th batch of 100 scans (5% of scans); ``--annotate all`` every scan. On an annotated scan every
agent inside the field of view and within ``--annotate-range`` (15 m) is written to the file of its class
(``.wp`` persons, ``.wa`` walking aids, ``.wc`` wheelchairs) as ``[r, phi]`` of its centre in the laser
frame at the scan's reference time; ``--min-beams B`` leaves out agents (of every class) hit by fewer
than ``B`` beams.

The sidecar ``<name>.bag.labels.npz`` (S scans, N beams, M candidate agents)::

    seqs (S,) int64, times (S,) float64          as in the .csv
    beam_object (S, N) int64                     id of the agent each beam hit, -1 for walls / no return
    beam_part (S, N) int8                        detector.data.labels.Part of each beam
    beam_return (S, N) int8                      detector.data.labels.ReturnCause: returned, or why not
                                                 (nothing in range, too dark or far, glass, random dropout)
    num_agents () int64                          agents in the world (pedestrians, walker and wheelchair users)
    scenario_seed () int64                       the scenario seed the layout was built from
    robot_moving () bool                         whether the robot followed waypoints (else parked)
    scanner_pose (S, 3) float64                  true scanner pose (x, y, theta); the .odom2 holds odometry
                                                 (with crowdsim.sim.robot.OdometryNoise's default drift)
    annotated_seqs (A,) int64                    the annotated scans
    agent_seq (M,) int64                         for every agent in view on an annotated scan: its scan,
    agent_id (M,) int64, agent_class (M,) int8   id, AgentClass,
    agent_rphi (M, 2) float64, agent_beams (M,) int32   position and how many beams hit it,
    agent_written (M,) bool                      whether it passed --min-beams and is in the DROW file
    agent_xy (M, 2) float64                      its centre in the world frame (as scanner_pose)
    agent_velocity (M, 2) float64                its ground velocity in laser-frame axes, m/s
    agent_walking (M,) bool, agent_group (M,) int64   walking (else standing); its group, -1 alone
    agent_occluded (M,) float64                  share of the beams that would hit its legs that something
                                                 nearer blocked (crowdsim.sensor.occlusion), NaN if none would

so a user can apply their own visibility rule (e.g. ``agent_beams >= 3``) without re-simulating.

Bad options exit with status 2 and one line naming the problem; so does a write error (a full disk):
finished recordings are kept and the same command resumes.
"""
from __future__ import annotations

import argparse
import dataclasses
import errno
import io
import json
import math
import os
import platform
import socket
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from crowdsim.sim.gait import leg_radius_at
from detector.data.labels import DROW_SUFFIX, AgentClass
from crowdsim.sensor.occlusion import occluded_share
from crowdsim.sim.robot import OdometryNoise
from crowdsim.sensor.scanner import ScannerSpec, get_scanner
from detector.cli import UsageError
from detector.data.jsonio import write_json_atomic
from detector.data.drow import SPLITS
from detector.data.manifest import MANIFEST_FILE, PLAN_FILE, dataset_problems, recording_checksums, recording_files
from detector.data.sidecar import LABELS_SUFFIX, labels_bytes, read_labels

PROG = "crowdsim-generate"
MANIFEST_FORMAT = "crowdsim-generate/1"
MCAP_SUFFIX = "mcap"                     # with --mcap: <name>.bag.mcap, the recording as a ROS 2 bag
ANNOTATE_MODES = ("drow", "all")
ROBOT_MODES = ("parked", "moving", "mixed")
# DROW's sparse annotation (SPEC section 5): every 5th scan of a 100-scan batch, every 4th batch.
DROW_BATCH, DROW_BATCH_EVERY, DROW_SCAN_EVERY = 100, 4, 5
# sizes, checked before anything is written: a recording is simulated in memory (about 20 bytes a reading:
# the ranges and the per-beam labels), and its names are sim_<5 digits>_...
MAX_RECORDINGS = 99_999
MAX_SCANS = 1_000_000                     # per recording (DROW's longest: about 16,000)
MAX_READINGS = 100_000_000                # scans x beams per recording: about 2 GB while it is simulated


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------
Range = tuple[float, float]


def _check_range(owner: str, name: str, v: Any, lo: float, hi: float, unit: str = "") -> Range | None:
    if v is None:
        return None
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}: field {name!r} = {v!r}: must be a (min, max) pair of numbers or None") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{owner}: field {name!r} = {v!r}: must be finite")
    if a > b:
        raise ValueError(f"{owner}: field {name!r} = {v!r}: min {a:g} is greater than max {b:g}")
    if a < lo or b > hi:
        raise ValueError(f"{owner}: field {name!r} = {v!r}: must lie within [{lo:g}, {hi:g}]{unit}")
    return (a, b)


@dataclass(frozen=True)
class Randomisation:
    """Domain randomisation: each recording draws every parameter uniformly from its ``(min, max)`` range.

    ``None`` keeps the scenario's or scanner's own value; ``(v, v)`` fixes it. Map variation comes from the
    scenario seed, which every recording draws afresh.

    Fields:
        density: crowd size relative to the scenario preset (multiplies its number of pedestrians).
        speed: scale of the pedestrians' preferred walking speeds (the preset draws them from N(1.34, 0.26) m/s).
        leg_radius: shin radius at the scanner's height, m (10.5-12 cm bare shins, more with trousers).
        noise: scanner range noise sigma, m (``ScannerSpec.noise_sigma``; LMS1xx: about 12 mm).
        bias: systematic range error of the unit, m (``ScannerSpec.range_bias``; SICK: +-30 mm).
        dropout: probability that a beam returns nothing (``ScannerSpec.dropout_prob``).
    """

    density: Range | None = (0.6, 1.2)
    speed: Range | None = (0.85, 1.15)
    leg_radius: Range | None = (0.05, 0.062)
    noise: Range | None = (0.008, 0.016)
    bias: Range | None = (-0.03, 0.03)
    dropout: Range | None = (0.0, 0.005)

    # dropout: at most half the beams, since a larger share leaves scans that hold next to nothing (1 blanks
    # every reading)
    _BOUNDS = {"density": (0.0, 10.0, ""), "speed": (0.1, 3.0, ""), "leg_radius": (0.02, 0.2, " m"),
               "noise": (0.0, 0.5, " m"), "bias": (-0.5, 0.5, " m"), "dropout": (0.0, 0.5, "")}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi, unit = self._BOUNDS[f.name]
            object.__setattr__(self, f.name, _check_range("Randomisation", f.name, getattr(self, f.name), lo, hi, unit))

    def draw(self, rng: np.random.Generator) -> dict[str, float | None]:
        """One recording's parameters, drawn in field order (one uniform per field, even when fixed or None)."""
        out: dict[str, float | None] = {}
        for f in dataclasses.fields(self):
            u = float(rng.random())
            r = getattr(self, f.name)
            out[f.name] = None if r is None else float(r[0] + u * (r[1] - r[0]))
        return out

    def to_dict(self) -> dict[str, list[float] | None]:
        return {f.name: (None if getattr(self, f.name) is None else list(getattr(self, f.name)))
                for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines the data of ``crowdsim-generate`` (not how it is run: workers, backend).

    Fields:
        recordings: number of recordings.
        scans: scans per recording (0.08 s apart with the DROW scanner).
        scenarios: scenario presets or scenario ``.toml`` files, used round-robin within each split.
        split: fractions of recordings in train, val, test (rounded by largest remainder).
        annotate: ``"drow"`` (sparse: 5% of scans) or ``"all"``.
        scanner: a scanner preset name or a ``.toml``/``.json`` scanner file.
        robot: ``"moving"`` (the scenario's own controller: the hall, corridor and aisle presets patrol
            waypoints; a scenario whose robot is parked stays parked), ``"parked"`` or ``"mixed"`` (each
            recording moving with probability ``moving_fraction``). The manifest says what each recording did.
        moving_fraction: see ``robot``.
        seed: the data set's seed.
        min_beams: agents hit by fewer beams are not written to the DROW files.
        annotate_range: agents farther from the scanner are not annotated (DROW: 15 m).
        randomisation: :class:`Randomisation`.
        mcap: also write each recording as a ROS 2 bag ``<name>.bag.mcap`` (:mod:`crowdsim.io.ros2`), beside
            its DROW files and written with them.
    """

    recordings: int = 20
    scans: int = 1000
    scenarios: tuple[str, ...] = ("care_aisle", "care_dayroom", "care_junction")
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    annotate: str = "drow"
    scanner: str = "drow"
    robot: str = "mixed"
    moving_fraction: float = 0.3
    seed: int = 0
    min_beams: int = 0
    annotate_range: float = 15.0
    randomisation: Randomisation = field(default_factory=Randomisation)
    mcap: bool = False

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"GenerateConfig: field {name!r} = {getattr(self, name)!r}: {why}")

        def integer(name: str, lo: int, hi: int | None = None) -> None:
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
                bad(name, f"must be an integer >= {lo}")
            if hi is not None and v > hi:
                bad(name, f"must be <= {hi:,}")
            object.__setattr__(self, name, int(v))

        integer("recordings", 1, MAX_RECORDINGS)
        integer("scans", 1, MAX_SCANS)
        integer("seed", 0)
        integer("min_beams", 0)
        scen = (self.scenarios,) if isinstance(self.scenarios, str) else tuple(str(s) for s in self.scenarios)
        object.__setattr__(self, "scenarios", scen)
        if not scen or any(not s for s in scen):
            bad("scenarios", "must name at least one scenario")
        try:
            split = tuple(float(x) for x in self.split)
        except (TypeError, ValueError):
            bad("split", "must be three numbers (train, val, test)")
        if len(split) != 3 or any(not math.isfinite(x) or x < 0 for x in split) or not math.isclose(sum(split), 1.0, abs_tol=1e-6):
            bad("split", "must be three non-negative fractions (train, val, test) summing to 1")
        object.__setattr__(self, "split", split)
        if self.annotate not in ANNOTATE_MODES:
            bad("annotate", f"must be one of {list(ANNOTATE_MODES)}")
        if self.robot not in ROBOT_MODES:
            bad("robot", f"must be one of {list(ROBOT_MODES)}")
        if not (isinstance(self.moving_fraction, (int, float)) and 0.0 <= self.moving_fraction <= 1.0):
            bad("moving_fraction", "must lie in [0, 1]")
        object.__setattr__(self, "moving_fraction", float(self.moving_fraction))
        if not (isinstance(self.annotate_range, (int, float)) and self.annotate_range > 0 and math.isfinite(self.annotate_range)):
            bad("annotate_range", "must be a positive number of metres")
        object.__setattr__(self, "annotate_range", float(self.annotate_range))
        if not isinstance(self.randomisation, Randomisation):
            bad("randomisation", "must be a Randomisation")
        if not isinstance(self.scanner, str) or not self.scanner:
            bad("scanner", "must be a scanner preset name or a scanner file path")
        if not isinstance(self.mcap, (bool, np.bool_)):
            bad("mcap", "must be True or False")
        object.__setattr__(self, "mcap", bool(self.mcap))

    def scanner_spec(self) -> ScannerSpec:
        """The base scanner (before randomising noise, bias, dropout)."""
        return get_scanner(self.scanner)

    def to_dict(self) -> dict[str, Any]:
        # mcap only when set: data sets generated before the option existed keep their configuration
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name != "randomisation" and (f.name != "mcap" or self.mcap)}
        d["scenarios"] = list(self.scenarios)
        d["split"] = list(self.split)
        d["randomisation"] = self.randomisation.to_dict()
        return d


def annotated_scan_mask(num_scans: int, mode: str) -> np.ndarray:
    """Which scans (by index in the recording) are annotated, (S,) bool: all, or DROW's sparse scheme."""
    k = np.arange(num_scans)
    if mode == "all":
        return np.ones(num_scans, bool)
    if mode == "drow":
        return ((k // DROW_BATCH) % DROW_BATCH_EVERY == 0) & (k % DROW_SCAN_EVERY == 0)
    raise ValueError(f"annotate mode {mode!r}: must be one of {list(ANNOTATE_MODES)}")


def split_counts(n: int, fractions: Sequence[float]) -> list[int]:
    """Recordings per split: floors of ``n * f``, the rest to the largest remainders (ties: earlier split)."""
    exact = [n * f for f in fractions]
    counts = [int(math.floor(x + 1e-9)) for x in exact]
    order = sorted(range(len(exact)), key=lambda i: (-(exact[i] - counts[i]), i))
    for i in order[: n - sum(counts)]:
        counts[i] += 1
    return counts


# ----------------------------------------------------------------------------------------------
# the plan: everything about one recording that is decided before simulating it
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RecordingPlan:
    """One recording: where it goes and every seed and parameter it is simulated with (picklable)."""

    index: int
    name: str
    split: str
    scenario: str
    scenario_seed: int
    world_seed: int
    moving: bool
    params: dict = field(hash=False)          # Randomisation.draw(): density, speed, leg_radius, noise, ...
    num_scans: int = 0
    annotate: str = "drow"
    min_beams: int = 0
    annotate_range: float = 15.0
    scanner: ScannerSpec = field(default_factory=ScannerSpec)   # with the randomised noise, bias, dropout
    scenario_source: str = ""   # what workers load: the preset name, or the scenario file's absolute path
    mcap: bool = False          # also write <name>.bag.mcap

    def to_dict(self) -> dict[str, Any]:
        d = {"index": self.index, "name": self.name, "split": self.split, "scenario": self.scenario,
             "scenario_seed": self.scenario_seed, "world_seed": self.world_seed,
             "robot": "moving" if self.moving else "parked", "params": dict(self.params)}
        if self.mcap:
            d["mcap"] = f"{self.split}/{self.name}.bag.{MCAP_SUFFIX}"
        return d


def _recording_name(index: int, scenario: str) -> str:
    stem = Path(scenario).stem if scenario.endswith(".toml") else scenario
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in stem)
    return f"sim_{index:05d}_{safe}"


def plan_recordings(config: GenerateConfig) -> list[RecordingPlan]:
    """The plan of every recording, in index order (train first, then val, then test)."""
    from crowdsim.scenes.presets import scenario_source

    base = config.scanner_spec()
    plans = []
    index = 0
    for split, count in zip(SPLITS, split_counts(config.recordings, config.split)):
        for j in range(count):
            scenario = config.scenarios[j % len(config.scenarios)]
            rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(index,)))
            scenario_seed = int(rng.integers(2 ** 31))
            world_seed = int(rng.integers(2 ** 31))
            u_moving = float(rng.random())
            moving = {"moving": True, "parked": False}.get(config.robot, u_moving < config.moving_fraction)
            params = config.randomisation.draw(rng)
            scanner = base.replace(**{k: v for k, v in (("noise_sigma", params["noise"]), ("range_bias", params["bias"]),
                                                        ("dropout_prob", params["dropout"])) if v is not None})
            plans.append(RecordingPlan(index=index, name=_recording_name(index, scenario), split=split, scenario=scenario,
                                       scenario_source=scenario_source(scenario),
                                       scenario_seed=scenario_seed, world_seed=world_seed, moving=moving, params=params,
                                       num_scans=config.scans, annotate=config.annotate, min_beams=config.min_beams,
                                       annotate_range=config.annotate_range, scanner=scanner, mcap=config.mcap))
            index += 1
    return plans


# ----------------------------------------------------------------------------------------------
# simulating one recording (runs in a worker process or a Ray task: module-level, picklable)
# ----------------------------------------------------------------------------------------------
MAX_SCENARIO_ATTEMPTS = 20


def _attempt_seed(scenario_seed: int, attempt: int) -> int:
    return int(np.random.SeedSequence([scenario_seed, attempt]).generate_state(1)[0] >> 1) if attempt else scenario_seed


def build_scenario(plan: RecordingPlan):
    """The randomised :class:`~crowdsim.sim.scenario.Scenario` of a recording and the scenario seed it was built from.

    A preset can fail to place its crowd for some seeds (a full map); then the next seed derived from the
    drawn one is tried (``SeedSequence([scenario_seed, attempt])``), deterministically, so the recording is
    still a function of the plan alone. The density is applied to the crowd size of each attempt's layout.
    """
    from crowdsim.scenes.presets import resolve_scenario

    density = plan.params.get("density")
    last: Exception | None = None
    for attempt in range(MAX_SCENARIO_ATTEMPTS):
        seed = _attempt_seed(plan.scenario_seed, attempt)
        try:
            scn = resolve_scenario(plan.scenario_source or plan.scenario, seed=seed)
            if density is not None:
                n = int(round(len(scn.pedestrians) * density))
                if n != len(scn.pedestrians):
                    scn = resolve_scenario(plan.scenario_source or plan.scenario, seed=seed, num_pedestrians=n)
            return _apply_scenario_params(scn, plan), seed
        except ValueError as e:
            last = e
    raise ValueError(f"no valid layout in {MAX_SCENARIO_ATTEMPTS} scenario seeds derived from {plan.scenario_seed}: {last}")


def _apply_scenario_params(scn, plan: RecordingPlan):
    """Walking-speed scale and robot mode of the plan applied to a Scenario (``dataclasses.replace``)."""
    p = plan.params
    changes: dict[str, Any] = {}
    if p.get("speed") is not None:
        # PedestrianSpec.speed is validated to (0, 3] m/s
        changes["pedestrians"] = tuple(dataclasses.replace(ped, speed=min(3.0, float(ped.speed) * p["speed"]))
                                       for ped in scn.pedestrians)
    if not plan.moving:
        changes["robot"] = dataclasses.replace(scn.robot, controller="parked")
    return dataclasses.replace(scn, **changes) if changes else scn


def simulate_recording(plan: RecordingPlan, tick: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Simulate one recording; returns the arrays for :func:`detector.data.drow.write_recording` and the sidecar.

    ``tick(1)`` is called after every simulated scan (progress).
    """
    from crowdsim.sim.world import World

    scenario, scenario_seed = build_scenario(plan)
    world = World(scenario, scanner=plan.scanner, seed=plan.world_seed, odometry_noise=OdometryNoise())
    if plan.params.get("leg_radius") is not None:
        # World draws each person's legs around the bare-leg radius at the scanner height (plus per-person
        # variation and trousers); scaling them keeps that spread around the recording's drawn mean.
        world.leg_radii = world.leg_radii * (plan.params["leg_radius"] / leg_radius_at(plan.scanner.mounting_height))
    s, n = plan.num_scans, plan.scanner.num_beams
    ann_mask = annotated_scan_mask(s, plan.annotate)
    fov = plan.scanner.fov
    ranges = np.empty((s, n), np.float64)
    times = np.empty(s, np.float64)
    beam_object = np.empty((s, n), np.int64)
    beam_part = np.empty((s, n), np.int8)
    beam_return = np.empty((s, n), np.int8)
    scanner_pose = np.empty((s, 3), np.float64)
    odom = np.empty((s, 5), np.float64)
    seqs = np.arange(s, dtype=np.int64)
    agents: dict[str, list] = {k: [] for k in ("seq", "id", "cls", "rphi", "beams", "xy", "vel", "walking", "group",
                                               "occluded")}
    beam_angles = plan.scanner.beam_angles()
    bag = bag_bytes = None
    if plan.mcap:
        from crowdsim.io.ros2 import McapBagWriter

        bag_bytes = io.BytesIO()    # written with the DROW files (atomically, by detector.data.drow)
        bag = McapBagWriter.for_world(bag_bytes, world, {
            "recording": plan.name, "split": plan.split, "scenario": plan.scenario,
            "scenario_seed": str(scenario_seed), "world_seed": str(plan.world_seed)})
    for k in range(s):
        scan, gt = world.step()
        if bag is not None:
            bag.write_world(world, scan, gt)
        if tick is not None:
            tick(1)
        ranges[k] = scan.ranges
        times[k] = scan.time
        beam_object[k] = gt.beam_object
        beam_part[k] = gt.beam_part
        beam_return[k] = gt.beam_return
        scanner_pose[k] = gt.scanner_pose
        odom[k, 0], odom[k, 1], odom[k, 2:] = k, scan.time, gt.odom_pose
        if ann_mask[k]:
            sel = gt.select(gt.in_view(fov, plan.annotate_range))
            agents["seq"].append(np.full(sel.num_agents, k, np.int64))
            agents["id"].append(sel.ids.astype(np.int64))
            agents["cls"].append(sel.classes.astype(np.int8))
            agents["rphi"].append(sel.polar())
            agents["beams"].append(sel.beam_hits.astype(np.int32))
            view = gt.in_view(fov, plan.annotate_range)
            agents["xy"].append(sel.centers_world)
            agents["vel"].append(sel.velocities)
            agents["walking"].append(world.walking[view])
            agents["group"].append(world.groups[view])
            agents["occluded"].append(occluded_share(sel.ids, sel.legs, sel.leg_radii, beam_angles, gt.beam_object,
                                                     scan.exact_ranges, plan.scanner.max_range))
    cat = lambda parts, empty: np.concatenate(parts) if parts else empty  # noqa: E731
    a_seq, a_id = cat(agents["seq"], np.zeros(0, np.int64)), cat(agents["id"], np.zeros(0, np.int64))
    a_cls, a_rphi = cat(agents["cls"], np.zeros(0, np.int8)), cat(agents["rphi"], np.zeros((0, 2)))
    a_beams = cat(agents["beams"], np.zeros(0, np.int32))
    attrs = {"agent_xy": cat(agents["xy"], np.zeros((0, 2))), "agent_velocity": cat(agents["vel"], np.zeros((0, 2))),
             "agent_walking": cat(agents["walking"], np.zeros(0, bool)),
             "agent_group": cat(agents["group"], np.zeros(0, np.int64)),
             "agent_occluded": cat(agents["occluded"], np.zeros(0))}
    written = a_beams >= plan.min_beams
    annotated_seqs = seqs[ann_mask]
    # Group the written agents by annotated scan and class: annotations[suffix][i] is (k, 2) r, phi.
    pos = np.searchsorted(annotated_seqs, a_seq)
    annotations = {}
    for cls, suffix in DROW_SUFFIX.items():
        m = written & (a_cls == int(cls))
        annotations[suffix] = np.split(a_rphi[m], np.searchsorted(pos[m], np.arange(1, len(annotated_seqs))))
    sidecar = {"num_agents": np.int64(world.num_agents), "scenario_seed": np.int64(scenario_seed),
               "robot_moving": np.bool_(scenario.robot.controller != "parked"), "seqs": seqs,
               "times": times, "beam_object": beam_object, "beam_part": beam_part, "beam_return": beam_return,
               "scanner_pose": scanner_pose, "annotated_seqs": annotated_seqs, "agent_seq": a_seq, "agent_id": a_id,
               "agent_class": a_cls, "agent_rphi": a_rphi, "agent_beams": a_beams, "agent_written": written,
               **attrs}
    out = {"seqs": seqs, "times": times, "ranges": ranges, "annotations": annotations,
           "annotated_seqs": annotated_seqs, "odometry": odom, "sidecar": sidecar}
    if bag is not None:
        bag.finish()
        out["mcap"] = bag_bytes.getvalue()
    return out


class RecordingFailed(Exception):
    """A recording could not be simulated (not a write error): names the recording and the cause."""


def run_recording(plan: RecordingPlan, out_dir: str, tick: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Simulate and write one recording (the unit of work of every backend). Returns its timings.

    Write errors propagate as OSError; anything else that goes wrong while simulating is re-raised as
    :class:`RecordingFailed` naming the recording (its message survives pickling to the parent).
    ``tick(1)`` is called after every simulated scan.
    """
    from detector.data import drow

    t0 = time.perf_counter()
    try:
        data = simulate_recording(plan, tick)
    except Exception as e:  # noqa: BLE001 - reported in one line by the parent
        raise RecordingFailed(f"recording {plan.name} (scenario {plan.scenario!r}, scenario seed {plan.scenario_seed}, "
                              f"world seed {plan.world_seed}) failed: {type(e).__name__}: {e}") from None
    t1 = time.perf_counter()
    extra = {LABELS_SUFFIX: labels_bytes(data["sidecar"])}
    if "mcap" in data:
        extra[MCAP_SUFFIX] = data["mcap"]
    drow.write_recording(Path(out_dir) / plan.split, plan.name, data["seqs"], data["times"], data["ranges"],
                         data["annotations"], data["annotated_seqs"], odometry=data["odometry"],
                         extra_suffixes=extra)
    t2 = time.perf_counter()
    return {"name": plan.name, "scans": plan.num_scans, "simulate_s": t1 - t0, "write_s": t2 - t1,
            "pid": os.getpid(), "host": socket.gethostname()}


# ----------------------------------------------------------------------------------------------
# the driver
# ----------------------------------------------------------------------------------------------
class GenerateError(ValueError):
    """A problem to report in one line (exit status 2)."""


def _prefix(out: Path, plan: RecordingPlan) -> Path:
    return out / plan.split / f"{plan.name}.bag"


def _is_complete(out: Path, plan: RecordingPlan) -> bool:
    pre = _prefix(out, plan)
    suffixes = ("csv", "wp", "wa", "wc", "odom2", LABELS_SUFFIX) + ((MCAP_SUFFIX,) if plan.mcap else ())
    return all(Path(f"{pre}.{s}").is_file() for s in suffixes)


def _remove_stale_temporaries(out: Path, plan: RecordingPlan) -> None:
    """Temporaries an interrupted writer left behind (detector.data.drow's hidden ``.<file>.<pid>.<tag>.tmp``)."""
    d = out / plan.split
    if d.is_dir():
        for t in d.glob(f".{plan.name}.bag.*.tmp"):
            t.unlink(missing_ok=True)


def _remove_altered(out: Path, say: Callable[[str], None]) -> None:
    """Delete the files of every recording the manifest lists whose files are missing or not what was written,
    so that this run simulates it again (a finished manifest is the only record of what was written)."""
    if not (out / MANIFEST_FILE).exists():
        return
    for prob in dataset_problems(out):
        say(f"recording {prob}; re-simulating it")
        for f in recording_files(out / prob.split, prob.name).values():
            f.unlink()


def recording_counts(out: Path, plan: RecordingPlan) -> dict[str, int]:
    """Counts of a finished recording, read back from its sidecar (so a resumed run reports the same)."""
    sc = read_labels(_prefix(out, plan))
    w = sc["agent_written"]
    counts = {"scenario_seed": int(sc["scenario_seed"]), "robot": "moving" if bool(sc["robot_moving"]) else "parked",
              "agents": int(sc["num_agents"]), "scans": int(sc["seqs"].shape[0]),
              "annotated_scans": int(sc["annotated_seqs"].shape[0])}
    for cls in AgentClass:
        counts[_class_key(cls)] = int(np.count_nonzero(w & (sc["agent_class"] == int(cls))))
    return counts


def _class_key(cls: AgentClass) -> str:
    return {AgentClass.PERSON: "persons", AgentClass.WALKER: "walkers", AgentClass.WHEELCHAIR: "wheelchairs"}[cls]


def _package_version() -> str:
    import crowdsim

    return str(crowdsim.__version__)


def _config_record(config: GenerateConfig) -> dict[str, Any]:
    return {"format": MANIFEST_FORMAT, "crowdsim_version": _package_version(), "config": config.to_dict(),
            "scanner_spec": config.scanner_spec().to_dict()}


def _check_existing(out: Path, record: dict[str, Any]) -> None:
    """Refuse to mix configurations in one folder."""
    for name in ("manifest.json", PLAN_FILE):
        p = out / name
        if not p.exists():
            continue
        try:
            old = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise GenerateError(f"{p}: cannot read the existing run's configuration ({e}); use a fresh folder") from None
        old_cfg = {k: old.get(k) for k in ("format", "config", "scanner_spec")}
        new_cfg = {k: record[k] for k in ("format", "config", "scanner_spec")}
        if old_cfg != new_cfg:
            diff = sorted(k for k in set(new_cfg["config"]) | set(old_cfg.get("config") or {})
                          if (old_cfg.get("config") or {}).get(k) != new_cfg["config"].get(k))
            if old_cfg.get("scanner_spec") != new_cfg["scanner_spec"]:
                diff.append("scanner_spec")
            raise GenerateError(f"{out} holds a data set generated with a different configuration "
                                f"(differs in: {', '.join(diff) or 'format'}); use a fresh folder or the same options")


@dataclass
class GenerateResult:
    """What :func:`generate` did: the manifest (data), the run log (run details) and the plans."""

    manifest: dict[str, Any]
    run_log: dict[str, Any]
    plans: list[RecordingPlan]

    def summary_table(self) -> str:
        return summary_table(self.manifest)


def summary_table(manifest: dict[str, Any]) -> str:
    """Per split: recordings, scans, annotated scans, persons, walkers, wheelchairs (and the total)."""
    cols = ("recordings", "scans", "annotated_scans", "persons", "walkers", "wheelchairs")
    head = ("split", "recordings", "scans", "annotated", "persons", "walkers", "wheelchairs")
    rows = [(s, *(str(manifest["splits"][s][c]) for c in cols)) for s in SPLITS]
    rows.append(("total", *(str(sum(manifest["splits"][s][c] for s in SPLITS)) for c in cols)))
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join([r[0].ljust(w[0])] + [c.rjust(w[i]) for i, c in enumerate(r[1:], 1)])  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, rows)])


def generate(out_dir: str | Path, config: GenerateConfig = GenerateConfig(), *, workers: int = 1,
             backend: str = "local", ray_address: str | None = None, progress: bool = True,
             on_done: Callable[[dict[str, Any]], None] | None = None,
             say: Callable[[str], None] | None = None) -> GenerateResult:
    """Generate (or resume) a data set in ``out_dir``; see the module docstring.

    Args:
        out_dir: the data set folder (created).
        config: what to generate.
        workers: local worker processes (``backend="local"``; 1 runs in this process), or the number of
            CPUs of a Ray instance this call starts (``backend="ray"`` without an address and without a
            running Ray).
        backend: ``"local"`` (``concurrent.futures.ProcessPoolExecutor``, spawn) or ``"ray"`` (Ray tasks;
            needs ``pip install crowdsim[ray]``; on a multi-node cluster ``out_dir`` must be a shared folder).
        ray_address: an existing Ray cluster (``ray.init(address=...)``); ignored when Ray is already running.
        progress: show a tqdm bar, advanced after every simulated scan (scans per second, recordings done).
        on_done: called in this process with the timing record of each recording as it finishes.
        say: where the lines about re-simulated recordings go (default: stderr, prefixed ``crowdsim-generate:``).

    Raises:
        GenerateError: a configuration clash with the folder, a write error (e.g. a full disk), a failed worker.
        ValueError: bad arguments.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers = {workers!r}: must be an integer >= 1")
    if backend not in ("local", "ray"):
        raise ValueError(f"backend = {backend!r}: must be 'local' or 'ray'")
    out = Path(out_dir)
    if say is None:
        def say(msg: str) -> None:
            print(f"{PROG}: {msg}", file=sys.stderr)
    t_start = time.time()
    record = _config_record(config)   # resolves the scanner (ValueError on a bad scanner file)
    check_sizes(config)
    check_folder_is_ours(out)
    plans = plan_recordings(config)
    fresh = not (out / MANIFEST_FILE).exists() and not (out / PLAN_FILE).exists()
    made = _missing_folders(out)
    try:
        return _generate(out, config, record, plans, say, t_start, workers=workers, backend=backend,
                         ray_address=ray_address, progress=progress, on_done=on_done)
    except BaseException:
        if fresh:
            _undo_fresh_start(out, plans, made)
        raise


def _missing_folders(out: Path) -> list[Path]:
    """``out`` and the folders above it that do not exist yet (deepest first)."""
    missing, q = [], out
    while not q.exists() and q != q.parent:
        missing.append(q)
        q = q.parent
    return missing


def _undo_fresh_start(out: Path, plans: list[RecordingPlan], made: list[Path]) -> None:
    """A fresh run that failed (or was interrupted) before any recording was complete leaves nothing: its plan
    file, the files of its unfinished recordings, the split folders and ``made`` (the folders it created) go,
    so the corrected command starts afresh. Once a recording is complete everything stays (to resume)."""
    if not out.is_dir() or any(_is_complete(out, p) for p in plans):
        return
    for p in plans:
        for f in recording_files(out / p.split, p.name).values():
            f.unlink(missing_ok=True)
        _remove_stale_temporaries(out, p)
    (out / PLAN_FILE).unlink(missing_ok=True)
    for d in [out / s for s in SPLITS] + made:
        try:
            d.rmdir()                                # only when empty
        except OSError:
            pass


def check_sizes(config: GenerateConfig) -> None:
    """Refuse a recording too large to simulate in memory (:data:`MAX_READINGS` scans x beams), before any work.

    Raises:
        UsageError: naming ``--scans``, the scanner and the bound.
    """
    spec = config.scanner_spec()
    readings = config.scans * spec.num_beams
    if readings > MAX_READINGS:
        raise UsageError(f"--scans = {config.scans}: {config.scans:,} scans x {spec.num_beams:,} beams of scanner "
                         f"{spec.name!r} = {readings:,} readings per recording: must be <= {MAX_READINGS:,} (a "
                         "recording is simulated in memory); use more --recordings of fewer scans")


def check_folder_is_ours(out: Path) -> None:
    """``out`` is new, holds no file (empty folders only), or is a data set of this command (its
    ``manifest.json`` or plan file: continuing its own run); never a folder with files it did not write (the
    real DROW data, a user's own), whose recordings it would mix with its own.

    Raises:
        UsageError: naming the folder and one of the foreign files. DatasetError: an unreadable plan file.
    """
    from detector.data.manifest import read_metadata

    if not out.is_dir() or read_metadata(out) is not None:
        return
    files = []
    for p in out.rglob("*"):                    # (empty folders, e.g. splits a cleaned run left, hold nothing)
        if not p.is_dir():
            files.append(str(p.relative_to(out)))
            if len(files) > 3:
                break
    if not files:
        return
    files.sort()
    shown = ", ".join(files[:3]) + (" and more" if len(files) > 3 else "")
    raise UsageError(f"OUT = {str(out)!r}: holds other files ({shown}) and is no data set of crowdsim-generate "
                     f"(no {MANIFEST_FILE} or {PLAN_FILE} of it), so its recordings would mix with them: give a new "
                     "or empty folder")


def _generate(out: Path, config: GenerateConfig, record: dict[str, Any], plans: list[RecordingPlan],
              say: Callable[[str], None], t_start: float, *, workers: int, backend: str, ray_address: str | None,
              progress: bool, on_done: Callable[[dict[str, Any]], None] | None) -> GenerateResult:
    """:func:`generate` once the folder is checked: prepare it, simulate, write the manifest and the run log."""
    try:
        todo = _prepare_folder(out, record, plans, say)
        done_before = len(plans) - len(todo)
        timings = _simulate(todo, out.resolve(), config, len(plans), done_before, backend=backend, workers=workers,
                            ray_address=ray_address, progress=progress, on_done=on_done)
        manifest = _manifest(out, config, record, plans)
        write_json_atomic(out / MANIFEST_FILE, manifest, indent=1)
        if (out / PLAN_FILE).exists():
            (out / PLAN_FILE).unlink()
    except OSError as e:
        raise GenerateError(_os_error_message(e, out)) from e
    except RecordingFailed as e:
        raise GenerateError(f"{e}; finished recordings are kept") from e
    run_log = _run_log(timings, t_start, time.time(), done_before, backend, workers, ray_address)
    try:
        write_json_atomic(out / "run_log.json", run_log, indent=1)
    except OSError as e:
        raise GenerateError(_os_error_message(e, out)) from e
    return GenerateResult(manifest=manifest, run_log=run_log, plans=plans)


def _prepare_folder(out: Path, record: dict[str, Any], plans: list[RecordingPlan],
                    say: Callable[[str], None]) -> list[RecordingPlan]:
    """Make ``out`` ready to (re)simulate into and return the plans still to simulate: the folder is created,
    a clashing configuration refused, the plan file written on a fresh start, altered recordings removed
    (``say`` tells which) and the unfinished ones' temporaries deleted. OSError passes through."""
    out.mkdir(parents=True, exist_ok=True)
    _check_existing(out, record)
    if not (out / MANIFEST_FILE).exists() and not (out / PLAN_FILE).exists():
        # the planned recordings' names let readers say what an interrupted run has not written yet
        write_json_atomic(out / PLAN_FILE, {**record, "recordings": [{"name": p.name, "split": p.split}
                                                                     for p in plans]}, indent=1)
    _remove_altered(out, say)
    todo = [p for p in plans if not _is_complete(out, p)]
    for p in todo:
        _remove_stale_temporaries(out, p)
    return todo


def _simulate(todo: list[RecordingPlan], work_dir: Path, config: GenerateConfig, n_plans: int, done_before: int,
              *, backend: str, workers: int, ray_address: str | None, progress: bool,
              on_done: Callable[[dict[str, Any]], None] | None) -> list[dict[str, Any]]:
    """Simulate the recordings ``todo`` into ``work_dir`` (absolute: workers may run in another folder, Ray)
    on the chosen backend, with the progress bar; returns their timing records in the order they finished."""
    timings: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.recordings * config.scans, initial=done_before * config.scans, unit="scan",
                   unit_scale=False, dynamic_ncols=True, desc=PROG, file=sys.stderr)
        bar.set_postfix_str(f"recordings {done_before}/{n_plans}")

    ticked: dict[str, int] = {}       # scans simulated so far, per unfinished recording

    def tick(name: str, n: int) -> None:
        if name in ticked and bar is not None:
            ticked[name] += n
            bar.update(n)

    def finished(t: dict[str, Any]) -> None:
        timings.append(t)
        if bar is not None:
            # a finished recording's bar reaches its full count, whatever its ticks reported
            bar.update(t["scans"] - ticked.pop(t["name"], 0))
            bar.set_postfix_str(f"recordings {done_before + len(timings)}/{n_plans}")
        if on_done is not None:
            on_done(t)

    ticked.update({p.name: 0 for p in todo})
    try:
        if todo:
            if backend == "ray":
                _run_ray(todo, work_dir, workers, ray_address, finished)
            elif workers == 1:
                for p in todo:
                    finished(run_recording(p, str(work_dir), lambda n, name=p.name: tick(name, n)))
            else:
                _run_local(todo, work_dir, workers, finished, tick)
    finally:
        if bar is not None:
            bar.close()
    return timings


def _run_log(timings: list[dict[str, Any]], t_start: float, t_end: float, done_before: int, backend: str,
             workers: int, ray_address: str | None) -> dict[str, Any]:
    """The run details written to ``run_log.json`` (not data: the data set's checks ignore it)."""
    sim_scans = sum(t["scans"] for t in timings)
    return {"backend": backend, "workers": workers, "ray_address": ray_address, "host": socket.gethostname(),
            "python": platform.python_version(), "platform": platform.platform(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t_start)),
            "wall_s": t_end - t_start, "recordings_simulated": len(timings), "recordings_skipped": done_before,
            "scans_simulated": sim_scans, "scans_per_s": sim_scans / (t_end - t_start) if t_end > t_start else None,
            "recordings": sorted(timings, key=lambda t: t["name"])}


def _os_error_message(e: OSError, out: Path) -> str:
    what = f"{e.filename}: " if getattr(e, "filename", None) else ""
    why = "the disk is full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
    return (f"cannot write the data set in {out}: {what}{why}. Finished recordings are kept; "
            f"free space (or fix the problem) and run the same command again to resume.")


def _manifest(out: Path, config: GenerateConfig, record: dict[str, Any], plans: list[RecordingPlan]) -> dict[str, Any]:
    recs, splits = [], {s: {"recordings": 0, "scans": 0, "annotated_scans": 0, "persons": 0, "walkers": 0,
                            "wheelchairs": 0} for s in SPLITS}
    for p in plans:
        c = recording_counts(out, p)
        # every file's SHA-256: readers (crowdsim-bench's cache, crowdsim-train, crowdsim-eval) refuse an altered one
        recs.append({**p.to_dict(), **c, "files": recording_checksums(out / p.split, p.name)})
        sp = splits[p.split]
        sp["recordings"] += 1
        for k in sp:
            if k != "recordings":
                sp[k] += c[k]
    return {**record, "seed": config.seed,
            "seeding": "recording i: rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,))); "
                       "scenario_seed, world_seed = rng.integers(2**31) twice; then one uniform for the robot mode "
                       "and one per randomisation field in order (scenario_seed below is the one that gave a "
                       "valid layout, see crowdsim.generate.build_scenario)",
            "splits": splits, "recordings": recs}


# Progress from local worker processes: each puts (recording name, scans simulated) on a queue, at most
# every _TICK_EVERY_S seconds; the parent advances the bar while it waits for results.
_PROGRESS_QUEUE: Any = None
_TICK_EVERY_S = 0.1


def _init_worker(queue: Any) -> None:
    """A local worker process: progress goes to ``queue``; Ctrl-C is left to the parent, which stops the workers."""
    global _PROGRESS_QUEUE
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PROGRESS_QUEUE = queue


def _run_in_worker(plan: RecordingPlan, out: str) -> dict[str, Any]:
    pending, last = [0], [time.monotonic()]

    def tick(n: int) -> None:
        pending[0] += n
        now = time.monotonic()
        if _PROGRESS_QUEUE is not None and now - last[0] >= _TICK_EVERY_S:
            _PROGRESS_QUEUE.put((plan.name, pending[0]))
            pending[0], last[0] = 0, now

    return run_recording(plan, out, tick)


def _drain(queue: Any, tick: Callable[[str, int], None]) -> None:
    import queue as queue_mod

    while True:
        try:
            name, n = queue.get_nowait()
        except queue_mod.Empty:
            return
        tick(name, n)


def _stop_workers(ex: ProcessPoolExecutor) -> None:
    """Terminate the worker processes now (Ctrl-C): their unfinished recordings leave no .csv, so a rerun
    redoes them."""
    stop = getattr(ex, "terminate_workers", None)     # Python >= 3.14
    if stop is not None:
        stop()
        return
    for proc in list((getattr(ex, "_processes", None) or {}).values()):
        proc.terminate()


def _run_local(todo: list[RecordingPlan], out: Path, workers: int, finished: Callable,
               tick: Callable[[str, int], None]) -> None:
    import multiprocessing

    # spawn: no fork of a parent holding threads (tqdm, BLAS); workers import crowdsim afresh.
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    ex = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_init_worker,
                             initargs=(queue,))
    pending = {ex.submit(_run_in_worker, p, str(out)) for p in todo}
    try:
        while pending:
            done, pending = wait(pending, timeout=_TICK_EVERY_S, return_when=FIRST_COMPLETED)
            _drain(queue, tick)
            for f in done:
                try:
                    finished(f.result())
                except BrokenProcessPool as e:
                    raise GenerateError(f"a worker process died ({e}); out of memory? Finished recordings "
                                        "are kept: run the same command again (perhaps with fewer --workers)") from None
    except KeyboardInterrupt:
        # stop at once: waiting for the recordings in flight would take their whole simulation time
        for f in pending:
            f.cancel()
        _stop_workers(ex)
        raise
    except BaseException:
        for f in pending:
            f.cancel()
        raise
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
        queue.close()
        queue.join_thread()


def _run_ray(todo: list[RecordingPlan], out: Path, workers: int, ray_address: str | None, finished: Callable) -> None:
    try:
        import ray
    except ImportError:
        raise GenerateError("--backend ray needs Ray: pip install 'crowdsim[ray]'") from None
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if ray_address:
            kwargs["address"] = ray_address
        else:
            kwargs["num_cpus"] = workers
        ray.init(**kwargs)
        started = True
    try:
        task = ray.remote(num_cpus=1)(run_recording)
        pending = [task.remote(p, str(out)) for p in todo]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        finished(ray.get(ref))
                    except ray.exceptions.RayTaskError as e:
                        cause = getattr(e, "cause", None)
                        raise (cause if isinstance(cause, BaseException) else GenerateError(str(e))) from None
                    except ray.exceptions.RayError as e:   # a worker or node died
                        raise GenerateError(f"a Ray task failed ({type(e).__name__}: {e}); finished recordings "
                                            "are kept: run the same command again") from None
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def _pair(text: str) -> Range:
    parts = text.split(",")
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: expected MIN,MAX (or one value)")
    try:
        return (float(parts[0]), float(parts[1]))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected two numbers MIN,MAX") from None


def _range_or_none(text: str) -> Range | None:
    return None if text.strip().lower() in ("none", "keep", "") else _pair(text)


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers") from None


def _parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    d, r = GenerateConfig(), Randomisation()
    p = ArgumentParser(prog=PROG, description="Generate a synthetic DROW-format data set with exact per-beam labels.")
    p.add_argument("out", type=Path, help="output folder ({train,val,test}/, manifest.json)")
    p.add_argument("--recordings", type=int, default=d.recordings, help="number of recordings")
    p.add_argument("--scans", type=int, default=d.scans, help="scans per recording")
    p.add_argument("--scenarios", default=",".join(d.scenarios), help="comma-separated scenario presets or .toml files")
    p.add_argument("--split", type=_floats, default=",".join(f"{x:g}" for x in d.split),
                   help="train,val,test fractions of recordings")
    p.add_argument("--annotate", choices=ANNOTATE_MODES, default=d.annotate, help="drow: 5%% of scans (DROW's scheme); all: every scan")
    p.add_argument("--scanner", default=d.scanner, help="scanner preset (drow, s300_full, jrdb_like) or a .toml/.json file")
    p.add_argument("--robot", choices=ROBOT_MODES, default=d.robot, help="robot follows the scenario's waypoints, stays parked, or mixed")
    p.add_argument("--moving-fraction", type=float, default=d.moving_fraction, help="with --robot mixed: share of recordings with a moving robot")
    p.add_argument("--seed", type=int, default=d.seed, help="data set seed")
    p.add_argument("--min-beams", type=int, default=d.min_beams, help="leave out agents hit by fewer beams")
    p.add_argument("--annotate-range", type=float, default=d.annotate_range, help="annotate agents up to this range, m")
    g = p.add_argument_group("domain randomisation (MIN,MAX per recording, uniform; 'none' keeps the preset's value)")
    fmt = lambda v: "none" if v is None else f"{v[0]!r},{v[1]!r}"  # noqa: E731
    g.add_argument("--density", type=_range_or_none, default=fmt(r.density), help="crowd size relative to the scenario preset")
    g.add_argument("--speed", type=_range_or_none, default=fmt(r.speed), help="scale of preferred walking speeds")
    g.add_argument("--leg-radius", type=_range_or_none, default=fmt(r.leg_radius), help="mean bare-leg radius at the scanner height, m")
    g.add_argument("--noise", type=_range_or_none, default=fmt(r.noise), help="range noise sigma, m")
    g.add_argument("--bias", type=_range_or_none, default=fmt(r.bias), help="range bias, m (a negative MIN needs the = form: --bias=-0.03,0.03)")
    g.add_argument("--dropout", type=_range_or_none, default=fmt(r.dropout), help="beam dropout probability")
    p.add_argument("--mcap", action="store_true", help="also write each recording as a ROS 2 bag <name>.bag.mcap")
    e = p.add_argument_group("execution (does not change the data)")
    e.add_argument("--workers", type=int, default=1, help="parallel worker processes (or Ray CPUs)")
    e.add_argument("--backend", choices=("local", "ray"), default="local", help="local processes or Ray tasks")
    e.add_argument("--ray-address", default=None, help="address of an existing Ray cluster (backend ray)")
    e.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> GenerateConfig:
    rnd = Randomisation(density=args.density, speed=args.speed, leg_radius=args.leg_radius, noise=args.noise,
                        bias=args.bias, dropout=args.dropout)
    items = [s.strip() for s in args.scenarios.split(",")]
    if not all(items):
        raise UsageError(f"--scenarios = {args.scenarios!r}: item {items.index('') + 1} is empty; expected "
                         "comma-separated scenario presets or .toml files such as hall,crossing")
    return GenerateConfig(recordings=args.recordings, scans=args.scans, scenarios=tuple(items),
                          split=args.split, annotate=args.annotate, scanner=args.scanner, robot=args.robot,
                          moving_fraction=args.moving_fraction, seed=args.seed, min_beams=args.min_beams,
                          annotate_range=args.annotate_range, randomisation=rnd, mcap=args.mcap)


def _check_scenarios(config: GenerateConfig) -> None:
    """Fail early (in the parent) on an unknown scenario name or unreadable file."""
    from crowdsim.errors import not_text
    from crowdsim.scenes.presets import resolve_scenario
    from crowdsim.scenes.presets import SCENARIO_PRESETS

    for s in config.scenarios:
        if s not in SCENARIO_PRESETS:   # a preset's layout is checked per recording (build_scenario)
            try:
                resolve_scenario(s, seed=0)
            except UnicodeDecodeError as e:
                raise not_text(s, e) from None


def _as_option(msg: str) -> str:
    """``GenerateConfig: field 'min_beams' = -1: ...`` -> ``--min-beams = -1: ...``: name the option the user typed."""
    import re

    return re.sub(r"(?:GenerateConfig|Randomisation): field '(\w+)'", lambda m: "--" + m.group(1).replace("_", "-"),
                  msg)


def parse_args(argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, GenerateConfig]:
    """Parse and check every option and the output folder, without generating anything.

    Raises:
        UsageError / ValueError: naming the option (or file and field) and the value.
    """
    from detector.cli import check_int, check_output_dir

    args = _parser().parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as e:
        raise UsageError(_as_option(str(e))) from None
    config.scanner_spec()
    check_sizes(config)
    _check_scenarios(config)
    check_int("--workers", args.workers, lo=1)
    if args.ray_address and args.backend != "ray":
        raise UsageError(f"--ray-address = {args.ray_address!r}: needs --backend ray")
    check_output_dir("OUT", args.out)
    check_folder_is_ours(args.out)
    return args, config


def _header(args: argparse.Namespace, config: GenerateConfig) -> str:
    counts = dict(zip(SPLITS, split_counts(config.recordings, config.split)))
    w = args.workers
    return (f"{PROG}: {config.recordings} recordings x {config.scans} scans ("
            + ", ".join(f"{s} {counts[s]}" for s in SPLITS) + f"), scanner {config.scanner}, "
            f"annotate {config.annotate}, seed {config.seed}; {w} {args.backend} worker{'s' if w != 1 else ''} "
            f"-> {args.out}")


def empty_split_warnings(config: GenerateConfig) -> list[str]:
    """A warning for every split that gets a fraction of the recordings but, rounded, none of them."""
    counts = split_counts(config.recordings, config.split)
    return [f"--split {','.join(f'{x:g}' for x in config.split)} of {config.recordings} recordings gives the {s} split "
            f"no recording (its share is {config.recordings * f:.2g}); use more --recordings or another --split"
            for s, f, n in zip(SPLITS, config.split, counts) if f > 0 and n == 0]


def main(argv: Sequence[str] | None = None) -> int:
    """The ``crowdsim-generate`` command; returns the exit status (0 done, 2 bad option or write error, 130 interrupted)."""
    from detector.cli import run_main

    def body(argv) -> int:
        args, config = parse_args(argv)
        print(_header(args, config), file=sys.stderr)
        for w in empty_split_warnings(config):
            print(f"{PROG}: warning: {w}", file=sys.stderr)
        result = generate(args.out, config, workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                          progress=not args.no_progress)
        log = result.run_log
        print(result.summary_table())
        rate = f", {log['scans_per_s']:.0f} scans/s" if log["scans_per_s"] else ""
        print(f"{args.out}: {log['recordings_simulated']} recordings simulated, {log['recordings_skipped']} already "
              f"there, {log['wall_s']:.1f} s{rate} ({log['workers']} {log['backend']} "
              f"worker{'s' if log['workers'] != 1 else ''})")
        return 0

    return run_main(PROG, body, argv, interrupted="finished recordings are kept, run the same command again to resume")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
