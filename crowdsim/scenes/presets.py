"""The named scenes and the one resolver of a scenario: a preset name, a shipped example, a file or an object.

Presets are functions of a seed (their layout varies with it): the crowd presets below and the DROW-like
care-facility family (:mod:`crowdsim.scenes.care`, ``crowdsim-generate``'s default). The shipped examples are
scenario files under ``crowdsim/scenes/scenarios/``.
"""
from __future__ import annotations

import importlib.resources
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from crowdsim.errors import ScenarioError
from crowdsim.scenes.care import CARE_PRESETS
from detector.data.labels import AgentClass
from crowdsim.sim.scenario import DEFAULT_RADIUS, MapSpec, PedestrianSpec, Region, RobotSpec, Scenario, load_scenario
from crowdsim.sim.maps import rectangle
from crowdsim.sim.spawn import Spawner, walking_speed

__all__ = ["SCENARIO_PRESETS", "make_scenario", "example_scenarios", "resolve_scenario", "scenario_source"]


EXAMPLES_DIR = Path(str(importlib.resources.files("crowdsim.scenes").joinpath("scenarios")))


def example_scenarios() -> dict[str, Path]:
    """The scenario files shipped with crowdsim, by name (their file stem): ``{"lobby": .../lobby.toml, ...}``."""
    return {p.stem: p for p in sorted(EXAMPLES_DIR.glob("*.toml"))}


def walkers(sp: Spawner, rng, n: int, spawn_box, cycles: list[tuple[str, ...]], groups: bool = False,
             group_start: int = 0, speed=None) -> list[PedestrianSpec]:
    """n walking people spawned in spawn_box, each given one of the region cycles; some in groups of 2-3."""
    out, gid = [], group_start
    while len(out) < n:
        cyc = cycles[int(rng.integers(len(cycles)))]
        size = int(rng.choice([2, 2, 3])) if groups and rng.random() < 0.35 and n - len(out) >= 2 else 1
        size = min(size, n - len(out))
        v = speed(rng) if speed else walking_speed(rng)
        radii = [round(float(rng.uniform(0.2, 0.3)), 3) for _ in range(size)]   # torso sizes vary
        first = np.array(sp.place(spawn_box, radii[0]))
        members = [first] + [np.array(sp.place(spawn_box, r, near=first, spread=0.7)) for r in radii[1:]]
        g = gid if size > 1 else None
        if size > 1:
            gid += 1
        for pt, r in zip(members, radii):
            out.append(PedestrianSpec(start=(float(pt[0]), float(pt[1])), regions=cyc, radius=r,
                                      speed=float(np.clip(v + rng.normal(0, 0.05), 0.4, 2.0)), group=g))
    return out


def standing(sp: Spawner, rng, n: int, spawn_box, group_start: int = 0, cls=AgentClass.PERSON
              ) -> list[PedestrianSpec]:
    """n standing people, in clusters of 1-3 facing each other."""
    out, gid = [], group_start
    while len(out) < n:
        size = min(int(rng.choice([1, 2, 2, 3])), n - len(out))
        radii = [round(float(rng.uniform(0.2, 0.3)), 3) if cls == AgentClass.PERSON else DEFAULT_RADIUS[cls]
                 for _ in range(size)]
        first = np.array(sp.place(spawn_box, radii[0]))
        members = [first] + [np.array(sp.place(spawn_box, r, near=first, spread=0.6)) for r in radii[1:]]
        centre = np.mean(members, axis=0)
        for pt, r in zip(members, radii):
            face = math.atan2(centre[1] - pt[1], centre[0] - pt[0]) if size > 1 else float(rng.uniform(-np.pi, np.pi))
            out.append(PedestrianSpec(start=(float(pt[0]), float(pt[1])), standing=True, heading=face, radius=r,
                                      group=gid if size > 1 else None, agent_class=cls))
        if size > 1:
            gid += 1
    return out


def _preset_empty(rng, n):
    half = float(rng.uniform(7.0, 10.0))
    mp = MapSpec(bounds=(-half - 1, -half - 1, half + 1, half + 1))
    regions = (Region("area", (-half, -half, half, half)),)
    m = mp.build()
    sp = Spawner(m, rng)
    robot = RobotSpec(start=(0.0, 0.0, float(rng.uniform(-np.pi, np.pi))))
    sp.taken.append((np.zeros(2), robot.radius + 0.8))
    n_stand = int(round(0.2 * n))
    peds = walkers(sp, rng, n - n_stand, regions[0].box, [("area",)]) + standing(sp, rng, n_stand,
                                                                                    regions[0].box, 100)
    return "an open floor without walls: people wander between random goals", mp, regions, peds, robot


def _preset_corridor(rng, n):
    L, W = float(rng.uniform(20.0, 30.0)), float(rng.uniform(2.4, 4.0))
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(0.0, -W / 2, L, W / 2))))
    m = mp.build()
    regions = (Region("west", (0.4, -W / 2 + 0.4, 2.5, W / 2 - 0.4)),
               Region("east", (L - 2.5, -W / 2 + 0.4, L - 0.4, W / 2 - 0.4)))
    sp = Spawner(m, rng)
    robot = RobotSpec(start=(1.5, 0.0, 0.0), controller="waypoints", waypoints=((L - 2.0, 0.0), (1.5, 0.0)),
                      loop=True)
    sp.taken.append((np.array([1.5, 0.0]), robot.radius + 1.0))
    n_stand = int(round(0.1 * n))
    peds = walkers(sp, rng, n - n_stand, (0.4, -W / 2, L - 0.4, W / 2), [("east", "west"), ("west", "east")],
                    groups=True)
    peds += standing(sp, rng, n_stand, (3.0, -W / 2, L - 3.0, W / 2), 100)
    return f"a {L:.1f} m x {W:.1f} m corridor, two-way traffic; the robot patrols it", mp, regions, peds, robot


def _preset_hall(rng, n):
    W, H = float(rng.uniform(16.0, 22.0)), float(rng.uniform(12.0, 16.0))
    nx, ny = int(rng.integers(2, 4)), 2
    xs = np.linspace(4.0, W - 4.0, nx)
    ys = np.linspace(4.0, H - 4.0, ny)
    pillars = tuple((float(x + rng.uniform(-0.8, 0.8)), float(y + rng.uniform(-0.5, 0.5)),
                     float(rng.uniform(0.2, 0.4))) for x in xs for y in ys)
    dw = float(rng.uniform(2.5, 4.0))
    dx = float(rng.uniform(3.0, W - 3.0 - dw))
    desk = tuple(map(tuple, rectangle(dx, H - 1.0, dx + dw, H - 0.2)))
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(0.0, 0.0, W, H))), polygons=(desk,), circles=pillars)
    m = mp.build()
    regions = (Region("hall", (0.6, 0.6, W - 0.6, H - 1.4)),)
    sp = Spawner(m, rng)
    ring = ((2.0, 2.0), (W - 2.0, 2.0), (W - 2.0, H - 2.2), (2.0, H - 2.2))
    robot = RobotSpec(start=(2.0, 2.0, 0.0), controller="waypoints", waypoints=ring, loop=True)
    sp.taken.append((np.array([2.0, 2.0]), robot.radius + 1.0))
    n_stand = int(round(0.25 * n))
    peds = walkers(sp, rng, n - n_stand, regions[0].box, [("hall",)], groups=True)
    peds += standing(sp, rng, n_stand, (1.0, 1.0, W - 1.0, H - 1.4), 100)
    return f"a {W:.1f} m x {H:.1f} m lobby with {len(pillars)} pillars and a desk", mp, regions, peds, robot


def _preset_crossing(rng, n):
    S = float(rng.uniform(14.0, 18.0))
    h = S / 2
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(-h, -h, h, h))))
    m = mp.build()
    band = float(rng.uniform(2.0, 3.5))
    regions = (Region("west", (-h + 0.5, -band, -h + 2.0, band)), Region("east", (h - 2.0, -band, h - 0.5, band)),
               Region("south", (-band, -h + 0.5, band, -h + 2.0)), Region("north", (-band, h - 2.0, band, h - 0.5)))
    sp = Spawner(m, rng)
    corner = -h + 1.5
    robot = RobotSpec(start=(corner, corner, math.pi / 4))
    sp.taken.append((np.array([corner, corner]), robot.radius + 1.0))
    na = n // 2
    peds = walkers(sp, rng, na, (-h + 0.5, -band - 1, h - 0.5, band + 1), [("east", "west"), ("west", "east")],
                    groups=True)
    peds += walkers(sp, rng, n - na, (-band - 1, -h + 0.5, band + 1, h - 0.5),
                     [("north", "south"), ("south", "north")], groups=True, group_start=50)
    return f"a {S:.1f} m square where an east-west and a north-south flow cross", mp, regions, peds, robot


def _preset_doorway(rng, n):
    w1, w2, H = float(rng.uniform(6.0, 9.0)), float(rng.uniform(6.0, 9.0)), float(rng.uniform(6.0, 9.0))
    dw = float(rng.uniform(1.3, 1.7))
    dy = float(rng.uniform(-H / 2 + 1.5, H / 2 - 1.5))
    segs = ((0.0, -H / 2, 0.0, dy - dw / 2), (0.0, dy + dw / 2, 0.0, H / 2))
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(-w1, -H / 2, w2, H / 2))), segments=segs)
    m = mp.build()
    regions = (Region("left", (-w1 + 0.5, -H / 2 + 0.5, -1.0, H / 2 - 0.5)),
               Region("right", (1.0, -H / 2 + 0.5, w2 - 0.5, H / 2 - 0.5)))
    sp = Spawner(m, rng)
    ry = dy + (1.8 if dy < 0 else -1.8)
    robot = RobotSpec(start=(-2.5, ry, math.atan2(dy - ry, 2.5)))
    sp.taken.append((np.array([-2.5, ry]), robot.radius + 1.0))
    na = n // 2
    peds = walkers(sp, rng, na, regions[0].box, [("right", "left")], groups=True)
    peds += walkers(sp, rng, n - na, regions[1].box, [("left", "right")], groups=True, group_start=50)
    return f"two rooms joined by a {dw:.2f} m door: a bottleneck in both directions", mp, regions, peds, robot


def _preset_aisle(rng, n):
    L, W = float(rng.uniform(20.0, 28.0)), float(rng.uniform(2.6, 3.2))
    # alcoves (1.2 m deep, 2 m wide) along both walls
    bottom, top, niches = [(0.0, -W / 2)], [], []
    xs = np.sort(rng.choice(np.arange(3.0, L - 5.0, 3.5), size=4, replace=False))
    for k, x in enumerate(xs):
        if k % 2 == 0:
            bottom += [(x, -W / 2), (x, -W / 2 - 1.2), (x + 2.0, -W / 2 - 1.2), (x + 2.0, -W / 2)]
            niches.append((x + 0.3, -W / 2 - 0.9, x + 1.7, -W / 2 + 0.1))
        else:
            top += [(x, W / 2), (x, W / 2 + 1.2), (x + 2.0, W / 2 + 1.2), (x + 2.0, W / 2)]
            niches.append((x + 0.3, W / 2 - 0.1, x + 1.7, W / 2 + 0.9))
    # the top wall is traced right to left: reverse the niches and each niche's corners
    top_rev = []
    for k in range(len(top) // 4 - 1, -1, -1):
        top_rev += top[4 * k:4 * k + 4][::-1]
    outline = bottom + [(L, -W / 2), (L, W / 2)] + top_rev + [(0.0, W / 2)]
    mp = MapSpec(boundary=tuple((float(x), float(y)) for x, y in outline))
    m = mp.build()
    regions = (Region("west", (0.5, -W / 2 + 0.6, 2.5, W / 2 - 0.6)),
               Region("east", (L - 2.5, -W / 2 + 0.6, L - 0.5, W / 2 - 0.6)))
    sp = Spawner(m, rng)
    robot = RobotSpec(start=(1.2, 0.0, 0.0), controller="waypoints", waypoints=((L - 1.5, 0.0), (1.2, 0.0)),
                      loop=True, cruise_speed=0.5)
    sp.taken.append((np.array([1.2, 0.0]), robot.radius + 1.0))
    cycles = [("east", "west"), ("west", "east")]
    n_stand = int(round(0.3 * n))
    n_walker = int(round(0.2 * n))
    n_chair = int(round(0.15 * n))
    n_person = max(0, n - n_stand - n_walker - n_chair)
    peds = []
    aisle_box = (0.5, -W / 2, L - 0.5, W / 2)
    slow = lambda g: walking_speed(g, 0.9, 0.2, 0.5, 1.3)  # noqa: E731
    peds += walkers(sp, rng, n_person, aisle_box, cycles, speed=slow)
    for cls, lo, hi, count in ((AgentClass.WALKER, 0.4, 0.7, n_walker), (AgentClass.WHEELCHAIR, 0.6, 0.9, n_chair)):
        for _ in range(count):
            r = DEFAULT_RADIUS[cls]
            if cls == AgentClass.WHEELCHAIR and rng.random() < 0.4:  # a parked wheelchair user, if there is room
                start = sp.place_any(niches, r)
                if start is not None:
                    peds.append(PedestrianSpec(start=start, standing=True, agent_class=cls,
                                               heading=float(rng.choice([0.0, math.pi]))))
                    continue
            start = sp.place(aisle_box, r)
            peds.append(PedestrianSpec(start=start, regions=cycles[int(rng.integers(2))],
                                       speed=float(rng.uniform(lo, hi)), agent_class=cls))
    # standing people: half in the alcoves, half against the walls
    walls = [(1.0, W / 2 - 0.7, L - 1.0, W / 2 - 0.3), (1.0, -W / 2 + 0.3, L - 1.0, -W / 2 + 0.7)]
    for k in range(n_stand):
        r = round(float(rng.uniform(0.2, 0.3)), 3)
        start = sp.place_any(niches, r) if k % 2 == 0 else None
        if start is None:
            start = sp.place(walls[int(rng.integers(2))], r)
        peds.append(PedestrianSpec(start=start, standing=True, heading=float(rng.uniform(-np.pi, np.pi)), radius=r))
    return (f"an elderly-care aisle {L:.1f} m x {W:.1f} m with alcoves: slow walkers, standing people, "
            "walkers and wheelchairs"), mp, regions, peds, robot


_PRESETS: dict[str, tuple[Callable, int]] = {
    "empty": (_preset_empty, 10),
    "corridor": (_preset_corridor, 12),
    "hall": (_preset_hall, 25),
    "crossing": (_preset_crossing, 24),
    "doorway": (_preset_doorway, 16),
    "aisle": (_preset_aisle, 14),
    **CARE_PRESETS,            # the DROW-like care-facility family (crowdsim.scenes.care), crowdsim-generate's default
}
SCENARIO_PRESETS: tuple[str, ...] = tuple(_PRESETS)


def make_scenario(name: str, seed: int = 0, num_pedestrians: int | None = None) -> Scenario:
    """A preset scenario, randomised from ``seed`` (layout sizes, pillars, spawns, speeds, classes)."""
    if name not in _PRESETS:
        raise ScenarioError(f"unknown scenario preset {name!r}; presets: {list(SCENARIO_PRESETS)}")
    fn, default_n = _PRESETS[name]
    n = default_n if num_pedestrians is None else num_pedestrians
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ScenarioError(f"num_pedestrians = {num_pedestrians!r}: must be a non-negative integer")
    rng = np.random.default_rng([int(seed), sum(map(ord, name))])
    desc, mp, regions, peds, robot = fn(rng, int(n))
    return Scenario(name=name, map=mp, pedestrians=tuple(peds), robot=robot, regions=tuple(regions),
                    description=desc, source=f"preset {name!r} (seed {seed})")


def resolve_scenario(scenario: Any, seed: int = 0, num_pedestrians: int | None = None) -> Scenario:
    """A Scenario from a preset name, a scenario ``.toml`` file or a Scenario object.

    A preset is built with ``make_scenario(name, seed, num_pedestrians)`` (its layout varies with the seed);
    a shipped example (``lobby``, ``care_aisle``: :func:`example_scenarios`), a file or an
    object keeps its own crowd unless ``num_pedestrians`` is given (``Scenario.with_pedestrians``: the first
    ``n``, or extra random walkers drawn from ``seed``). Unknown names raise ScenarioError naming the
    presets and examples; bad files raise ScenarioError naming the file and field.
    """
    if isinstance(scenario, Scenario):
        scn = scenario
    else:
        key = str(scenario)
        if key in SCENARIO_PRESETS:
            return make_scenario(key, seed=seed, num_pedestrians=num_pedestrians)
        examples = example_scenarios()
        p = examples.get(key, Path(key))
        if p.suffix not in (".toml", ".json") and not p.exists():
            raise ScenarioError(f"unknown scenario {key!r}: use a preset {sorted(SCENARIO_PRESETS)}, a "
                                    f"shipped example {sorted(examples)} or a scenario .toml/.json file")
        scn = load_scenario(p)
    if num_pedestrians is not None:
        scn = scn.with_pedestrians(num_pedestrians, seed=seed)
    return scn


def scenario_source(scenario: str) -> str:
    """What a worker needs to resolve ``scenario`` anywhere: a preset's name, or a file's absolute path (a Ray
    worker especially may run in another folder)."""
    if scenario in SCENARIO_PRESETS:
        return scenario
    return str(example_scenarios().get(scenario, Path(scenario)).resolve())
