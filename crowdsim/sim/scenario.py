"""Scenarios: the map, the pedestrians and the robot of one simulation, as frozen dataclasses.

A scenario comes from a preset (:func:`make_scenario`, randomised from a seed) or from a TOML or JSON file
(:func:`load_scenario`; examples in ``crowdsim/scenes/scenarios/``). File layout (every key optional unless noted)::

    name = "lobby"
    description = "..."
    [map]
    boundary = [[x, y], ...]            # outer outline; free space is inside (its edges are walls)
    segments = [[x1, y1, x2, y2], ...]  # thin walls
    polygons = [[[x, y], ...], ...]     # solid obstacles
    circles  = [[x, y, r], ...]         # pillars
    bounds   = [xmin, ymin, xmax, ymax] # default: bounding box of the walls (required for a map without walls)
    material = "painted_wall"           # what every wall, obstacle and pillar is made of (crowdsim.sensor.materials)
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
    [social]                            # optional overrides of crowdsim.sim.crowd.SocialForceParams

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
nearest the middle of the map (:func:`free_robot_start`). The files shipped in ``crowdsim/scenes/scenarios/``
(:func:`example_scenarios`: ``lobby``, ``care_aisle``) can be used by name wherever a preset can.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from crowdsim.sim.crowd import SocialForceParams
from crowdsim.errors import ScenarioError, not_text
from detector.data.labels import AgentClass
from crowdsim.sim.maps import Map
from crowdsim.sim.spawn import Point, Spawner, walking_speed
from crowdsim.sensor.materials import DEFAULT_WALL, MATERIALS, ROBOT_BODY, Material, material_from_dict

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

CLASS_NAMES = {"person": AgentClass.PERSON, "walker": AgentClass.WALKER, "wheelchair": AgentClass.WHEELCHAIR}
DEFAULT_RADIUS = {AgentClass.PERSON: 0.25, AgentClass.WALKER: 0.5, AgentClass.WHEELCHAIR: 0.5}
CONTROLLERS = ("parked", "waypoints")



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
    """Static geometry (see :class:`crowdsim.sim.maps.Map`)."""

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
    materials: tuple[Material, ...] = ()     # the scene's own materials, beside crowdsim.sensor.materials.MATERIALS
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
        """The :class:`~crowdsim.sim.maps.Map` (built once per scenario)."""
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
        sp = Spawner(self.build_map(), rng)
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
                extra.append(PedestrianSpec(start=start, regions=regs, speed=walking_speed(rng)))
            else:
                goal = sp.free_point(whole, 0.3)
                extra.append(PedestrianSpec(start=start, goal=goal, speed=walking_speed(rng)))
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
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read scenario file: {e}") from None
    except UnicodeDecodeError as e:             # a binary or mis-encoded file: TOML and JSON are UTF-8
        raise not_text(path, e) from None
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
