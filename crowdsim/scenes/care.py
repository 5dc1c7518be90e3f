"""The care-facility presets: DROW-like scenes, the default of ``crowdsim-generate``.

DROW was recorded by a mobile robot in an elderly-care facility (SPEC section 1): corridors and day rooms,
residents walking slowly, standing, with walkers and in wheelchairs, staff passing, and a robot that mostly
stands (REALISM.md: 0.81 persons and 1.05 wheelchair and walker users per annotated test scan, 7.3 % of the
annotations beyond 10 m, 0.32 cm of odometry per scan). Three layouts, each randomised by its seed:

- ``care_aisle``: a corridor with alcoves, room doors and a resident's room left open, one end running on
  beyond the scanner's range, the other closed by a glass door to the garden (built on the ``aisle`` preset
  and ``scenarios/care_aisle.toml``);
- ``care_dayroom``: a day room with tables and chairs (seen at 37 cm as their legs), armchairs and a glass
  front onto the garden, opening onto a corridor that runs on out of range;
- ``care_junction``: a corridor crossing with an elevator lobby, arms longer than the range, one ending in
  a glass door.

What makes the scans DROW-like: open ends and glass give long, wide stretches of no return (REALISM.md: 12 %
of readings, 65 % of them in runs of 2 s or more); few people, mostly slow, many with aids, about as many
wheelchair and walker users as pedestrians; a robot parked in the scene, which, when the recording asks it
to drive, drives slowly (0.25-0.35 m/s) between a few waypoints and stands at each for ``dwell`` seconds.
Materials (:mod:`crowdsim.sensor.materials`): painted walls, wooden doors and furniture, dark upholstery, glass.

Only the class mix (REALISM.md's test counts) and the robot's behaviour are taken from DROW; the rest are
assumptions for a care home, checked together by ``crowdsim-stats`` against DROW v2 (README, "How real the
scans are"): residents walk N(0.85, 0.2) m/s (0.45-1.3; older adults about 1.0 m/s, SPEC section 4), staff
N(1.25, 0.2), rollator users 0.35-0.7 m/s and self-propelled wheelchairs 0.4-0.8 m/s; 30 % of residents
stand (in groups where the layout has room), 45 % of the wheelchairs are parked; the robot dwells 20-45 s.

Preset functions take ``(rng, n)``, ``n`` the number of agents, and return ``(description, MapSpec,
regions, pedestrians, robot)`` like the crowd presets in :mod:`crowdsim.scenes.presets`, which registers them.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from crowdsim.sensor.ground_truth import AgentClass
from crowdsim.sim.maps import box
from crowdsim.sim.scenario import DEFAULT_RADIUS, MapSpec, PedestrianSpec, Region, RobotSpec
from crowdsim.sim.spawn import Spawner, walking_speed

__all__ = ["CARE_PRESETS"]

# what an agent of the care mix is, by share of the agents (about as many aid users as pedestrians;
# REALISM.md: test persons / wheelchairs / walkers 1,976 / 1,970 / 581)
_MIX = (("person", 0.55), ("wheelchair", 0.25), ("walker", 0.20))
CHAIR_LEG, TABLE_LEG = 0.015, 0.025          # radius of chair and table legs at 37 cm, m


def _slow(rng: np.random.Generator) -> float:
    """Residents' walking speed: older adults about 1.0 m/s (SPEC section 4), many slower."""
    return walking_speed(rng, 0.85, 0.2, 0.45, 1.3)


def _staff(rng: np.random.Generator) -> float:
    """Staff and visitors: a little below the crowd presets' 1.34 m/s (indoors, in a care home)."""
    return walking_speed(rng, 1.25, 0.2, 0.8, 1.7)


def _classes(rng: np.random.Generator, n: int) -> list[str]:
    """``n`` agent kinds in the proportions of the care mix (largest remainder, so every recording has about
    the same composition), in a random order; persons first get the remainder's ties."""
    names = [k for k, _ in _MIX]
    exact = [n * w for _, w in _MIX]
    counts = [int(math.floor(x)) for x in exact]
    for i in sorted(range(len(exact)), key=lambda i: (counts[i] - exact[i], i))[: n - sum(counts)]:
        counts[i] += 1
    out = [k for k, c in zip(names, counts) for _ in range(c)]
    rng.shuffle(out)
    return out


def _corridor(x0: float, x1: float, w: float, bottom: list[tuple], top: list[tuple]) -> list[tuple[float, float]]:
    """Outline (counter-clockwise) of a corridor ``x0..x1`` of width ``w`` centred on y = 0, with recesses into
    the bottom and the top wall: ``(x, width, depth)`` a rectangle, or ``(x, width, depth, room_w, room_d)`` a
    doorway ``width`` wide through a wall ``depth`` thick into a room ``room_w`` x ``room_d`` centred on it."""
    def recess(r: tuple) -> list[tuple[float, float]]:      # bottom side, left to right, y measured downward
        x, ww, dep = r[:3]
        pts = [(x, 0.0), (x, dep)]
        if len(r) == 5:
            rw, rd = r[3], r[4]
            a = x - (rw - ww) / 2
            pts += [(a, dep), (a, dep + rd), (a + rw, dep + rd), (a + rw, dep)]
        return pts + [(x + ww, dep), (x + ww, 0.0)]

    pts = [(x0, -w / 2)]
    for r in sorted(bottom):
        pts += [(x, -w / 2 - y) for x, y in recess(r)]
    pts += [(x1, -w / 2), (x1, w / 2)]
    for r in sorted(top, reverse=True):
        pts += [(x, w / 2 + y) for x, y in reversed(recess(r))]
    pts.append((x0, w / 2))
    return [(float(a), float(b)) for a, b in pts]


def _edge_index(outline: list[tuple[float, float]], a: tuple[float, float], b: tuple[float, float]) -> int:
    """The index of the outline's edge from vertex ``a`` to vertex ``b``."""
    n = len(outline)
    for i in range(n):
        if np.allclose(outline[i], a) and np.allclose(outline[(i + 1) % n], b):
            return i
    raise ValueError(f"no edge {a} -> {b} in the outline")


def _furniture_legs(cx: float, cy: float, w: float, d: float, r: float, angle: float = 0.0) -> list[tuple]:
    """The four legs (x, y, r) of a table or chair ``w`` x ``d`` centred at (cx, cy), rotated by ``angle``."""
    return [(x, y, r) for x, y in box(cx, cy, w, d, angle)]


def _agents(sp, rng, kinds: list[str], walk_boxes: list, stand_boxes: list, regions_cycle: list[tuple[str, ...]],
            parked_boxes: list | None = None) -> list:
    """Pedestrians of the given kinds: walking persons (staff or residents) and walker users cycle through
    regions; wheelchair users drive slowly or are parked; persons after the first stand with probability 0.3."""
    peds = []
    walking_person = False
    for kind in kinds:
        if kind == "person":
            r = round(float(rng.uniform(0.2, 0.28)), 3)
            # standing, except the first person (someone always walks: staff or a resident)
            if walking_person and rng.random() < 0.3 and stand_boxes:
                box = stand_boxes[int(rng.integers(len(stand_boxes)))]
                start = sp.place(box, r)
                peds.append(PedestrianSpec(start=start, standing=True, radius=r,
                                           heading=float(rng.uniform(-math.pi, math.pi))))
                continue
            walking_person = True
            box = walk_boxes[int(rng.integers(len(walk_boxes)))]
            start = sp.place(box, r)
            speed = _staff(rng) if rng.random() < 0.4 else _slow(rng)
            peds.append(PedestrianSpec(start=start, regions=regions_cycle[int(rng.integers(len(regions_cycle)))],
                                       speed=speed, radius=r))
        elif kind == "walker":
            start = sp.place(walk_boxes[int(rng.integers(len(walk_boxes)))], DEFAULT_RADIUS[AgentClass.WALKER])
            peds.append(PedestrianSpec(start=start, regions=regions_cycle[int(rng.integers(len(regions_cycle)))],
                                       speed=float(rng.uniform(0.35, 0.7)), agent_class=AgentClass.WALKER))
        else:
            rad = DEFAULT_RADIUS[AgentClass.WHEELCHAIR]
            if parked_boxes and rng.random() < 0.45:
                start = sp.place_any(parked_boxes, rad)
                if start is not None:
                    peds.append(PedestrianSpec(start=start, standing=True, agent_class=AgentClass.WHEELCHAIR,
                                               heading=float(rng.uniform(-math.pi, math.pi))))
                    continue
            start = sp.place(walk_boxes[int(rng.integers(len(walk_boxes)))], rad)
            peds.append(PedestrianSpec(start=start, regions=regions_cycle[int(rng.integers(len(regions_cycle)))],
                                       speed=float(rng.uniform(0.4, 0.8)), agent_class=AgentClass.WHEELCHAIR))
    return peds


def _robot(rng, start: tuple[float, float, float], stops: list[tuple[float, float]]):
    """The care robot: parked at ``start``; asked to drive, it visits ``stops`` and back slowly, standing
    20-45 s at each (the recording's robot mode decides which, ``crowdsim.generate``)."""
    return RobotSpec(start=start, controller="waypoints", waypoints=tuple(stops) + (start[:2],), loop=True,
                     cruise_speed=float(rng.uniform(0.25, 0.35)), max_speed=0.6, dwell=float(rng.uniform(20, 45)))


def _preset_care_aisle(rng, n):
    W = float(rng.uniform(2.4, 3.0))
    x0 = -float(rng.uniform(6.0, 9.0))                   # west end: a glass door to the garden
    x1 = float(rng.uniform(34.0, 45.0))                  # east: the corridor runs on beyond the range
    xs = np.arange(x0 + 3.0, 24.0, 3.2)
    picks = np.sort(rng.choice(xs, size=min(len(xs), int(rng.integers(4, 7))), replace=False))
    bottom, top, niches, doors_b, doors_t = [], [], [], [], []
    for k, x in enumerate(picks):
        kind = rng.choice(["alcove", "door", "room"], p=[0.35, 0.45, 0.2])
        side = bottom if k % 2 == 0 else top
        sgn = -1.0 if side is bottom else 1.0
        if kind == "alcove":
            w, dep = float(rng.uniform(1.8, 2.6)), float(rng.uniform(1.0, 1.6))
            side.append((float(x), w, dep))
            y_in = sgn * (W / 2 + dep / 2)
            niches.append((x + 0.3, min(y_in - 0.4 * dep, y_in + 0.4 * dep), x + w - 0.3, max(y_in - 0.4 * dep, y_in + 0.4 * dep)))
        elif kind == "door":                               # a closed door, recessed in its frame
            side.append((float(x), 1.0, 0.15))
            (doors_b if side is bottom else doors_t).append(float(x))
        else:                                              # a resident's room, its door open
            side.append((float(x), 1.0, 0.2, 3.6, float(rng.uniform(3.5, 4.5))))
    outline = _corridor(x0, x1, W, bottom, top)
    mats = ["painted_wall"] * len(outline)
    mats[_edge_index(outline, (x0, W / 2), (x0, -W / 2))] = "glass"
    for x in doors_b:
        mats[_edge_index(outline, (x, -W / 2 - 0.15), (x + 1.0, -W / 2 - 0.15))] = "wood"
    for x in doors_t:
        mats[_edge_index(outline, (x + 1.0, W / 2 + 0.15), (x, W / 2 + 0.15))] = "wood"
    mp = MapSpec(boundary=tuple(outline), boundary_material=tuple(mats),
                 circles=((float(rng.uniform(x0 + 1.0, x0 + 3.0)), W / 2 - 0.35, 0.25),),   # a planter
                 circle_materials=("dark_furniture",))
    m = mp.build()
    sp = Spawner(m, rng)
    rx = float(rng.uniform(x0 + 3.0, x0 + 7.0))
    # people come and go: "west" lies behind a robot facing east (most do), "east" 6-12 m ahead of it
    regions = (Region("west", (x0 + 0.8, -W / 2 + 0.5, x0 + 2.5, W / 2 - 0.5)),
               Region("middle", (rx + 1.5, -W / 2 + 0.5, rx + 5.0, W / 2 - 0.5)),
               Region("east", (rx + 6.0, -W / 2 + 0.5, rx + 12.0, W / 2 - 0.5)))
    ry = float(rng.choice([-1.0, 1.0])) * (W / 2 - 0.45)
    facing = 0.0 if rng.random() < 0.75 else math.pi      # mostly along the corridor, toward its long end
    robot = _robot(rng, (rx, ry, facing + float(rng.uniform(-0.3, 0.3))), [(rx + float(rng.uniform(4.0, 8.0)), 0.0)])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    walk = [(x0 + 1.0, -W / 2, rx + 12.0, W / 2)]
    stand = [(x0 + 1.0, W / 2 - 0.7, rx + 8.0, W / 2 - 0.3), (x0 + 1.0, -W / 2 + 0.3, rx + 8.0, -W / 2 + 0.7)]
    stand += [b for b in niches if b[0] < rx + 9.0]
    cycles = [("west", "east"), ("east", "west"), ("middle", "west", "east"), ("west", "middle")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles, parked_boxes=niches or None)
    return (f"a care-home corridor {x1 - x0:.0f} m x {W:.1f} m with alcoves, doors and an open room, a glass "
            "door at one end, the other running on beyond the range"), mp, regions, peds, robot


def _preset_care_dayroom(rng, n):
    Wr, D = float(rng.uniform(9.0, 14.0)), float(rng.uniform(7.0, 11.0))
    Wc = float(rng.uniform(2.4, 3.0))                     # the corridor south of the room
    ox0 = float(rng.uniform(1.5, 3.0))
    ox1 = ox0 + float(rng.uniform(2.4, 3.5))              # the opening between room and corridor
    cw, ce = -float(rng.uniform(22.0, 32.0)), Wr + float(rng.uniform(22.0, 32.0))
    # outline: the corridor (y in [-Wc, 0], x in [cw, ce]) and the room (x in [0, Wr], y in [0, D]) above it;
    # the room's north side is a glass front onto the garden between two painted piers
    g0, g1 = 1.0, Wr - 1.0
    outline = [(cw, -Wc), (ce, -Wc), (ce, 0.0), (Wr, 0.0), (Wr, D), (g1, D), (g0, D), (0.0, D), (0.0, 0.0), (cw, 0.0)]
    mats = ["painted_wall"] * len(outline)
    mats[_edge_index(outline, (g1, D), (g0, D))] = "glass"
    # the wall between room and corridor, with the opening, as segments (the outline is open there)
    segs = [(0.0, 0.0, ox0, 0.0), (ox1, 0.0, Wr, 0.0)]
    # furniture seen at 37 cm: table and chair legs, armchairs and a cabinet
    circles, cmat = [], []
    tables = []
    for k in range(int(rng.integers(2, 4))):
        tx = float(rng.uniform(2.0, Wr - 2.0))
        ty = float(rng.uniform(D * 0.45, D - 1.6))
        if any(math.hypot(tx - a, ty - b) < 2.4 for a, b in tables):
            continue
        tables.append((tx, ty))
        for leg in _furniture_legs(tx, ty, 0.8, 0.8, TABLE_LEG):
            circles.append(leg); cmat.append("wood")
        for ang in (0.0, math.pi / 2, math.pi, 3 * math.pi / 2):
            if rng.random() < 0.7:
                cx, cy = tx + 0.75 * math.cos(ang), ty + 0.75 * math.sin(ang)
                for leg in _furniture_legs(cx, cy, 0.42, 0.42, CHAIR_LEG, ang):
                    circles.append(leg); cmat.append("steel")
    arm_x = float(rng.uniform(1.0, Wr - 3.0))
    polys = [((arm_x, D - 0.95), (arm_x + 2.0, D - 0.95), (arm_x + 2.0, D - 0.15), (arm_x, D - 0.15))]
    polys.append(((Wr - 0.6, 1.0), (Wr - 0.1, 1.0), (Wr - 0.1, 2.6), (Wr - 0.6, 2.6)))    # a cabinet
    mp = MapSpec(boundary=tuple(outline), boundary_material=tuple(mats), segments=tuple(segs),
                 polygons=tuple(polys), polygon_materials=("dark_furniture", "wood"),
                 circles=tuple(circles), circle_materials=tuple(cmat))
    m = mp.build()
    regions = (Region("room", (0.8, 0.8, Wr - 0.8, D * 0.45)),
               Region("door", (ox0 + 0.3, -Wc + 0.5, ox1 - 0.3, -0.5)),
               Region("west", (-12.0, -Wc + 0.5, -6.0, -0.5)),
               Region("east", (Wr + 6.0, -Wc + 0.5, Wr + 12.0, -0.5)))
    sp = Spawner(m, rng)
    rx, ry = float(rng.uniform(1.0, Wr - 1.0)), float(rng.uniform(0.8, 1.6))
    far = (Wr - 0.5, D - 0.5) if rx < Wr / 2 else (0.5, D - 0.5)      # it looks across the room
    heading = math.atan2(far[1] - ry, far[0] - rx) + float(rng.uniform(-0.3, 0.3))
    robot = _robot(rng, (rx, ry, heading), [(float(rng.uniform(1.5, Wr - 1.5)), float(rng.uniform(1.5, D * 0.45)))])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    parked = [(tx - 1.3, ty - 1.3, tx + 1.3, ty + 1.3) for tx, ty in tables]
    walk = [(0.8, 0.8, Wr - 0.8, D * 0.45), (-8.0, -Wc + 0.4, Wr + 8.0, -0.4)]
    stand = [(0.8, 0.8, Wr - 0.8, D * 0.4), (-6.0, -Wc + 0.3, Wr + 6.0, -0.3)]
    cycles = [("room", "door", "west"), ("room", "door", "east"), ("west", "east"), ("room", "room", "door")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles, parked_boxes=parked or None)
    return (f"a {Wr:.0f} m x {D:.0f} m day room with {len(tables)} tables and a glass front, opening onto a "
            "corridor that runs on beyond the range"), mp, regions, peds, robot


def _preset_care_junction(rng, n):
    We, Wn = float(rng.uniform(2.4, 3.0)), float(rng.uniform(2.2, 2.8))
    xw, xe = -float(rng.uniform(26.0, 38.0)), float(rng.uniform(26.0, 38.0))
    yn = float(rng.uniform(14.0, 22.0))                 # the north arm ends in a glass door
    ys = -float(rng.uniform(3.0, 6.0))                  # an elevator lobby south of the crossing
    lw = float(rng.uniform(3.0, 4.5))
    a, b = -Wn / 2, Wn / 2
    outline = [(xw, -We / 2), (-lw / 2, -We / 2), (-lw / 2, ys), (lw / 2, ys), (lw / 2, -We / 2), (xe, -We / 2),
               (xe, We / 2), (b, We / 2), (b, yn), (a, yn), (a, We / 2), (xw, We / 2)]
    mats = ["painted_wall"] * len(outline)
    mats[_edge_index(outline, (b, yn), (a, yn))] = "glass"
    mats[_edge_index(outline, (-lw / 2, ys), (lw / 2, ys))] = "steel"          # the elevator doors
    mp = MapSpec(boundary=tuple((float(x), float(y)) for x, y in outline), boundary_material=tuple(mats),
                 polygons=(((lw / 2 - 0.5, ys + 0.2), (lw / 2 - 0.2, ys + 0.2), (lw / 2 - 0.2, ys + 1.0),
                            (lw / 2 - 0.5, ys + 1.0)),),
                 polygon_materials=("dark_furniture",))                          # a bench in the lobby
    m = mp.build()
    regions = (Region("west", (-14.0, -We / 2 + 0.4, -7.0, We / 2 - 0.4)),
               Region("east", (7.0, -We / 2 + 0.4, 14.0, We / 2 - 0.4)),
               Region("north", (a + 0.4, 6.0, b - 0.4, 11.0)),
               Region("lobby", (-lw / 2 + 0.5, ys + 0.5, lw / 2 - 0.8, -We / 2 - 0.2)))
    sp = Spawner(m, rng)
    side = float(rng.choice([-1.0, 1.0]))
    rx, ry = side * float(rng.uniform(2.5, 5.0)), float(rng.choice([-1.0, 1.0])) * (We / 2 - 0.45)
    robot = _robot(rng, (rx, ry, float(math.pi if side > 0 else 0.0) + float(rng.uniform(-0.4, 0.4))),
                   [(-side * float(rng.uniform(2.0, 5.0)), 0.0)])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    walk = [(-13.0, -We / 2, 13.0, We / 2), (a, We / 2, b, 11.0)]
    stand = [(-8.0, We / 2 - 0.7, 8.0, We / 2 - 0.3), (-lw / 2 + 0.4, ys + 0.4, lw / 2 - 0.8, -We / 2)]
    cycles = [("west", "east"), ("east", "west"), ("north", "lobby"), ("lobby", "west"), ("east", "north")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles,
                   parked_boxes=[(-lw / 2 + 0.6, ys + 0.6, lw / 2 - 0.8, -We / 2 - 0.3)])
    return ("a corridor crossing with an elevator lobby, arms running on beyond the range, the north arm "
            "ending in a glass door"), mp, regions, peds, robot


#: name -> (preset function, default number of agents)
CARE_PRESETS: dict[str, tuple[Callable, int]] = {
    "care_aisle": (_preset_care_aisle, 4),
    "care_dayroom": (_preset_care_dayroom, 5),
    "care_junction": (_preset_care_junction, 4),
}
