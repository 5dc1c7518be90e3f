"""The care-facility presets: DROW-like scenes, the default of ``crowdsim-generate``.

DROW was recorded by a mobile robot in an elderly-care facility (SPEC section 1): corridors and day rooms,
residents walking slowly, standing, with walkers and in wheelchairs, staff passing, and a robot that mostly
stands (REALISM.md: 0.81 persons and 1.05 wheelchair and walker users per annotated test scan, 7.3 % of the
annotations beyond 10 m, 0.32 cm of odometry per scan). Three layouts, each randomised by its seed and built
from the same parts (:func:`_wall`): corridors lined with residents' rooms (a door in its recess for every
room, some doors open onto the room and its window, some seating niches), glass doors and glass fronts, and
the common rooms:

- ``care_aisle``: a corridor 25-56 m long with a glass door at each end and a glazed lounge (a conservatory)
  off it; the robot stands at the lounge's mouth and looks out along the corridor;
- ``care_dayroom``: a day room of 12-20 m x 9-13 m with tables and chairs (seen at 37 cm as their legs),
  armchairs, a cabinet and a glass front onto the garden, opening onto a corridor; the robot stands by a side
  wall and looks across the room, residents sit at the tables and by the windows;
- ``care_junction``: a hall with the elevators and the main entrance, where three corridors meet, the north
  one ending in a glass door; the robot stands in the hall.

Why they look like this (issue 23). The echo model returns nothing from a wall seen at a glancing angle beyond
the range where ``rho cos(incidence) / r^2`` falls below the detection threshold: along a corridor of width
``W`` that is ``rho (W / 2) / r^3``, about 9 m for painted walls (:mod:`crowdsim.sensor.echoes`). A robot that
looks down a long corridor therefore sees the people walking in it against no return (the far walls, the open
or glass end), while the beams beside them hit the near walls. In the first care scenes (a robot by the wall
of a corridor looking along it, a crossing of long corridors, a small day room) no returns were more frequent
next to annotated objects than elsewhere in the corridor layouts (``crowdsim-generate OUT --recordings 6
--scans 500`` over 11 seeds, 66 recordings: 9.2 % against 5.6 % in ``care_aisle``, 12.2 % against 5.4 % in
``care_junction``; the small day room's glass front, 6.8 % against 19.0 %, hid it in the pooled 8.6 % against
9.9 %, and seed 2024 gave 11.6 % against 9.0 %; DROW v2: 8.29 % against 12.66 %), and valid readings averaged
3.2 m (DROW: 5.07 m). Edges (a spot split between a leg and the wall behind it, each echo too weak) and dark
clothing or tyres account for about 2 % of the beams next to objects, before and after. Here the rooms are
larger, the robot looks across rooms and at the corridor from its side, door jambs and end walls return along
the corridors, and the open space (glass, the corridors' far ends, open rooms' windows) lies mostly where
people do not stand: over the same 11 seeds valid readings average 5.0 m and no returns are 9.0 % next to
objects against 12.2 % elsewhere, every layout in that order (README, "How real the scans are").

What else makes the scans DROW-like: open ends and glass give long, wide stretches of no return (REALISM.md:
12 % of readings, 65 % of them in runs of 2 s or more); few people, mostly slow, many with aids, about as many
wheelchair and walker users as pedestrians; a robot parked in the scene, which, when the recording asks it to
drive, drives slowly (0.25-0.35 m/s) between a few waypoints and stands at each for ``dwell`` seconds.
Materials (:mod:`crowdsim.sensor.materials`): painted walls, wooden doors and furniture, dark upholstery,
steel elevator doors, glass.

Only the class mix (REALISM.md's test counts) and the robot's behaviour are taken from DROW, and the building
dimensions below from building codes where one gives them; the rest are assumptions for a care home, checked
together by ``crowdsim-stats`` against DROW v2 (the mean valid reading, the no-return shares next to objects
and elsewhere, the runs, the crowd figures): residents walk N(0.85, 0.2) m/s (0.45-1.3; older adults about
1.0 m/s, SPEC section 4), staff N(1.25, 0.2), rollator users 0.35-0.7 m/s and self-propelled wheelchairs
0.4-0.8 m/s; 30 % of residents stand (in groups where the layout has room), 45 % of the wheelchairs are
parked; the robot dwells 20-45 s.

Preset functions take ``(rng, n)``, ``n`` the number of agents, and return ``(description, MapSpec,
regions, pedestrians, robot)`` like the crowd presets in :mod:`crowdsim.scenes.presets`, which registers them.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from detector.data.labels import AgentClass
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


# --- the building (each figure's source; "assumption" where none was at hand: crowdsim-stats checks them
# together, README "How real the scans are") ---
#: corridor clear width, m: the NFPA 101 Life Safety Code asks corridors of new health-care occupancies (nursing
#: homes among them) to be at least 8 ft (2.44 m) wide (18.2.3.4: beds and wheelchairs pass); up to 3 m
#: (assumption)
CORRIDOR_W = (2.4, 3.0)
#: door clear width, m: wheelchair-accessible doors at least 0.90 m (DIN 18040-2, ADA 0.815 m), a care bed
#: needs about 1.0 m
DOOR_W = 1.0
#: depth of a door's recess in the wall, m: an interior masonry or drywall partition with its frame, 15-25 cm
DOOR_DEPTH = (0.15, 0.25)
#: frontage along the corridor and depth of a resident's room with its en-suite, m: a single room of 12 m^2 or
#: more (German HeimMindBauV section 14; several state laws now ask 14 m^2) plus a washroom of about 4 m^2 is
#: about 3.6-4.5 m x 4-5 m
ROOM_PITCH = (3.6, 4.5)
ROOM_DEPTH = (4.0, 5.0)
#: of the residents' doors along a corridor: standing open (the room seen through it), or a seating niche
#: instead of a door; the rest are closed (assumption: doors are often left open for the staff's rounds)
P_ROOM_OPEN, P_NICHE = 0.3, 0.1
#: residents' rooms whose window reaches the floor (a French window, glass at the scanner's 37 cm; the others
#: have a parapet, wall at 37 cm): floor-length windows are recommended so that residents in bed or in a
#: wheelchair see out (assumption for the share)
P_FLOOR_WINDOW = 0.5
#: the piers between the floor-length window units of a glass front (day room), m: 2.0-3.0 m units between
#: 0.3-0.5 m piers (assumption; the frame and pier of a curtain wall)
PANE_W, PIER_W = (2.0, 3.0), (0.3, 0.5)


def _wall(p: tuple[float, float], q: tuple[float, float], features: list[tuple], wall: str = "painted_wall"
          ) -> list[tuple[float, float, str]]:
    """One straight wall of a counter-clockwise outline, from ``p`` to ``q`` (``q`` itself left to the next
    wall), with ``features`` on its outer side (to the right of ``p -> q``), each placed at ``s`` metres
    from ``p`` along the wall, in increasing ``s``, not overlapping:

    - ``("door", s, w, dep)``: a closed wooden door ``w`` wide, recessed ``dep`` in the wall;
    - ``("room", s, w, dep, rw, rd, window)``: an open door into a room ``rw`` x ``rd`` centred on it, whose
      far wall holds a window ``rw - 1`` m wide (``window``: its material at 37 cm, glass or wall);
    - ``("bay", s, w, dep, far)``: a recess ``w`` x ``dep`` open along its whole width (a seating niche, a
      lounge), its back wall of material ``far``;
    - ``("panel", s, w, material)``: a flush stretch of another material (elevator doors).

    Returns the vertices with the material of the edge that starts at each: ``[(x, y, material), ...]``.
    """
    p_, q_ = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    u = (q_ - p_) / np.hypot(*(q_ - p_))
    out_n = np.array([u[1], -u[0]])                    # to the right of p -> q: outside a CCW outline

    def at(s: float, d: float) -> tuple[float, float]:
        x, y = p_ + s * u + d * out_n
        return float(x), float(y)

    pts = [(*at(0.0, 0.0), wall)]
    for f in features:
        kind, s, w = f[0], float(f[1]), float(f[2])
        if kind == "panel":
            pts += [(*at(s, 0.0), f[3]), (*at(s + w, 0.0), wall)]
            continue
        dep = float(f[3])
        if kind == "door":
            pts += [(*at(s, 0.0), wall), (*at(s, dep), "wood"), (*at(s + w, dep), wall)]
        elif kind == "bay":
            pts += [(*at(s, 0.0), wall), (*at(s, dep), f[4]), (*at(s + w, dep), wall)]
        elif kind == "room":
            rw, rd, window = float(f[4]), float(f[5]), f[6]
            a = s - (rw - w) / 2
            pts += [(*at(s, 0.0), wall), (*at(s, dep), wall), (*at(a, dep), wall), (*at(a, dep + rd), wall),
                    (*at(a + 0.5, dep + rd), window), (*at(a + rw - 0.5, dep + rd), wall),
                    (*at(a + rw, dep + rd), wall), (*at(a + rw, dep), wall), (*at(s + w, dep), wall)]
        else:
            raise ValueError(f"unknown wall feature {kind!r}")
        pts.append((*at(s + w, 0.0), wall))
    return pts


def _residents_doors(rng, s0: float, s1: float, pitch: float, keep_out: list[tuple[float, float]] = ()) -> list:
    """The features of a wall lined with residents' rooms from ``s0`` to ``s1`` (metres along the wall), one
    every ``pitch`` m, none within ``keep_out`` intervals: closed doors, open doors into rooms (their windows
    floor-length or not) and seating niches (:data:`P_ROOM_OPEN`, :data:`P_NICHE`, :data:`P_FLOOR_WINDOW`)."""
    out = []
    a = s0 + float(rng.uniform(0.0, 0.5 * pitch))      # where the first room's frontage begins
    while a + pitch <= s1:
        s = a + 0.5 * (pitch - DOOR_W)                   # its door, in the middle of the frontage
        if not any(a < hi + 0.2 and a + pitch > lo - 0.2 for lo, hi in keep_out):
            dep = float(rng.uniform(*DOOR_DEPTH))
            u = float(rng.random())
            if u < P_ROOM_OPEN:
                window = "glass" if rng.random() < P_FLOOR_WINDOW else "painted_wall"
                out.append(("room", s, DOOR_W, dep, pitch - 0.2, float(rng.uniform(*ROOM_DEPTH)), window))
            elif u < P_ROOM_OPEN + P_NICHE:
                w = float(rng.uniform(1.6, min(2.4, pitch - 0.6)))
                c = s + DOOR_W / 2
                out.append(("bay", c - w / 2, w, float(rng.uniform(0.8, 1.4)), "painted_wall"))
            else:
                out.append(("door", s, DOOR_W, dep))
        a += pitch
    return out


def _outline(*walls: list[tuple[float, float, str]]) -> tuple[tuple, tuple]:
    """A boundary and its edge materials from walls in counter-clockwise order (:func:`_wall`)."""
    pts = [v for w in walls for v in w]
    return tuple((x, y) for x, y, _ in pts), tuple(m for _, _, m in pts)


def _niches(features: list, wall_p, wall_q, margin: float = 0.3) -> list[tuple[float, float, float, float]]:
    """Boxes (xmin, ymin, xmax, ymax) inside the seating niches of one axis-aligned wall's features."""
    p_, q_ = np.asarray(wall_p, float), np.asarray(wall_q, float)
    u = (q_ - p_) / np.hypot(*(q_ - p_))
    out_n = np.array([u[1], -u[0]])
    boxes = []
    for f in features:
        if f[0] == "bay" and f[4] == "painted_wall":
            s, w, dep = f[1], f[2], f[3]
            c1 = p_ + (s + margin) * u + 0.3 * out_n
            c2 = p_ + (s + w - margin) * u + (dep - 0.3) * out_n
            boxes.append((float(min(c1[0], c2[0])), float(min(c1[1], c2[1])), float(max(c1[0], c2[0])),
                          float(max(c1[1], c2[1]))))
    return boxes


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
            # (in the first of the standing places, in a random order, that has room; else walking)
            start = sp.place_any(stand_boxes, r) if walking_person and rng.random() < 0.3 and stand_boxes else None
            if start is not None:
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


def _window_front(rng, s0: float, s1: float, door: bool = True, floor: float = P_FLOOR_WINDOW) -> list[tuple]:
    """Panel features of an outer wall from ``s0`` to ``s1`` metres along it: window units
    (:data:`PANE_W`) between piers (:data:`PIER_W`), each floor-length (glass at 37 cm) with probability
    ``floor``, else above a parapet (wall at 37 cm); with ``door``, one unit is a glass door."""
    out, s = [], s0
    units = []
    while True:
        w = float(rng.uniform(*PANE_W))
        if s + w > s1:
            break
        units.append((s, w))
        s += w + float(rng.uniform(*PIER_W))
    k_door = int(rng.integers(len(units))) if door and units else -1
    for k, (s, w) in enumerate(units):
        if k == k_door or rng.random() < floor:
            out.append(("panel", s, w, "glass"))
    return out


def _preset_care_aisle(rng, n):
    W = float(rng.uniform(*CORRIDOR_W))
    # the corridor: 9-16 m west of the lounge, 16-40 m east of it (a care unit's wing: assumption)
    x0 = -float(rng.uniform(5.0, 8.0))                   # the west end
    east_len = float(rng.uniform(16.0, 40.0))
    # a lounge off the corridor's south side, where the robot is parked: a bay lw x ld glazed on its three
    # outer walls, a conservatory onto the garden (a care unit's sitting area; assumption: 5-8 m x 4-6 m)
    lw, ld = float(rng.uniform(5.0, 8.0)), float(rng.uniform(4.0, 6.0))
    lx = float(rng.uniform(x0 + 4.0, x0 + 8.0))
    x1 = lx + lw + east_len
    pitch = float(rng.uniform(*ROOM_PITCH))
    reach = min(x1 - 1.0, lx + lw + 30.0)                # rooms beyond the range are never seen
    # the bottom wall runs west to east (s = x - x0), the top wall east to west (s = x1 - x)
    bottom = _residents_doors(rng, 0.8, reach - x0, pitch, [(lx - x0 - 1.0, lx + lw - x0 + 1.0)])
    top = _residents_doors(rng, x1 - reach, x1 - x0 - 0.8, pitch)
    sw, se, ne, nw = (x0, -W / 2), (x1, -W / 2), (x1, W / 2), (x0, W / 2)
    # the end walls: a glass door to the garden in the west one, an emergency exit (glass) or a window above a
    # parapet in the east one
    gw = float(rng.uniform(1.2, 1.8))
    west_end = [("panel", (W - gw) / 2, gw, "glass")]
    east_end = [("panel", (W - gw) / 2, gw, "glass")] if rng.random() < 0.4 else []
    # the bottom wall in two parts, west and east of the lounge
    yb = -W / 2 - ld                                     # the lounge's back wall: windows and a garden door
    boundary, mats = _outline(_wall(sw, (lx, -W / 2), [f for f in bottom if f[1] < lx - x0]),
                              _wall((lx, -W / 2), (lx, yb), _window_front(rng, 0.5, ld - 0.5, door=False)),
                              _wall((lx, yb), (lx + lw, yb), _window_front(rng, 0.5, lw - 0.5)),
                              _wall((lx + lw, yb), (lx + lw, -W / 2), _window_front(rng, 0.5, ld - 0.5, door=False)),
                              _wall((lx + lw, -W / 2), se, [(f[0], f[1] - (lx + lw - x0), *f[2:])
                                                            for f in bottom if f[1] > lx + lw - x0]),
                              _wall(se, ne, east_end), _wall(ne, nw, top), _wall(nw, sw, west_end))
    lbox = (lx + 0.6, yb + 0.6, lx + lw - 0.6, -W / 2 - 0.3)
    # in the lounge: two armchairs (dark upholstery) and a low table (its legs) by the back wall
    tx, ty = lx + lw / 2, yb + 0.8
    circles = [(float(rng.uniform(x0 + 1.0, x0 + 3.0)), W / 2 - 0.35, 0.25)]          # a planter
    cmat = ["dark_furniture"] + ["wood"] * 4
    circles += _furniture_legs(tx, ty, 0.9, 0.6, TABLE_LEG)
    polys = (tuple(map(tuple, box(lx + 0.5, ty, 0.8, 0.8))), tuple(map(tuple, box(lx + lw - 0.5, ty, 0.8, 0.8))))
    mp = MapSpec(boundary=boundary, boundary_material=mats, polygons=polys,
                 polygon_materials=("dark_furniture", "dark_furniture"),
                 circles=tuple(circles), circle_materials=tuple(cmat))
    m = mp.build()
    sp = Spawner(m, rng)
    # the robot at the lounge's mouth, looking out along the corridor at 17-46 deg to its axis, mostly
    # toward the corridor's longer, eastern part
    rx, ry = float(rng.uniform(lx + 1.5, lx + lw - 1.5)), float(rng.uniform(-W / 2 - 0.5, -W / 2 + 0.3))
    east = rng.random() < 0.85
    robot = _robot(rng, (rx, ry, (0.0 if east else math.pi) + (1 if east else -1) * float(rng.uniform(0.3, 0.8))),
                   [(rx + float(rng.choice([-1.0, 1.0])) * float(rng.uniform(3.0, 6.0)), 0.0)])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    # people come and go along the corridor and sit or stand in the lounge
    regions = (Region("west", (x0 + 0.8, -W / 2 + 0.5, x0 + 2.5, W / 2 - 0.5)),
               Region("middle", (lx, -W / 2 + 0.5, lx + lw, W / 2 - 0.5)),
               Region("east", (lx + lw + 4.0, -W / 2 + 0.5, lx + lw + 14.0, W / 2 - 0.5)),
               Region("lounge", lbox))
    walk = [(x0 + 1.0, -W / 2, lx + lw + 14.0, W / 2), lbox]
    stand = [(x0 + 1.0, W / 2 - 0.7, lx + lw + 10.0, W / 2 - 0.3), lbox]
    niches = [b for b in _niches(bottom, sw, se) + _niches(top, ne, nw) if b[0] < lx + lw + 12.0]
    stand += niches
    cycles = [("west", "east"), ("east", "west"), ("middle", "west", "east"), ("west", "middle"),
              ("lounge", "east", "west")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles, parked_boxes=niches + [lbox])
    return (f"a care-home corridor {x1 - x0:.0f} m x {W:.1f} m lined with residents' rooms (some open), glass "
            "doors at its ends, and a glazed lounge off it where the robot stands"), mp, regions, peds, robot


def _preset_care_dayroom(rng, n):
    # the day and dining room of a care home of 60-100 residents, about 2 m^2 each (assumption)
    Wr, D = float(rng.uniform(12.0, 20.0)), float(rng.uniform(9.0, 13.0))
    Wc = float(rng.uniform(*CORRIDOR_W))                 # the corridor south of the room
    # the robot stands by the west or the east wall (below); the opening between room and corridor lies
    # on its side of the room
    west = rng.random() < 0.5
    ox0 = float(rng.uniform(1.5, 3.0))
    ox1 = ox0 + float(rng.uniform(2.4, 3.5))
    if not west:
        ox0, ox1 = Wr - ox1, Wr - ox0
    # (seen from the room only through the opening, the corridor's parts further than about 10 m from it
    # never show; it ends 10-16 m beyond the room on either side)
    cw, ce = -float(rng.uniform(10.0, 16.0)), Wr + float(rng.uniform(10.0, 16.0))
    pitch = float(rng.uniform(*ROOM_PITCH))
    # outline: the corridor (y in [-Wc, 0], x in [cw, ce]) and the room (x in [0, Wr], y in [0, D]) above it,
    # residents' rooms along the corridor; the room's north side is a glass front onto the garden
    south = _residents_doors(rng, 1.0, ce - cw - 1.0, pitch)
    north_e = _residents_doors(rng, 0.5, ce - Wr - 0.5, pitch)                        # east of the room
    north_w = _residents_doors(rng, 0.5, -cw - 0.5, pitch)                            # west of the room
    front = _window_front(rng, 1.0, Wr - 1.0, floor=0.6)            # most of them floor-length
    boundary, mats = _outline(_wall((cw, -Wc), (ce, -Wc), south), _wall((ce, -Wc), (ce, 0.0), []),
                              _wall((ce, 0.0), (Wr, 0.0), north_e), _wall((Wr, 0.0), (Wr, D), []),
                              _wall((Wr, D), (0.0, D), front), _wall((0.0, D), (0.0, 0.0), []),
                              _wall((0.0, 0.0), (cw, 0.0), north_w), _wall((cw, 0.0), (cw, -Wc), []))
    # the wall between room and corridor, with the opening, as segments (the outline is open there)
    segs = [(0.0, 0.0, ox0, 0.0), (ox1, 0.0, Wr, 0.0)]
    # furniture seen at 37 cm: table and chair legs, armchairs and a cabinet
    circles, cmat = [], []
    tables = []
    for k in range(int(Wr * D / 25.0)):
        tx = float(rng.uniform(3.0, Wr - 3.0))
        ty = float(rng.uniform(D * 0.4, D - 1.6))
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
    cx = Wr - 0.6 if west else 0.1                       # a cabinet, by the wall across from the robot
    polys.append(((cx, 1.0), (cx + 0.5, 1.0), (cx + 0.5, 2.6), (cx, 2.6)))
    mp = MapSpec(boundary=boundary, boundary_material=mats, segments=tuple(segs),
                 polygons=tuple(polys), polygon_materials=("dark_furniture", "wood"),
                 circles=tuple(circles), circle_materials=tuple(cmat))
    m = mp.build()
    # the robot by the west or the east wall, looking across the room (the glass front to one side); the
    # residents sit and walk in the part of the room within about 8 m of its wall
    rx, ry = float(rng.uniform(0.8, 1.4)), float(rng.uniform(1.5, D * 0.6))
    rx = rx if west else Wr - rx
    # (turned up to 0.6 rad away from the glass front, or 0.2 rad toward it)
    heading = (0.0 if west else math.pi) + (-1.0 if west else 1.0) * float(rng.uniform(-0.2, 0.6))
    room = (0.8, 0.8, min(Wr - 0.8, 8.5), D - 2.0) if west else (max(0.8, Wr - 8.5), 0.8, Wr - 0.8, D - 2.0)
    regions = (Region("room", room),
               Region("door", (ox0 + 0.3, -Wc + 0.5, ox1 - 0.3, -0.5)),
               # the corridor beyond the room on the robot's side, where the people who leave go
               Region("corridor", (-9.0, -Wc + 0.5, -4.0, -0.5) if west else (Wr + 4.0, -Wc + 0.5, Wr + 9.0, -0.5)))
    sp = Spawner(m, rng)
    stop = (rx + (1.0 if west else -1.0) * float(rng.uniform(2.5, 5.0)), float(rng.uniform(1.5, D * 0.5)))
    robot = _robot(rng, (rx, ry, heading), [stop])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    # residents sit at the tables and by the windows (a strip along the glass front, on the robot's side)
    window = (room[0], D - 2.2, room[2], D - 1.1)
    parked = [(tx - 1.3, ty - 1.3, tx + 1.3, ty + 1.3) for tx, ty in tables] + [window]
    # most of them stay in the room (the corridor lies behind its wall, out of the robot's sight)
    walk = [room, room, (-6.0, -Wc + 0.4, Wr / 2, -0.4) if west else (Wr / 2, -Wc + 0.4, Wr + 6.0, -0.4)]
    stand = [room, window]
    cycles = [("room", "door", "corridor"), ("room", "room", "door"), ("room", "room")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles, parked_boxes=parked or None)
    return (f"a {Wr:.0f} m x {D:.0f} m day room with {len(tables)} tables and a glass front, opening onto a "
            "corridor lined with residents' rooms"), mp, regions, peds, robot


def _preset_care_junction(rng, n):
    We, Wn = float(rng.uniform(*CORRIDOR_W)), float(rng.uniform(*CORRIDOR_W))
    # the hall where the corridors meet, with the elevators (assumption: a foyer of 9-13 m x 7-10 m)
    hx, hs, hn = float(rng.uniform(4.5, 6.5)), float(rng.uniform(3.5, 5.0)), float(rng.uniform(3.5, 5.0))
    # the corridors leaving it: west and east 10-24 m long, ending in a wall (from the hall's far side most of
    # it lies beyond the range), north 10-17 m, ending in a glass door (assumption)
    xw, xe = -hx - float(rng.uniform(10.0, 24.0)), hx + float(rng.uniform(10.0, 24.0))
    yn = hn + float(rng.uniform(10.0, 17.0))
    pitch = float(rng.uniform(*ROOM_PITCH))
    a, b = -Wn / 2, Wn / 2
    # the elevators: two steel doors in the hall's south wall
    ex = float(rng.uniform(-hx + 1.0, hx - 3.6))
    south = [("panel", ex + hx, 1.1, "steel"), ("panel", ex + hx + 1.5, 1.1, "steel")]
    # the main entrance: glass doors in the same wall, on the wider side of the elevators
    gw = float(rng.uniform(1.6, 2.4))
    left, right = ex + hx, hx - ex - 2.6                  # wall to the west and east of the elevators
    if left >= right:
        south.insert(0, ("panel", float(rng.uniform(0.3, left - gw - 0.3)), gw, "glass"))
    else:
        south.append(("panel", ex + hx + 2.6 + float(rng.uniform(0.3, right - gw - 0.3)), gw, "glass"))
    w_s = _residents_doors(rng, max(0.5, -xw - hx - 28.0), -xw - hx - 0.5, pitch)   # west corridor, south wall
    e_s = _residents_doors(rng, 0.5, min(xe - hx - 0.5, 28.0), pitch)
    e_n = _residents_doors(rng, max(0.5, xe - hx - 28.0), xe - hx - 0.5, pitch)
    w_n = _residents_doors(rng, 0.5, min(-xw - hx - 0.5, 28.0), pitch)
    # (the north corridor's rooms begin beyond those of the west and east corridors, which reach past the hall)
    n0 = max(0.5, We / 2 + DOOR_DEPTH[1] + ROOM_DEPTH[1] + 0.3 - hn)
    n_e = _residents_doors(rng, n0, yn - hn - 0.5, pitch)
    n_w = _residents_doors(rng, n0, yn - hn - 0.5, pitch)
    boundary, mats = _outline(
        _wall((xw, -We / 2), (-hx, -We / 2), w_s), _wall((-hx, -We / 2), (-hx, -hs), []),
        _wall((-hx, -hs), (hx, -hs), south), _wall((hx, -hs), (hx, -We / 2), []),
        _wall((hx, -We / 2), (xe, -We / 2), e_s), _wall((xe, -We / 2), (xe, We / 2), []),
        _wall((xe, We / 2), (hx, We / 2), e_n), _wall((hx, We / 2), (hx, hn), []),
        _wall((hx, hn), (b, hn), []), _wall((b, hn), (b, yn), n_e), _wall((b, yn), (a, yn), [], "glass"),
        _wall((a, yn), (a, hn), n_w), _wall((a, hn), (-hx, hn), []), _wall((-hx, hn), (-hx, We / 2), []),
        _wall((-hx, We / 2), (xw, We / 2), w_n), _wall((xw, We / 2), (xw, -We / 2), []))
    # a bench by the elevators, two planters in the hall's corners
    bx = hx - 0.6 if ex < 0 else -hx + 0.3
    polys = (((bx, -hs + 0.8), (bx + 0.3, -hs + 0.8), (bx + 0.3, -hs + 2.4), (bx, -hs + 2.4)),)
    circles = ((-hx + 0.5, hn - 0.5, 0.25), (hx - 0.5, hn - 0.5, 0.25))
    mp = MapSpec(boundary=boundary, boundary_material=mats, polygons=polys, polygon_materials=("dark_furniture",),
                 circles=circles, circle_materials=("dark_furniture", "dark_furniture"))
    m = mp.build()
    regions = (Region("west", (-14.0, -We / 2 + 0.4, -7.0, We / 2 - 0.4)),
               Region("east", (7.0, -We / 2 + 0.4, 14.0, We / 2 - 0.4)),
               Region("north", (a + 0.4, hn + 2.0, b - 0.4, hn + 7.0)),
               Region("lobby", (ex, -hs + 0.6, ex + 2.6, -hs + 1.6)),
               Region("hall", (-hx + 1.0, -hs + 1.0, hx - 1.0, hn - 1.0)))
    sp = Spawner(m, rng)
    side = float(rng.choice([-1.0, 1.0]))
    rx, ry = side * float(rng.uniform(1.5, hx - 1.0)), float(rng.uniform(-hs + 1.0, -We / 2))
    robot = _robot(rng, (rx, ry, float(math.pi if side > 0 else 0.0) + float(rng.uniform(-0.6, 0.6))),
                   [(-side * float(rng.uniform(1.0, hx - 1.5)), float(rng.uniform(-We / 2, hn - 1.5)))])
    sp.taken.append((np.array([rx, ry]), robot.radius + 0.8))
    walk = [(-13.0, -We / 2, 13.0, We / 2), (a, We / 2, b, hn + 7.0), (-hx, -hs, hx, hn)]
    stand = [(-hx + 0.4, hn - 1.0, hx - 0.4, hn - 0.4), (-hx + 0.4, -hs + 0.4, hx - 0.4, -hs + 1.0)]
    cycles = [("west", "east"), ("east", "west"), ("north", "lobby"), ("lobby", "west"), ("east", "north"),
              ("hall", "west"), ("hall", "north")]
    peds = _agents(sp, rng, _classes(rng, n), walk, stand, cycles,
                   parked_boxes=[(-hx + 0.6, -hs + 0.6, hx - 0.6, -We / 2 - 0.3)])
    return ("a hall with the elevators and the entrance where three corridors lined with residents' rooms meet, "
            "the north one ending in a glass door"), mp, regions, peds, robot


#: name -> (preset function, default number of agents)
CARE_PRESETS: dict[str, tuple[Callable, int]] = {
    "care_aisle": (_preset_care_aisle, 4),
    "care_dayroom": (_preset_care_dayroom, 4),
    "care_junction": (_preset_care_junction, 4),
}
