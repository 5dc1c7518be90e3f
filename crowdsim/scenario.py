"""Scenarios: the map, the pedestrians and the robot of one simulation, as frozen dataclasses.

A scenario comes from a preset (:func:`make_scenario`, randomised from a seed) or from a TOML or JSON file
(:func:`load_scenario`; examples in ``crowdsim/scenarios/``). File layout (every key optional unless noted)::

    name = "lobby"
    description = "..."
    [map]
    boundary = [[x, y], ...]            # outer outline; free space is inside (its edges are walls)
    segments = [[x1, y1, x2, y2], ...]  # thin walls
    polygons = [[[x, y], ...], ...]     # solid obstacles
    circles  = [[x, y, r], ...]         # pillars
    bounds   = [xmin, ymin, xmax, ymax] # default: bounding box of the walls (required for a map without walls)
    material = "painted_wall"           # what every wall, obstacle and pillar is made of (crowdsim.materials)
    boundary_material = "painted_wall"  # or one per boundary edge; and per element: one name per segment,
                                        # polygon, circle:
    segment_materials = ["glass", ...]
    polygon_materials = [...]
    circle_materials = [...]
    [materials.frosted_glass]           # a scene's own materials
    reflectivity = 0.02                 # diffuse reflectance at 905 nm
    transparent = false                 # true: passes the beam (glass)
    [[regions]]                         # named boxes that random goals are drawn from
    name = "west"
    box = [xmin, ymin, xmax, ymax]
    [robot]
    start = [x, y, theta]
    controller = "parked"               # or "waypoints"
    goal = [x, y]                       # or waypoints = [[x, y], ...]; loop = false
    radius, max_speed, max_turn_rate, max_accel, max_angular_accel, cruise_speed
    scanner_offset = [x, y, yaw]        # the laser on the base: x forward, y left
    dwell = 0.0                         # seconds the robot stands at each waypoint before driving on
    material = "robot_shell"            # what another scanner would see of it (its own laser never does)
    [[pedestrians]]
    start = [x, y]                      # required
    goal = [x, y]                       # or waypoints = [[x, y], ...], loop = true; or regions = ["west", "east"]
    speed = 1.34                        # preferred speed, m/s
    standing = false
    class = "person"                    # "person" | "walker" | "wheelchair"
    group = 0                           # optional group id (walking members stay together)
    radius = 0.25                       # collider; default by class: 0.25 / 0.5 / 0.5
    heading = 0.0                       # initial heading, rad (default: toward the first target)
    legs = "jeans"                      # material of the shins at scanner height (default: drawn per person)
    [social]                            # optional overrides of crowdsim.crowd.SocialForceParams

Route of a walking pedestrian: its waypoints in order (``goal`` is a route of one point). At the end of the
route it starts again from the first waypoint when ``loop`` is true (a single goal then alternates with the
start point), otherwise it continues with its regions if it has any, or stands at the last waypoint.
With regions only, each goal is a random free point of the next region, cycling through the list (presets
use this: a new random goal whenever one is reached). Goals behind walls are reached by a planned path.

Validation (on construction, so also for files): unknown keys, wrong types, NaN/inf, negative or zero sizes,
a pedestrian or the robot spawning inside a wall (closer to one than its radius) or overlapping another,
waypoints inside obstacles and unknown region names raise :class:`~crowdsim.errors.ScenarioError` (a
ValueError) naming the file and the field, e.g. ``scenes/lobby.toml: pedestrians[3].start = (1.0, 2.0): ...``.

A file without a ``[robot]`` table, or whose robot has no ``start``, gets a parked robot at the free point
nearest the middle of the map (:func:`free_robot_start`). The files shipped in ``crowdsim/scenarios/``
(:func:`example_scenarios`: ``lobby``, ``care_aisle``) can be used by name wherever a preset can.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from crowdsim.care import CARE_PRESETS
from crowdsim.crowd import SocialForceParams
from crowdsim.errors import ScenarioError
from crowdsim.ground_truth import AgentClass
from crowdsim.maps import Map, rectangle
from crowdsim.materials import DEFAULT_WALL, MATERIALS, ROBOT_BODY, Material, material_from_dict

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

CLASS_NAMES = {"person": AgentClass.PERSON, "walker": AgentClass.WALKER, "wheelchair": AgentClass.WHEELCHAIR}
DEFAULT_RADIUS = {AgentClass.PERSON: 0.25, AgentClass.WALKER: 0.5, AgentClass.WHEELCHAIR: 0.5}
CONTROLLERS = ("parked", "waypoints")

Point = tuple[float, float]


class _Bad(ScenarioError):
    """A validation error with its field path, before the source is prefixed."""


def _fail(path: str, value: Any, why: str) -> None:
    raise _Bad(f"{path} = {value!r}: {why}")


def _num(path: str, v: Any, *, positive: bool = False, nonneg: bool = False, lo=None, hi=None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(path, v, "must be a number")
    x = float(v)
    if not math.isfinite(x):
        _fail(path, v, "must be finite")
    if positive and x <= 0:
        _fail(path, v, "must be positive")
    if nonneg and x < 0:
        _fail(path, v, "must not be negative")
    if lo is not None and x < lo:
        _fail(path, v, f"must be at least {lo}")
    if hi is not None and x > hi:
        _fail(path, v, f"must be at most {hi}")
    return x


def _vec(path: str, v: Any, n: int) -> tuple[float, ...]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != n:
        _fail(path, v, f"must be a list of {n} numbers")
    return tuple(_num(path, x) for x in v)


def _vecs(path: str, v: Any, n: int) -> tuple[tuple[float, ...], ...]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
        _fail(path, v, f"must be a list of [{', '.join(['x'] * n)}] entries")
    return tuple(_vec(f"{path}[{k}]", p, n) for k, p in enumerate(v))


def _tuplify(v: Any) -> Any:
    """Lists -> tuples (recursively) and numpy scalars -> floats, so that specs compare and hash."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return tuple(_tuplify(x) for x in v)
    if isinstance(v, np.generic):
        return v.item()
    return v


def _coerce(obj: Any, names: tuple[str, ...]) -> None:
    for n in names:
        object.__setattr__(obj, n, _tuplify(getattr(obj, n)))


# --- specs -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapSpec:
    """Static geometry (see :class:`crowdsim.maps.Map`)."""

    segments: tuple[tuple[float, float, float, float], ...] = ()
    polygons: tuple[tuple[Point, ...], ...] = ()
    circles: tuple[tuple[float, float, float], ...] = ()
    boundary: tuple[Point, ...] | None = None
    bounds: tuple[float, float, float, float] | None = None
    material: str = DEFAULT_WALL                         # of everything not named below
    boundary_material: str | tuple[str, ...] | None = None   # one, or one per boundary edge
    segment_materials: tuple[str, ...] | None = None     # one per segment
    polygon_materials: tuple[str, ...] | None = None     # one per polygon
    circle_materials: tuple[str, ...] | None = None      # one per circle

    def __post_init__(self) -> None:
        _coerce(self, ("segments", "polygons", "circles", "boundary", "bounds", "segment_materials",
                       "polygon_materials", "circle_materials", "boundary_material"))

    def check(self, path: str = "map") -> None:
        _vecs(f"{path}.segments", self.segments, 4)
        for k, s in enumerate(self.segments):
            if s[0] == s[2] and s[1] == s[3]:
                _fail(f"{path}.segments[{k}]", s, "has zero length")
        if isinstance(self.polygons, (str, bytes)) or not hasattr(self.polygons, "__len__"):
            _fail(f"{path}.polygons", self.polygons, "must be a list of polygons")
        for k, poly in enumerate(self.polygons):
            pts = _vecs(f"{path}.polygons[{k}]", poly, 2)
            if len(pts) < 3:
                _fail(f"{path}.polygons[{k}]", poly, "needs at least 3 vertices")
        _vecs(f"{path}.circles", self.circles, 3)
        for k, c in enumerate(self.circles):
            _num(f"{path}.circles[{k}].r", c[2], positive=True)
        if self.boundary is not None:
            pts = _vecs(f"{path}.boundary", self.boundary, 2)
            if len(pts) < 3:
                _fail(f"{path}.boundary", self.boundary, "needs at least 3 vertices")
        if self.bounds is not None:
            b = _vec(f"{path}.bounds", self.bounds, 4)
            if not (b[0] < b[2] and b[1] < b[3]):
                _fail(f"{path}.bounds", self.bounds, "must be [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax")
        if self.bounds is None and not self.segments and not self.polygons and self.boundary is None \
                and not self.circles:
            _fail(f"{path}.bounds", None, "a map without walls needs bounds")

    def check_materials(self, known: Mapping[str, Material], path: str = "map") -> None:
        """Every material name is known (built in or the scenario's own) and each list has one per element."""
        def name(field_path: str, v: Any) -> None:
            if not isinstance(v, str) or v not in known:
                _fail(field_path, v, f"unknown material; known materials: {sorted(known)}")

        name(f"{path}.material", self.material)
        bm = self.boundary_material
        if isinstance(bm, str):
            name(f"{path}.boundary_material", bm)
        elif bm is not None:
            n = len(self.boundary or ())
            if isinstance(bm, bytes) or not hasattr(bm, "__len__") or len(bm) != n:
                _fail(f"{path}.boundary_material", bm, f"must be a material name or a list of {n}, one per "
                      "boundary edge (edge i runs from vertex i to vertex i + 1)")
            for k, v in enumerate(bm):
                name(f"{path}.boundary_material[{k}]", v)
        for field_name, items in (("segment", self.segments), ("polygon", self.polygons), ("circle", self.circles)):
            given = getattr(self, f"{field_name}_materials")
            if given is None:
                continue
            if isinstance(given, (str, bytes)) or not hasattr(given, "__len__") or len(given) != len(items):
                _fail(f"{path}.{field_name}_materials", given, f"must be a list of {len(items)} material names, "
                      f"one per {field_name}")
            for k, v in enumerate(given):
                name(f"{path}.{field_name}_materials[{k}]", v)

    def build(self, custom_materials: Mapping[str, Material] | None = None) -> Map:
        return Map.build(segments=[[s[0], s[1], s[2], s[3]] for s in self.segments], polygons=self.polygons,
                         circles=self.circles, bounds=self.bounds, boundary=self.boundary,
                         segment_materials=self.segment_materials, polygon_materials=self.polygon_materials,
                         circle_materials=self.circle_materials, boundary_material=self.boundary_material,
                         material=self.material, custom_materials=custom_materials)


@dataclass(frozen=True)
class Region:
    """A named axis-aligned box (xmin, ymin, xmax, ymax) that random goals are drawn from."""

    name: str
    box: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        _coerce(self, ("box",))

    def check(self, path: str) -> None:
        if not isinstance(self.name, str) or not self.name:
            _fail(f"{path}.name", self.name, "must be a non-empty string")
        b = _vec(f"{path}.box", self.box, 4)
        if not (b[0] < b[2] and b[1] < b[3]):
            _fail(f"{path}.box", self.box, "must be [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax")


@dataclass(frozen=True)
class PedestrianSpec:
    """One pedestrian (or aid user). Validated when assembled into a :class:`Scenario`."""

    start: Point
    goal: Point | None = None
    waypoints: tuple[Point, ...] = ()
    loop: bool = True
    regions: tuple[str, ...] = ()
    speed: float = 1.34
    standing: bool = False
    agent_class: AgentClass = AgentClass.PERSON
    group: int | None = None
    radius: float | None = None
    heading: float | None = None
    legs: str | None = None          # material of the shins at scanner height; None: drawn per person (CLOTHING)

    def __post_init__(self) -> None:
        _coerce(self, ("start", "goal", "waypoints", "regions"))
        if isinstance(self.agent_class, str) and self.agent_class in CLASS_NAMES:
            object.__setattr__(self, "agent_class", CLASS_NAMES[self.agent_class])
        elif isinstance(self.agent_class, (int, np.integer)) and not isinstance(self.agent_class, bool) \
                and int(self.agent_class) in AgentClass._value2member_map_:
            object.__setattr__(self, "agent_class", AgentClass(int(self.agent_class)))

    @property
    def collider_radius(self) -> float:
        return float(self.radius) if self.radius is not None else DEFAULT_RADIUS[self.agent_class]

    def route(self) -> tuple[Point, ...]:
        if self.waypoints:
            return self.waypoints
        return (self.goal,) if self.goal is not None else ()

    def check(self, path: str) -> None:
        _vec(f"{path}.start", self.start, 2)
        if self.goal is not None:
            _vec(f"{path}.goal", self.goal, 2)
        _vecs(f"{path}.waypoints", self.waypoints, 2)
        for name in ("loop", "standing"):
            if not isinstance(getattr(self, name), bool):
                _fail(f"{path}.{name}", getattr(self, name), "must be true or false")
        if not isinstance(self.regions, tuple) or not all(isinstance(r, str) for r in self.regions):
            _fail(f"{path}.regions", self.regions, "must be a list of region names")
        _num(f"{path}.speed", self.speed, positive=True, hi=3.0)
        if not isinstance(self.agent_class, AgentClass):
            _fail(f"{path}.class", self.agent_class, f"must be one of {sorted(CLASS_NAMES)}")
        if self.group is not None and (isinstance(self.group, bool) or not isinstance(self.group, int)
                                       or self.group < 0):
            _fail(f"{path}.group", self.group, "must be a non-negative integer")
        if self.radius is not None:
            _num(f"{path}.radius", self.radius, positive=True, hi=1.0)
        if self.heading is not None:
            _num(f"{path}.heading", self.heading)
        if not self.standing and not self.route() and not self.regions:
            _fail(f"{path}.goal", None, "a walking pedestrian needs a goal, waypoints or regions")


@dataclass(frozen=True)
class RobotSpec:
    """The robot: start pose, controller and limits. Validated when assembled into a :class:`Scenario`."""

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    controller: str = "parked"
    goal: Point | None = None
    waypoints: tuple[Point, ...] = ()
    loop: bool = False
    radius: float = 0.3
    max_speed: float = 1.0           # m/s
    max_turn_rate: float = 1.5       # rad/s
    max_accel: float = 1.0           # m/s^2
    max_angular_accel: float = 3.0   # rad/s^2
    cruise_speed: float = 0.6        # m/s, of the waypoint controller
    scanner_offset: tuple[float, float, float] = (0.2, 0.0, 0.0)
    dwell: float = 0.0               # s: the waypoint controller stands this long at each waypoint
    material: str = ROBOT_BODY       # what another scanner would see of the base (its own laser never does)

    def __post_init__(self) -> None:
        _coerce(self, ("start", "goal", "waypoints", "scanner_offset"))

    def route(self) -> tuple[Point, ...]:
        if self.waypoints:
            return self.waypoints
        return (self.goal,) if self.goal is not None else ()

    def check(self, path: str = "robot") -> None:
        _vec(f"{path}.start", self.start, 3)
        if self.controller not in CONTROLLERS:
            _fail(f"{path}.controller", self.controller, f"must be one of {list(CONTROLLERS)}")
        if self.goal is not None:
            _vec(f"{path}.goal", self.goal, 2)
        _vecs(f"{path}.waypoints", self.waypoints, 2)
        if not isinstance(self.loop, bool):
            _fail(f"{path}.loop", self.loop, "must be true or false")
        _num(f"{path}.radius", self.radius, positive=True, hi=2.0)
        for name in ("max_speed", "max_turn_rate", "max_accel", "max_angular_accel", "cruise_speed"):
            _num(f"{path}.{name}", getattr(self, name), positive=True, hi=20.0)
        _vec(f"{path}.scanner_offset", self.scanner_offset, 3)
        _num(f"{path}.dwell", self.dwell, nonneg=True, hi=3600.0)
        if self.controller == "waypoints" and not self.route():
            _fail(f"{path}.waypoints", self.waypoints, "the waypoints controller needs a goal or waypoints")


@dataclass(frozen=True)
class Scenario:
    """A complete, validated simulation set-up. ``source`` (the file, for messages) does not take part in ==."""

    name: str
    map: MapSpec
    pedestrians: tuple[PedestrianSpec, ...] = ()
    robot: RobotSpec = RobotSpec()
    regions: tuple[Region, ...] = ()
    social: SocialForceParams = SocialForceParams()
    description: str = ""
    materials: tuple[Material, ...] = ()     # the scene's own materials, beside crowdsim.materials.MATERIALS
    source: str = field(default="<scenario>", compare=False)
    _map: Map | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pedestrians", tuple(self.pedestrians))
        object.__setattr__(self, "regions", tuple(self.regions))
        object.__setattr__(self, "materials", tuple(self.materials))
        try:
            self._validate()
        except _Bad as e:
            raise ScenarioError(f"{self.source}: {e}") from None

    # --- validation ---------------------------------------------------------------------------
    def _validate(self) -> None:
        if not isinstance(self.name, str):
            _fail("name", self.name, "must be a string")
        if not isinstance(self.map, MapSpec):
            _fail("map", self.map, "must be a MapSpec")
        self.map.check("map")
        for k, mat in enumerate(self.materials):
            if not isinstance(mat, Material):
                _fail(f"materials[{k}]", mat, "must be a Material")
        known = self.known_materials
        self.map.check_materials(known, "map")
        m = self.map.build(known)
        object.__setattr__(self, "_map", m)
        names = set()
        for k, reg in enumerate(self.regions):
            reg.check(f"regions[{k}]")
            if reg.name in names:
                _fail(f"regions[{k}].name", reg.name, "is used twice")
            names.add(reg.name)
            b = reg.box
            gx, gy = np.meshgrid(np.linspace(b[0], b[2], 7), np.linspace(b[1], b[3], 7))
            if not m.contains_point(np.stack([gx.ravel(), gy.ravel()], 1), clearance=0.05).any():
                _fail(f"regions[{k}].box", reg.box, "contains no free space")
        self.robot.check("robot")
        if self.robot.material not in known:
            _fail("robot.material", self.robot.material, f"unknown material; known materials: {sorted(known)}")
        rs = self.robot
        starts, radii = [], []
        for i, ped in enumerate(self.pedestrians):
            path = f"pedestrians[{i}]"
            if not isinstance(ped, PedestrianSpec):
                _fail(path, ped, "must be a PedestrianSpec")
            ped.check(path)
            if ped.legs is not None and ped.legs not in known:
                _fail(f"{path}.legs", ped.legs, f"unknown material; known materials: {sorted(known)}")
            for k, r in enumerate(ped.regions):
                if r not in names:
                    _fail(f"{path}.regions[{k}]", r, f"no such region (regions: {sorted(names)})")
            r = ped.collider_radius
            p = np.array(ped.start, dtype=np.float64)
            if not m.contains_point(p, clearance=r)[0]:
                _fail(f"{path}.start", ped.start, f"is inside a wall or closer than its radius {r} m to one")
            if starts:
                d = np.hypot(*(np.array(starts) - p).T)
                j = int(np.argmin(d - np.array(radii)))
                if d[j] < radii[j] + r:
                    _fail(f"{path}.start", ped.start, f"overlaps pedestrians[{j}] (centres {d[j]:.3f} m apart, "
                          f"radii {radii[j]} + {r})")
            dr = math.hypot(p[0] - rs.start[0], p[1] - rs.start[1])
            if dr < rs.radius + r:
                _fail(f"{path}.start", ped.start, f"overlaps the robot (centres {dr:.3f} m apart)")
            self._check_points(m, f"{path}.goal", () if ped.goal is None else (ped.goal,), single=True)
            self._check_points(m, f"{path}.waypoints", ped.waypoints)
            starts.append(p)
            radii.append(r)
        if not m.contains_point(np.array(rs.start[:2]), clearance=rs.radius)[0]:
            _fail("robot.start", rs.start, f"is inside a wall or closer than its radius {rs.radius} m to one")
        self._check_points(m, "robot.goal", () if rs.goal is None else (rs.goal,), single=True)
        self._check_points(m, "robot.waypoints", rs.waypoints)

    @staticmethod
    def _check_points(m: Map, path: str, pts, single: bool = False) -> None:
        if not pts:
            return
        ok = m.contains_point(np.array(pts, dtype=np.float64), clearance=0.0)
        for k, good in enumerate(ok):
            if not good:
                _fail(path if single else f"{path}[{k}]", pts[k], "is outside the free space (inside a wall or "
                      "obstacle, or out of bounds)")

    # --- use ------------------------------------------------------------------------------------
    @property
    def known_materials(self) -> dict[str, Material]:
        """Built-in materials and the scene's own (which take precedence), by name."""
        return {**MATERIALS, **{m.name: m for m in self.materials}}

    def build_map(self) -> Map:
        """The :class:`~crowdsim.maps.Map` (built once per scenario)."""
        assert self._map is not None
        return self._map

    def region(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(name)

    def replace(self, **changes: Any) -> "Scenario":
        return dataclasses.replace(self, **changes)

    def with_pedestrians(self, n: int, seed: int = 0) -> "Scenario":
        """The same scenario with ``n`` pedestrians: the first ``n``, or all of them plus random walkers
        (free spawn points, goals from the scenario's regions or random free points), drawn from ``seed``."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ScenarioError(f"{self.source}: num_pedestrians = {n!r}: must be a non-negative integer")
        n = int(n)
        if n <= len(self.pedestrians):
            return self.replace(pedestrians=self.pedestrians[:n])
        rng = np.random.default_rng(seed)
        sp = _Spawner(self.build_map(), rng)
        sp.taken = [(np.array(p.start), p.collider_radius) for p in self.pedestrians]
        sp.taken.append((np.array(self.robot.start[:2]), self.robot.radius + 0.5))
        xmin, ymin, xmax, ymax = self.build_map().bounds
        whole = (xmin, ymin, xmax, ymax)
        names = tuple(r.name for r in self.regions)
        extra = []
        for _ in range(n - len(self.pedestrians)):
            start = sp.place(whole, 0.25)
            if names:
                regs = tuple(rng.permutation(names).tolist())
                extra.append(PedestrianSpec(start=start, regions=regs, speed=_speed(rng)))
            else:
                goal = sp.free_point(whole, 0.3)
                extra.append(PedestrianSpec(start=start, goal=goal, speed=_speed(rng)))
        return self.replace(pedestrians=self.pedestrians + tuple(extra))

    # --- files ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The file form (load_scenario(save_scenario(s)) == s)."""
        def pts(v):
            return [list(p) for p in v]

        mp: dict[str, Any] = {}
        if self.map.boundary is not None:
            mp["boundary"] = pts(self.map.boundary)
        if self.map.segments:
            mp["segments"] = pts(self.map.segments)
        if self.map.polygons:
            mp["polygons"] = [pts(p) for p in self.map.polygons]
        if self.map.circles:
            mp["circles"] = pts(self.map.circles)
        if self.map.bounds is not None:
            mp["bounds"] = list(self.map.bounds)
        if self.map.material != DEFAULT_WALL:
            mp["material"] = self.map.material
        for name in ("boundary_material", "segment_materials", "polygon_materials", "circle_materials"):
            v = getattr(self.map, name)
            if v is not None:
                mp[name] = v if isinstance(v, str) else list(v)
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["map"] = mp
        if self.materials:
            out["materials"] = {m.name: {"reflectivity": m.reflectivity, "transparent": m.transparent}
                                for m in self.materials}
        if self.regions:
            out["regions"] = [{"name": r.name, "box": list(r.box)} for r in self.regions]
        rb: dict[str, Any] = {}
        for f in dataclasses.fields(RobotSpec):
            v = getattr(self.robot, f.name)
            if v is None or (f.name == "waypoints" and not v):
                continue
            rb[f.name] = pts(v) if f.name == "waypoints" else (list(v) if isinstance(v, tuple) else v)
        out["robot"] = rb
        peds = []
        for p in self.pedestrians:
            d: dict[str, Any] = {"start": list(p.start)}
            if p.goal is not None:
                d["goal"] = list(p.goal)
            if p.waypoints:
                d["waypoints"] = pts(p.waypoints)
            d["loop"] = p.loop
            if p.regions:
                d["regions"] = list(p.regions)
            d["speed"] = p.speed
            d["standing"] = p.standing
            d["class"] = p.agent_class.name.lower()
            for name in ("group", "radius", "heading", "legs"):
                if getattr(p, name) is not None:
                    d[name] = getattr(p, name)
            peds.append(d)
        if peds:
            out["pedestrians"] = peds
        social = {f.name: getattr(self.social, f.name) for f in dataclasses.fields(SocialForceParams)
                  if getattr(self.social, f.name) != f.default}
        if social:
            out["social"] = social
        return out


# --- parsing -----------------------------------------------------------------------------------------
_TOP_KEYS = {"name", "description", "map", "regions", "pedestrians", "robot", "social", "materials"}
_MAP_KEYS = {f.name for f in dataclasses.fields(MapSpec)}
_REGION_KEYS = {"name", "box"}
_PED_KEYS = {"start", "goal", "waypoints", "loop", "regions", "speed", "standing", "class", "group", "radius",
             "heading", "legs"}
_ROBOT_KEYS = {f.name for f in dataclasses.fields(RobotSpec)}
_SOCIAL_KEYS = {f.name for f in dataclasses.fields(SocialForceParams)}


def _table(path: str, v: Any, known: set[str]) -> dict:
    if not isinstance(v, Mapping):
        _fail(path or "<top level>", v, "must be a table")
    unknown = sorted(set(v) - known)
    if unknown:
        where = path or "the top level"
        raise _Bad(f"unknown key(s) {unknown} in {where}; known keys: {sorted(known)}")
    return dict(v)


def _list(path: str, v: Any) -> list:
    if not isinstance(v, list):
        _fail(path, v, "must be a list")
    return v


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build a Scenario from its file form; errors name ``source`` and the field."""
    try:
        d = _table("", data, _TOP_KEYS)
        mp = _table("map", d.get("map", {}), _MAP_KEYS)
        map_spec = MapSpec(**mp)
        mats = d.get("materials", {})
        if not isinstance(mats, Mapping):
            _fail("materials", mats, "must be a table of [materials.<name>] tables")
        materials = []
        for mname, mdata in mats.items():
            try:
                materials.append(material_from_dict(str(mname), mdata))
            except ValueError as e:
                raise _Bad(str(e)) from None
        regions = []
        for k, r in enumerate(_list("regions", d.get("regions", []))):
            r = _table(f"regions[{k}]", r, _REGION_KEYS)
            if "name" not in r or "box" not in r:
                _fail(f"regions[{k}]", r, "needs a name and a box")
            regions.append(Region(name=r["name"], box=r["box"]))
        peds = []
        for i, p in enumerate(_list("pedestrians", d.get("pedestrians", []))):
            p = _table(f"pedestrians[{i}]", p, _PED_KEYS)
            if "start" not in p:
                _fail(f"pedestrians[{i}].start", None, "is required")
            if "class" in p:
                c = p.pop("class")
                if not isinstance(c, str) or c not in CLASS_NAMES:
                    _fail(f"pedestrians[{i}].class", c, f"must be one of {sorted(CLASS_NAMES)}")
                p["agent_class"] = CLASS_NAMES[c]
            peds.append(PedestrianSpec(**p))
        robot_kw = _table("robot", d.get("robot", {}), _ROBOT_KEYS)
        if "start" not in robot_kw:   # no robot given: park one where it fits, rather than at (0, 0) in a wall
            r = robot_kw.get("radius", RobotSpec.radius)
            ok = isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and 0 < r <= 2.0
            robot_kw["start"] = free_robot_start(map_spec, peds, float(r) if ok else RobotSpec.radius)
        robot = RobotSpec(**robot_kw)
        social_kw = _table("social", d.get("social", {}), _SOCIAL_KEYS)
        try:
            social = SocialForceParams(**social_kw)
        except ValueError as e:
            raise _Bad(str(e)) from None
        name = d.get("name", Path(source).stem if source != "<dict>" else "scenario")
        desc = d.get("description", "")
        if not isinstance(desc, str):
            _fail("description", desc, "must be a string")
    except _Bad as e:
        raise ScenarioError(f"{source}: {e}") from None
    return Scenario(name=name, map=map_spec, pedestrians=tuple(peds), robot=robot, regions=tuple(regions),
                    social=social, description=desc, materials=tuple(materials), source=source)


# by package, not __file__: benchmarks.perf_sim runs this module's source as a baseline, without a __file__
EXAMPLES_DIR = Path(str(importlib.resources.files("crowdsim").joinpath("scenarios")))


def example_scenarios() -> dict[str, Path]:
    """The scenario files shipped with crowdsim, by name (their file stem): ``{"lobby": .../lobby.toml, ...}``."""
    return {p.stem: p for p in sorted(EXAMPLES_DIR.glob("*.toml"))}


def free_robot_start(map_spec: MapSpec, pedestrians=(), radius: float = 0.3,
                     step: float = 0.25) -> tuple[float, float, float]:
    """A start pose ``(x, y, 0)`` for a robot a scenario file leaves out: the free point nearest the middle of
    the map's bounds, on a ``step`` grid, at least ``radius + 0.2`` m from every wall and clear of every
    pedestrian's start by 0.3 m. Deterministic. Where nothing fits (or the map is invalid), ``(0, 0, 0)``,
    which the scenario's validation then rejects with its usual message.
    """
    try:
        m = map_spec.build()
        xmin, ymin, xmax, ymax = (float(v) for v in m.bounds)
        peds = [(np.array(p.start, np.float64), p.collider_radius) for p in pedestrians]
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax, radius)) or radius <= 0:
            return (0.0, 0.0, 0.0)
        gx, gy = np.meshgrid(np.arange(xmin, xmax + 1e-9, step), np.arange(ymin, ymax + 1e-9, step))
        pts = np.stack([gx.ravel(), gy.ravel()], 1)
        if len(pts) > 400_000:
            return (0.0, 0.0, 0.0)
        ok = m.contains_point(pts, clearance=radius + 0.2)
        for c, r in peds:
            ok &= np.hypot(*(pts - c).T) >= radius + r + 0.3
    except (ScenarioError, ValueError, TypeError, KeyError, IndexError):
        return (0.0, 0.0, 0.0)
    if not ok.any():
        return (0.0, 0.0, 0.0)
    free = pts[ok]
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    x, y = free[int(np.argmin(np.hypot(*(free - centre).T)))]
    return (round(float(x), 6), round(float(y), 6), 0.0)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario from a ``.toml`` or ``.json`` file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read scenario file: {e}") from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ScenarioError(f"{path}: not a valid scenario file: {e}") from None
    return scenario_from_dict(data, source=str(path))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def to_toml(data: Mapping[str, Any]) -> str:
    """A small TOML writer for the scenario layout (scalars and lists, tables, arrays of tables)."""
    lines = []
    for k, v in data.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items() if not isinstance(vv, dict)]
            for kk, vv in v.items():
                if isinstance(vv, dict):          # [table.sub] (materials)
                    lines.append(f"\n[{k}.{kk}]")
                    lines += [f"{kkk} = {_toml_value(vvv)}" for kkk, vvv in vv.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def save_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write a scenario as ``.toml`` or ``.json`` (by suffix)."""
    path = Path(path)
    d = scenario.to_dict()
    path.write_text(json.dumps(d, indent=1) if path.suffix.lower() == ".json" else to_toml(d))


# --- presets -------------------------------------------------------------------------------------------
def _speed(rng: np.random.Generator, mean: float = 1.34, sd: float = 0.26, lo: float = 0.5,
           hi: float = 2.0) -> float:
    return float(np.clip(rng.normal(mean, sd), lo, hi))


class _Spawner:
    """Rejection sampling of non-overlapping, wall-clear points."""

    def __init__(self, m: Map, rng: np.random.Generator) -> None:
        self.m, self.rng = m, rng
        self.taken: list[tuple[np.ndarray, float]] = []

    def free_point(self, b, clearance: float, tries: int = 400) -> Point:
        for _ in range(tries):
            p = np.array([self.rng.uniform(b[0], b[2]), self.rng.uniform(b[1], b[3])])
            if self.m.contains_point(p, clearance=clearance)[0]:
                return (float(p[0]), float(p[1]))
        raise ScenarioError(f"no free point with clearance {clearance} m in box {tuple(b)}")

    def place_any(self, boxes, r: float, tries: int = 300) -> Point | None:
        """Place in the first of ``boxes`` (in a random order) that has room, or None."""
        for k in self.rng.permutation(len(boxes)):
            try:
                return self.place(boxes[int(k)], r, tries=tries)
            except ValueError:
                continue
        return None

    def place(self, b, r: float, gap: float = 0.15, tries: int = 2000, near: np.ndarray | None = None,
              spread: float = 0.0) -> Point:
        for _ in range(tries):
            if near is not None:
                p = near + self.rng.normal(0.0, spread, 2)
            else:
                p = np.array([self.rng.uniform(b[0], b[2]), self.rng.uniform(b[1], b[3])])
            if not self.m.contains_point(p, clearance=r + 0.05)[0]:
                continue
            if all(np.hypot(*(q - p)) >= rq + r + gap for q, rq in self.taken):
                self.taken.append((p, r))
                return (float(p[0]), float(p[1]))
        raise ScenarioError(f"cannot place another agent of radius {r} m in box {tuple(b)}: the preset is full "
                         "(ask for fewer pedestrians)")


def _walkers(sp: _Spawner, rng, n: int, spawn_box, cycles: list[tuple[str, ...]], groups: bool = False,
             group_start: int = 0, speed=None) -> list[PedestrianSpec]:
    """n walking people spawned in spawn_box, each given one of the region cycles; some in groups of 2-3."""
    out, gid = [], group_start
    while len(out) < n:
        cyc = cycles[int(rng.integers(len(cycles)))]
        size = int(rng.choice([2, 2, 3])) if groups and rng.random() < 0.35 and n - len(out) >= 2 else 1
        size = min(size, n - len(out))
        v = speed(rng) if speed else _speed(rng)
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


def _standing(sp: _Spawner, rng, n: int, spawn_box, group_start: int = 0, cls=AgentClass.PERSON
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
    sp = _Spawner(m, rng)
    robot = RobotSpec(start=(0.0, 0.0, float(rng.uniform(-np.pi, np.pi))))
    sp.taken.append((np.zeros(2), robot.radius + 0.8))
    n_stand = int(round(0.2 * n))
    peds = _walkers(sp, rng, n - n_stand, regions[0].box, [("area",)]) + _standing(sp, rng, n_stand,
                                                                                    regions[0].box, 100)
    return "an open floor without walls: people wander between random goals", mp, regions, peds, robot


def _preset_corridor(rng, n):
    L, W = float(rng.uniform(20.0, 30.0)), float(rng.uniform(2.4, 4.0))
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(0.0, -W / 2, L, W / 2))))
    m = mp.build()
    regions = (Region("west", (0.4, -W / 2 + 0.4, 2.5, W / 2 - 0.4)),
               Region("east", (L - 2.5, -W / 2 + 0.4, L - 0.4, W / 2 - 0.4)))
    sp = _Spawner(m, rng)
    robot = RobotSpec(start=(1.5, 0.0, 0.0), controller="waypoints", waypoints=((L - 2.0, 0.0), (1.5, 0.0)),
                      loop=True)
    sp.taken.append((np.array([1.5, 0.0]), robot.radius + 1.0))
    n_stand = int(round(0.1 * n))
    peds = _walkers(sp, rng, n - n_stand, (0.4, -W / 2, L - 0.4, W / 2), [("east", "west"), ("west", "east")],
                    groups=True)
    peds += _standing(sp, rng, n_stand, (3.0, -W / 2, L - 3.0, W / 2), 100)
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
    sp = _Spawner(m, rng)
    ring = ((2.0, 2.0), (W - 2.0, 2.0), (W - 2.0, H - 2.2), (2.0, H - 2.2))
    robot = RobotSpec(start=(2.0, 2.0, 0.0), controller="waypoints", waypoints=ring, loop=True)
    sp.taken.append((np.array([2.0, 2.0]), robot.radius + 1.0))
    n_stand = int(round(0.25 * n))
    peds = _walkers(sp, rng, n - n_stand, regions[0].box, [("hall",)], groups=True)
    peds += _standing(sp, rng, n_stand, (1.0, 1.0, W - 1.0, H - 1.4), 100)
    return f"a {W:.1f} m x {H:.1f} m lobby with {len(pillars)} pillars and a desk", mp, regions, peds, robot


def _preset_crossing(rng, n):
    S = float(rng.uniform(14.0, 18.0))
    h = S / 2
    mp = MapSpec(boundary=tuple(map(tuple, rectangle(-h, -h, h, h))))
    m = mp.build()
    band = float(rng.uniform(2.0, 3.5))
    regions = (Region("west", (-h + 0.5, -band, -h + 2.0, band)), Region("east", (h - 2.0, -band, h - 0.5, band)),
               Region("south", (-band, -h + 0.5, band, -h + 2.0)), Region("north", (-band, h - 2.0, band, h - 0.5)))
    sp = _Spawner(m, rng)
    corner = -h + 1.5
    robot = RobotSpec(start=(corner, corner, math.pi / 4))
    sp.taken.append((np.array([corner, corner]), robot.radius + 1.0))
    na = n // 2
    peds = _walkers(sp, rng, na, (-h + 0.5, -band - 1, h - 0.5, band + 1), [("east", "west"), ("west", "east")],
                    groups=True)
    peds += _walkers(sp, rng, n - na, (-band - 1, -h + 0.5, band + 1, h - 0.5),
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
    sp = _Spawner(m, rng)
    ry = dy + (1.8 if dy < 0 else -1.8)
    robot = RobotSpec(start=(-2.5, ry, math.atan2(dy - ry, 2.5)))
    sp.taken.append((np.array([-2.5, ry]), robot.radius + 1.0))
    na = n // 2
    peds = _walkers(sp, rng, na, regions[0].box, [("right", "left")], groups=True)
    peds += _walkers(sp, rng, n - na, regions[1].box, [("left", "right")], groups=True, group_start=50)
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
    sp = _Spawner(m, rng)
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
    slow = lambda g: _speed(g, 0.9, 0.2, 0.5, 1.3)  # noqa: E731
    peds += _walkers(sp, rng, n_person, aisle_box, cycles, speed=slow)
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
    **CARE_PRESETS,            # the DROW-like care-facility family (crowdsim.care), crowdsim-generate's default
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
