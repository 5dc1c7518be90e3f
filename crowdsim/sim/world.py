"""The simulated world: pymunk physics for torsos, the robot and walls; numpy for crowd forces, legs and aids.

Every :meth:`World.step` advances one scan period of the scanner (0.08 s for DROW) in ``physics_dt``
sub-steps and returns the scan whose reference time (its middle beam) is the new ``world.time``, with its
exact :class:`~crowdsim.sensor.ground_truth.GroundTruth`.

Physics. Torsos are DYNAMIC pymunk circles with infinite moment; the robot is a dynamic circle driven through
its ``velocity_func`` (see :mod:`crowdsim.sim.robot`). Pedestrians are driven by their social-force target
velocity without a Python callback per body: once per sub-step every pedestrian's force is set, in one
``pymunk.batch`` call, to ``m (v_target - v) / dt``, so that chipmunk's own velocity integration (the default
``velocity_func``, called inside the step) produces exactly ``v_target``, which the contact solver of the
same step then corrects. This is the ``velocity_func`` route of STACK.md gotcha 3 (the velocity is never
overwritten from outside, so nobody is driven through a wall), at one batched call instead of one Python
callback per pedestrian (about 2 us each, 7x the cost of the batched step). Positions and velocities are
read back with one batch call too. Collision slop is 2 mm.

Time scales. Behaviour (each pedestrian's desired velocity, the social interaction forces, route decisions,
the robot's built-in controller, the gait) is evaluated once per scan period, like a real controller or a
crowd simulator's decision step; the relaxation toward the desired velocity (``(v_des - v) / tau``), the
speed limit, the robot's acceleration limits and the contact physics run at every physics sub-step.

Walls are zero-thickness static segments and circles; the legs and walking aids are not pymunk shapes at
all: they are numpy arrays (STACK.md recommendation) handed to the laser as moving circles.

Aid users (DROW classes). The collider is one circle of radius 0.5 m (the agent's centre in the ground
truth is its centre, the centre of the visible footprint, user plus aid); it encloses what the laser sees
of the agent to within 5 cm (the frame corners), so an aid never shows inside a wall or another agent by more:

- walker (rollator): four tubes of radius 0.015 m at the corners of a 0.65 m (along) x 0.60 m (across)
  rectangle from 0.21 m behind to 0.44 m ahead of the centre; the user walks with a normal gait (short
  steps), pelvis on the line of the rear tubes, between them, legs behind the frame.
- wheelchair (66 cm x 107 cm; footrests and push handles are not at scanner height): each big rear wheel
  (radius 0.30 m, axle 0.30 m high, 0.14 m behind the centre, wheel planes 0.30 m left and right) is seen at
  scanner height as a flat strip, the chord of the wheel at that height (0.58 m long at 0.37 m). The laser
  interface moves circles only, so each strip is a chain of circles of radius 0.015 m every 0.02 m
  (overlapping: no gaps, the surface is flat to 4 mm). Two front frame tubes (radius 0.012 m, 0.28 m ahead,
  0.22 m to each side) and the user's two shins (0.42 m ahead, 0.10 m to each side, fixed in the chair's
  frame) complete it.

The centre of a walking or standing person (no aid) is the midpoint of the two legs (SPEC section 2).

Randomness: ``rng`` (the scans' noise) and two private generators (crowd: per-person gait and leg sizes,
random goals; odometry noise) are spawned from ``seed``, so the crowd evolves the same whether or not
``sense`` is called in between steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.batch as pmb

from crowdsim.sim.crowd import Navigator, driving_accelerations, interaction_accelerations
from crowdsim.sim.gait import Gait, GaitParams, leg_radius_at
from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import NO_OBJECT, AgentClass, Part
from crowdsim.sim.maps import CAT_ROBOT, CAT_TORSO, CAT_WALL, Map
from crowdsim.sensor.materials import CLOTHING, WALKER_TUBES as WALKER_TUBE_MATERIAL, WHEELCHAIR_FRAME, WHEELCHAIR_TYRES, get_material
from crowdsim.sim.robot import ROBOT_COLLISION_TYPE, OdometryNoise, Robot
from crowdsim.sensor.scanner import PRESETS, ScannerSpec
from crowdsim.sensor.measurement import Scan, SweepGeometry, measure
from crowdsim.sim.scenario import PedestrianSpec, Scenario

TORSO_COLLISION_TYPE = 3
MASS = {AgentClass.PERSON: 70.0, AgentClass.WALKER: 80.0, AgentClass.WHEELCHAIR: 100.0}

# walking-aid geometry in the agent's body frame (x forward along the heading, y left), metres
WALKER_TUBES = np.array([[-0.21, 0.30], [-0.21, -0.30], [0.44, 0.30], [0.44, -0.30]])
WALKER_TUBE_RADIUS = 0.015
WALKER_PELVIS_OFFSET = -0.21
WHEEL_RADIUS, WHEEL_AXLE_X, WHEEL_AXLE_H, WHEEL_Y = 0.30, -0.14, 0.30, 0.30
WHEEL_BEAD_RADIUS, WHEEL_BEAD_SPACING = 0.015, 0.02
CHAIR_TUBES = np.array([[0.28, 0.22], [0.28, -0.22]])
CHAIR_TUBE_RADIUS = 0.012
SEATED_SHINS = np.array([[0.42, 0.10], [0.42, -0.10]])   # left, right
_PERP = np.array([-1.0, 1.0])    # (x, y)[::-1] * _PERP = (-y, x): a vector turned by +90 degrees


def aid_circles(cls: AgentClass, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The aid's circles at scanner ``height`` in the body frame: centres (n,2), radii (n,) and reflectivities
    (n,): walker tubes anodised aluminium; a wheelchair's frame tubes steel, the wheel's chord at scanner
    height its steel push rim and spokes, with the black tyre at the chord's two ends."""
    if cls == AgentClass.WALKER:
        n = len(WALKER_TUBES)
        return WALKER_TUBES.copy(), np.full(n, WALKER_TUBE_RADIUS), np.full(n, get_material(WALKER_TUBE_MATERIAL).reflectivity)
    if cls == AgentClass.WHEELCHAIR:
        frame, tyre = get_material(WHEELCHAIR_FRAME).reflectivity, get_material(WHEELCHAIR_TYRES).reflectivity
        pts, rad, refl = [CHAIR_TUBES], [np.full(2, CHAIR_TUBE_RADIUS)], [np.full(2, frame)]
        dz = height - WHEEL_AXLE_H
        if abs(dz) < WHEEL_RADIUS:
            half = math.sqrt(WHEEL_RADIUS ** 2 - dz ** 2)
            n = int(math.ceil(2 * half / WHEEL_BEAD_SPACING)) + 1
            xs = WHEEL_AXLE_X + np.linspace(-half, half, n)
            r = np.full(n, frame)
            r[[0, -1]] = tyre
            for y in (WHEEL_Y, -WHEEL_Y):
                pts.append(np.stack([xs, np.full(n, y)], axis=1))
                rad.append(np.full(n, WHEEL_BEAD_RADIUS))
                refl.append(r)
        return np.concatenate(pts), np.concatenate(rad), np.concatenate(refl)
    return np.zeros((0, 2)), np.zeros(0), np.zeros(0)


@dataclass(frozen=True, eq=False)
class AgentSnapshot:
    """Everything needed to draw the agents now (world frame). P agents, A aid circles."""

    ids: np.ndarray            # (P,) int64
    classes: np.ndarray        # (P,) int8 AgentClass
    torso_centers: np.ndarray  # (P,2) collider centres
    torso_radius: np.ndarray   # (P,)
    headings: np.ndarray       # (P,)
    velocities: np.ndarray     # (P,2)
    standing: np.ndarray       # (P,) bool: has no goal (stands at an anchor)
    legs: np.ndarray           # (P,2,2) left, right
    leg_radii: np.ndarray      # (P,2)
    aid_centers: np.ndarray    # (A,2)
    aid_radii: np.ndarray      # (A,)
    aid_owner: np.ndarray      # (A,) int64 agent id


def _flag_contact(arbiter, space, data) -> None:
    data["hit"] = True


_NAV_CACHE: dict[bytes, Navigator] = {}


def _navigator(m: Map) -> Navigator:
    key = m.segments.tobytes() + b"|" + m.circles.tobytes() + b"|" + repr(m.bounds).encode() + b"|" + \
        b"".join(p.tobytes() for p in m.polygons) + (b"" if m.boundary is None else m.boundary.tobytes())
    nav = _NAV_CACHE.get(key)
    if nav is None:
        if len(_NAV_CACHE) > 32:
            _NAV_CACHE.clear()
        nav = _NAV_CACHE[key] = Navigator(m)
    return nav


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _check_world_args(scenario: Scenario, scanner: ScannerSpec, physics_dt: float,
                      odometry_noise: OdometryNoise | None) -> None:
    """ValueError naming the first bad argument of :class:`World`."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"World: scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(scanner, ScannerSpec):
        raise ValueError(f"World: scanner must be a ScannerSpec, got {type(scanner).__name__}")
    if isinstance(physics_dt, bool) or not isinstance(physics_dt, (int, float)) or not math.isfinite(physics_dt) \
            or not 0 < physics_dt <= scanner.scan_period:
        raise ValueError(f"World: physics_dt = {physics_dt!r} must lie in (0, scan_period = {scanner.scan_period}]")
    if odometry_noise is not None and not isinstance(odometry_noise, OdometryNoise):
        raise ValueError(f"World: odometry_noise must be an OdometryNoise or None, got {odometry_noise!r}")


class World:
    """One simulation: a scenario, a scanner and a seed (bitwise reproducible)."""

    def __init__(self, scenario: Scenario, scanner: ScannerSpec = PRESETS["drow"], seed: int = 0,
                 odometry_noise: OdometryNoise | None = None, physics_dt: float = 0.02) -> None:
        _check_world_args(scenario, scanner, physics_dt, odometry_noise)
        self.scenario = scenario
        self.scanner = scanner
        self.seed = seed
        ss = np.random.SeedSequence(int(seed))
        scan_ss, crowd_ss, odom_ss = ss.spawn(3)
        self.rng = np.random.default_rng(scan_ss)
        self._crowd_rng = np.random.default_rng(crowd_ss)
        self.map: Map = scenario.build_map()
        self.social = scenario.social
        self._n_sub = max(1, int(round(scanner.scan_period / physics_dt)))
        self.physics_dt = scanner.scan_period / self._n_sub
        self._steps = 0
        self.time = 0.0
        self.robot_collided = False
        self._nav: Navigator | None = None
        self._vmax_of = None              # the SocialForceParams that _vmax_walk was computed for

        # The order of these steps is part of the world's digest: the robot's body enters the space before the
        # torsos (the batch rows), and the crowd generator is drawn by the first random goals (routes) before
        # the gait and legs. Each step reads only what the ones before it set.
        self._build_space(odometry_noise, np.random.default_rng(odom_ss))
        peds = scenario.pedestrians
        self._init_agents(peds)
        self._init_groups(peds)
        self._init_routes(peds)
        heading = self._init_velocities(peds)
        self._add_torsos()
        self._wire_batch()
        self._init_gait(heading)
        self._init_aids()
        self.robot.sync_from_body()
        self.robot.update_odometry()

    # --- construction (in the order __init__ calls them) ----------------------------------------------
    def _build_space(self, odometry_noise: OdometryNoise | None, odom_rng: np.random.Generator) -> None:
        """The pymunk space with the map's walls and the robot, whose contacts raise ``robot_collided``."""
        space = pymunk.Space()
        space.collision_slop = 0.002
        space.iterations = 10
        self.space = space
        self.map.add_to_space(space)
        self.robot = Robot(self.scenario.robot, space, odometry_noise, odom_rng)
        self._contact = {"hit": False}
        space.on_collision(ROBOT_COLLISION_TYPE, None, pre_solve=_flag_contact, data=self._contact)

    def _init_agents(self, peds: tuple[PedestrianSpec, ...]) -> None:
        """Per-pedestrian constants and the starting state (at rest until :meth:`_init_velocities`)."""
        P = len(peds)
        self.num_agents = P
        self.ids = np.arange(P, dtype=np.int64)
        self.classes = np.array([int(p.agent_class) for p in peds], dtype=np.int8)
        self.radius = np.array([p.collider_radius for p in peds], dtype=np.float64)
        self._speed = np.array([p.speed for p in peds], dtype=np.float64)
        self._walking = np.array([not p.standing for p in peds], dtype=bool)
        self._excess = np.maximum(self.radius - self.social.nominal_radius, 0.0)
        self._mass = np.array([MASS[p.agent_class] for p in peds], dtype=np.float64)
        self._pos = np.array([p.start for p in peds], dtype=np.float64).reshape(P, 2)
        self._vel = np.zeros((P, 2))

    def _init_groups(self, peds: tuple[PedestrianSpec, ...]) -> None:
        """Groups: ids remapped to 0..G-1; a group's walking members follow its first walking member."""
        P = self.num_agents
        gids = sorted({p.group for p in peds if p.group is not None})
        gmap = {g: k for k, g in enumerate(gids)}
        self._group = np.array([gmap[p.group] if p.group is not None else -1 for p in peds], dtype=np.int64)
        self._leader = np.arange(P)
        for k in range(len(gids)):
            members = np.flatnonzero((self._group == k) & self._walking)
            if len(members):
                self._leader[members] = members[0]
        # constants (the leaders never change): who leads, and whether anybody follows
        self._is_leader = self._leader == np.arange(P)
        self._has_followers = bool((~self._is_leader).any())

    def _init_routes(self, peds: tuple[PedestrianSpec, ...]) -> None:
        """Each pedestrian's route and its first target (region goals draw from the crowd generator)."""
        P = self.num_agents
        self._targets = self._pos.copy()
        self._final = self._pos.copy()
        self._detour: list[list[np.ndarray]] = [[] for _ in range(P)]
        self._route = [list(p.route()) for p in peds]
        for i, p in enumerate(peds):
            if len(self._route[i]) == 1 and p.loop:      # a single goal alternates with the start
                self._route[i] = [p.route()[0], p.start]
        self._route_idx = np.zeros(P, dtype=np.int64)
        self._region_mode = np.array([not p.route() and bool(p.regions) for p in peds], dtype=bool)
        self._region_idx = np.zeros(P, dtype=np.int64)
        self._best = np.full(P, np.inf)
        self._best_time = np.zeros(P)
        for i in range(P):
            if self._walking[i] and self._leader[i] == i:
                self._set_final(i, self._first_target(i))
        self._sync_group_targets()

    def _init_velocities(self, peds: tuple[PedestrianSpec, ...]) -> np.ndarray:
        """Walkers start toward their first target at their preferred speed; returns the (P,) headings (the
        scenario's, else toward the first target)."""
        to = self._targets - self._pos
        n = np.maximum(np.hypot(to[:, 0], to[:, 1]), 1e-9)
        self._vel = np.where(self._walking[:, None], to / n[:, None] * self._speed[:, None], 0.0)
        return np.array([p.heading if p.heading is not None else math.atan2(to[i, 1], to[i, 0])
                         for i, p in enumerate(peds)], dtype=np.float64)

    def _add_torsos(self) -> None:
        """One dynamic circle of infinite moment per pedestrian, added after the robot."""
        self._bodies, self._shapes = [], []
        flt = pymunk.ShapeFilter(categories=CAT_TORSO, mask=CAT_WALL | CAT_TORSO | CAT_ROBOT)
        for i in range(self.num_agents):
            b = pymunk.Body(float(self._mass[i]), float("inf"))
            b.position = (float(self._pos[i, 0]), float(self._pos[i, 1]))
            b.velocity = (float(self._vel[i, 0]), float(self._vel[i, 1]))
            s = pymunk.Circle(b, float(self.radius[i]))
            s.filter = flt
            s.friction = 0.0
            s.elasticity = 0.0
            s.collision_type = TORSO_COLLISION_TYPE
            self.space.add(b, s)
            self._bodies.append(b)
            self._shapes.append(s)

    def _wire_batch(self) -> None:
        """The rows of the batched body reads and force writes (see the module docstring)."""
        P = self.num_agents
        # batch rows: native iteration order -> our order
        buf = pmb.Buffer()
        pmb.get_space_bodies(self.space, pmb.BodyFields.BODY_ID, buf)
        native = np.frombuffer(buf.int_buf(), dtype=np.uintp).tolist()
        row = {bid: k for k, bid in enumerate(native)}
        self._rows = np.array([row[b.id] for b in self._bodies], dtype=np.int64)
        # pymunk lists the pedestrians' bodies in the order they were added, one block after the robot: a
        # slice then reads (a view) and writes them without numpy's fancy-indexing copies
        r0 = int(self._rows[0]) if P else 0
        self._sel = slice(r0, r0 + P) if np.array_equal(self._rows, np.arange(r0, r0 + P)) else self._rows
        self._mass_col = self._mass[:, None]
        self._robot_row = row[self.robot.body.id]
        self._nbodies = len(native)
        self._read_buf = pmb.Buffer()
        self._force = np.zeros(2 * self._nbodies, dtype=np.float64)
        self._force_view = self._force.reshape(-1, 2)
        self._force_buf = pmb.Buffer()
        self._force_buf.set_float_buf(self._force)

    def _init_gait(self, heading: np.ndarray) -> None:
        """The gait and the legs, drawn from the crowd generator (the same seed gives the same people; the
        draws' order is fixed: widths, cadence, phase, shin sizes, garments, body heights)."""
        P = self.num_agents
        rg = self._crowd_rng
        h = self.scanner.mounting_height
        standing = ~self._walking
        half_width = np.where(standing, rg.uniform(0.08, 0.13, P), rg.uniform(0.06, 0.10, P))
        cadence = np.clip(rg.normal(1.0, 0.05, P), 0.85, 1.15) * np.where(self.classes == AgentClass.WALKER,
                                                                              1.15, 1.0)
        phase = rg.uniform(0.0, 1.0, P)
        base = leg_radius_at(h) * rg.uniform(0.94, 1.07, P)
        trousers = np.where(rg.random(P) < 0.6, rg.uniform(0.005, 0.02, P), 0.0)
        self._leg_radii = (base + trousers)[:, None] * rg.uniform(0.98, 1.02, (P, 2))
        self._circles = None             # the laser's circle attributes that do not change step to step
        self._leg_refl = self._draw_leg_reflectivity(rg, self.scenario)
        seated = self.classes == AgentClass.WHEELCHAIR
        pelvis = np.where(self.classes == AgentClass.WALKER, WALKER_PELVIS_OFFSET, 0.0)
        # body height sizes the leg (gait.py): adults N(1.70, 0.09) m, clipped to 1.50-1.95: both sexes pooled
        # (European adults: men about 1.78 m, women 1.65 m, each with an sd of about 0.07 m; NCD Risk Factor
        # Collaboration, eLife 2016); older residents are a few cm shorter, which this does not model
        body_height = np.clip(rg.normal(1.70, 0.09, P), 1.50, 1.95)
        self.gait = Gait(GaitParams(), self._pos, self._vel, heading, half_width, cadence, phase, standing,
                         pelvis_offset=pelvis, seated=seated, seated_legs=np.broadcast_to(SEATED_SHINS, (P, 2, 2)),
                         scan_height=h, body_height=body_height)

    def _init_aids(self) -> None:
        """The walking aids' circles in their owners' body frames (:func:`aid_circles`), all in one array."""
        h = self.scanner.mounting_height
        loc, rad, refl, own = [], [], [], []
        for i in range(self.num_agents):
            c, r, rf = aid_circles(AgentClass(int(self.classes[i])), h)
            loc.append(c); rad.append(r); refl.append(rf); own.append(np.full(len(r), i, dtype=np.int64))
        self._aid_local = np.concatenate(loc) if loc else np.zeros((0, 2))
        self._aid_radius = np.concatenate(rad) if rad else np.zeros(0)
        self._aid_reflectivity = np.concatenate(refl) if refl else np.zeros(0)
        self._aid_owner = np.concatenate(own) if own else np.zeros(0, dtype=np.int64)
        self._aid_local = self._aid_local.reshape(-1, 2)
        # constant: whose centre is the collider's (aid users)
        self._aid_user = (self.classes != int(AgentClass.PERSON))[:, None]
        self._any_aid_user = bool(self._aid_user.any())

    @staticmethod
    def _draw_leg_reflectivity(rg: np.random.Generator, scenario: Scenario) -> np.ndarray:
        """(P, 2) reflectivity of each shin: the pedestrian's ``legs`` material, or a garment drawn from
        :data:`crowdsim.sensor.materials.CLOTHING` (one per person, both legs alike, within +-30 % of its kind)."""
        P = len(scenario.pedestrians)
        known = scenario.known_materials
        names = [m for m, _ in CLOTHING]
        share = np.array([w for _, w in CLOTHING], dtype=np.float64)
        kind = rg.choice(len(names), size=P, p=share / share.sum())
        spread = rg.uniform(0.7, 1.3, P)
        refl = np.array([get_material(names[k], known).reflectivity for k in kind]) * spread
        for i, p in enumerate(scenario.pedestrians):
            if p.legs is not None:
                refl[i] = get_material(p.legs, known).reflectivity
        return np.repeat(np.minimum(refl, 10.0)[:, None], 2, axis=1)

    # --- routes ----------------------------------------------------------------------------------
    def _random_in_region(self, i: int, name: str) -> np.ndarray:
        b = self.scenario.region(name).box
        clear = float(self.radius[i]) + 0.1
        keep_off = self.robot.radius + float(self.radius[i]) + 0.6   # nobody's goal is on top of the robot
        for _ in range(200):
            p = np.array([self._crowd_rng.uniform(b[0], b[2]), self._crowd_rng.uniform(b[1], b[3])])
            if self.map.contains_point(p, clearance=clear)[0] and \
                    math.hypot(p[0] - self.robot.pose[0], p[1] - self.robot.pose[1]) >= keep_off:
                return p
        return np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])

    def _first_target(self, i: int) -> np.ndarray:
        if self._region_mode[i]:
            return self._random_in_region(i, self.scenario.pedestrians[i].regions[0])
        return np.asarray(self._route[i][0], dtype=np.float64)

    def _set_final(self, i: int, target: np.ndarray) -> None:
        """Head for ``target``, through a planned detour when a wall is in the way."""
        target = np.asarray(target, dtype=np.float64)
        self._final[i] = target
        pos = self._pos[i]
        if self.map.line_of_sight(pos[None], target[None], clearance=0.2)[0]:
            self._detour[i] = []
            self._targets[i] = target
        else:
            if self._nav is None:
                self._nav = _navigator(self.map)
            path = self._nav.plan(pos, target)
            self._targets[i] = path[0]
            self._detour[i] = path[1:]
        self._best[i] = np.inf
        self._best_time[i] = self.time

    def _advance(self, i: int) -> None:
        """The current target of pedestrian i is reached (or given up): pick the next one."""
        if self._detour[i]:
            self._targets[i] = self._detour[i].pop(0)
            self._best[i] = np.inf
            self._best_time[i] = self.time
            return
        spec = self.scenario.pedestrians[i]
        if self._region_mode[i]:
            self._region_idx[i] = (self._region_idx[i] + 1) % len(spec.regions)
            self._set_final(i, self._random_in_region(i, spec.regions[int(self._region_idx[i])]))
            return
        k = int(self._route_idx[i]) + 1
        route = self._route[i]
        if k >= len(route):
            if spec.loop:
                k = 0
            elif spec.regions:
                self._region_mode[i] = True
                self._region_idx[i] = 0
                self._set_final(i, self._random_in_region(i, spec.regions[0]))
                return
            else:                                        # end of the route: stand there
                self._walking[i] = False
                self._targets[i] = np.asarray(route[-1], dtype=np.float64)
                return
        self._route_idx[i] = k
        self._set_final(i, np.asarray(route[k], dtype=np.float64))

    def _sync_group_targets(self) -> None:
        if not self._has_followers:                  # nobody follows a leader (the leaders are fixed)
            return
        follow = ~self._is_leader & self._walking
        if follow.any():
            self._targets[follow] = self._targets[self._leader[follow]]

    def _update_routes(self) -> None:
        if not self.num_agents:
            return
        lead = self._walking & self._is_leader
        d = np.hypot(*(self._targets - self._pos).T)
        improved = d < self._best - 0.5
        np.putmask(self._best, improved, d)                # in place: nothing else holds these arrays
        np.putmask(self._best_time, improved, self.time)
        done = lead & ((d < self.social.arrival_radius) | (self.time - self._best_time > self.social.stuck_time))
        for i in np.flatnonzero(done):
            self._advance(int(i))
        # a group whose leader stopped walking stops too, each member where it is (without followers nobody)
        if self._has_followers:
            stop = self._walking & ~self._walking[self._leader]
            if stop.any():
                self._walking[stop] = False
                self._targets[stop] = self._pos[stop]
            self._sync_group_targets()

    # --- physics -------------------------------------------------------------------------------------
    def _read_bodies(self) -> np.ndarray:
        buf = self._read_buf
        buf.clear()
        pmb.get_space_bodies(self.space, pmb.BodyFields.POSITION | pmb.BodyFields.VELOCITY, buf)
        return np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 4)

    def _interactions(self) -> None:
        """The behavioural part of the social force, evaluated once per scan period: the desired velocity
        and the interaction forces (others, robot, walls, groups).

        Behaviour runs at the scan rate (12.5 Hz for DROW), as a crowd simulator's decision step; the
        relaxation toward the desired velocity and the contact physics run at every physics sub-step.
        """
        rob = self.robot
        p = self.social
        drive, e = driving_accelerations(p, self._pos, self._vel, self._targets, self._speed, self._walking)
        self._v_des = self._vel + p.tau * drive              # the desired velocity (driving = (v_des - v) / tau)
        self._interaction = interaction_accelerations(
            p, self._pos, self._vel, e, self._walking, self._excess, self._group, self.map.seg_a,
            self.map.seg_b, self.map.circles, rob.pose[:2], rob.twist[:2], max(rob.radius - p.nominal_radius, 0.0))
        if self._vmax_of is not p:        # the speed limits only change with the parameters (``social``)
            self._vmax_of, self._vmax_walk = p, p.vmax_factor * self._speed
        self._vmax = np.where(self._walking, self._vmax_walk, p.vmax_factor * p.standing_speed)

    def _substep(self, command: tuple[float, float]) -> None:
        dt = self.physics_dt
        if self.num_agents:
            st = self._read_bodies()
            vel = st[self._sel, 2:]
            # v + a dt with a = (v_des - v) / tau + interactions, clipped to the speed limit; chipmunk's own
            # velocity integration reaches it from the force m (v_target - v) / dt (see the module docstring)
            vt = vel + dt * ((self._v_des - vel) / self.social.tau + self._interaction)
            sq = vt * vt                                   # |vt|: the same sums as x*x + y*y, in fewer calls
            n = np.sqrt(sq[:, 0] + sq[:, 1])
            over = n > self._vmax
            if over.any():
                vt[over] *= (self._vmax[over] / n[over])[:, None]
            if isinstance(self._sel, slice):               # written in place into the force buffer
                np.divide(self._mass_col * (vt - vel), dt, out=self._force_view[self._sel])
            else:
                self._force_view[self._sel] = self._mass_col * (vt - vel) / dt
            pmb.set_space_bodies(self.space, pmb.BodyFields.FORCE, self._force_buf)
        self.robot.actuate(command, dt)
        self.space.step(dt)

    def step(self, command: tuple[float, float] | None = None) -> tuple[Scan, GroundTruth]:
        """Advance one scan period; ``command`` = robot (v, omega) in m/s, rad/s (clipped to the robot's
        limits and acceleration-limited), or None for the scenario's built-in controller.

        Returns ``(scan, ground_truth)`` whose reference time is the new ``time``.
        """
        self.advance(command)
        return self.sense()

    def advance(self, command: tuple[float, float] | None = None) -> None:
        """:meth:`step` without the scan: advance one scan period in ``physics_dt`` sub-steps."""
        if command is not None:
            try:
                v, w = (float(c) for c in command)
            except (TypeError, ValueError):
                raise ValueError(f"World.step: command must be (v, omega) or None, got {command!r}") from None
            if not (math.isfinite(v) and math.isfinite(w)):
                raise ValueError(f"World.step: command must be finite, got {command!r}")
            command = (v, w)
        self._contact["hit"] = False
        if command is None:      # the built-in controller decides once per scan, like a real one
            command = self.robot.controller_command(self._pos, self.radius, self.scanner.scan_period)
        if self.num_agents:
            self._interactions()
        for _ in range(self._n_sub):
            self._substep(command)
        self.robot_collided = bool(self._contact["hit"])
        self._steps += 1
        self.time = self._steps * self.scanner.scan_period
        st = self._read_bodies()
        self._pos = st[self._sel, :2].copy()     # copies: the read buffer is refilled by the next read
        self._vel = st[self._sel, 2:].copy()
        self.robot.sync_from_body()
        self.robot.update_odometry()
        self.gait.update(self.scanner.scan_period, self._pos, self._vel)
        self._update_routes()

    # --- what the laser sees ---------------------------------------------------------------------------
    def _aid_world(self) -> tuple[np.ndarray, np.ndarray]:
        if not len(self._aid_owner):
            return np.zeros((0, 2)), np.zeros((0, 2))
        o = self._aid_owner
        h = self.gait.heading[o]
        c, s = np.cos(h), np.sin(h)
        # the rotation R(h) local = (c lx - s ly, s lx + c ly) as c local + (-s ly, s lx), and omega x off =
        # omega (-off_y, off_x): the same products and sums as component by component, in fewer calls
        loc = self._aid_local
        off = c[:, None] * loc
        off += (s[:, None] * loc)[:, ::-1] * _PERP
        rot = off[:, ::-1] * _PERP
        rot *= self.gait.heading_rate[o][:, None]
        return self._pos[o] + off, self._vel[o] + rot

    @property
    def leg_radii(self) -> np.ndarray:
        """(P, 2) radius of each shin at scanner height, m (assign to change them: the laser follows)."""
        return self._leg_radii

    @leg_radii.setter
    def leg_radii(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (self.num_agents, 2) or not np.all(np.isfinite(value)) or not np.all(value > 0):
            raise ValueError(f"World.leg_radii must be a ({self.num_agents}, 2) array of positive radii")
        self._leg_radii = value.copy()
        self._circles = None

    @property
    def leg_reflectivity(self) -> np.ndarray:
        """(P, 2) reflectivity of each shin at 905 nm (assign to change them: the laser follows)."""
        return self._leg_refl

    @leg_reflectivity.setter
    def leg_reflectivity(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (self.num_agents, 2) or not np.all((value > 0) & (value <= 10)):
            raise ValueError(f"World.leg_reflectivity must be a ({self.num_agents}, 2) array in (0, 10]")
        self._leg_refl = value.copy()
        self._circles = None

    def _circle_attributes(self) -> tuple:
        """Radius, object, part and reflectivity of every circle the laser sees (pillars, legs, aids): they do
        not change from step to step, so they are assembled once."""
        if self._circles is None:
            P, pil = self.num_agents, self.map.circles
            radius = np.concatenate([pil[:, 2], self._leg_radii.reshape(-1), self._aid_radius])
            obj = np.concatenate([np.full(len(pil), NO_OBJECT, dtype=np.int64), np.repeat(self.ids, 2),
                                  self._aid_owner]).astype(np.int64)
            part = np.concatenate([np.full(len(pil), int(Part.WALL)),
                                   np.tile([int(Part.LEFT_LEG), int(Part.RIGHT_LEG)], P),
                                   np.full(len(self._aid_owner), int(Part.AID))]).astype(np.int8)
            refl = np.concatenate([self.map.circle_reflectivity, self.leg_reflectivity.reshape(-1),
                                   self._aid_reflectivity])
            still = np.zeros((len(pil), 2))
            for a in (radius, obj, part, refl, still):
                a.flags.writeable = False
            self._circles = (radius, obj, part, refl, pil[:, :2], still)
        return self._circles

    def sweep_geometry(self, scanner_pose: np.ndarray | None = None) -> SweepGeometry:
        """What the laser sees now (world frame): walls, glass, pillars, legs and aids as moving circles."""
        radius, obj, part, refl, pillars, still = self._circle_attributes()
        aid_c, aid_v = self._aid_world()
        seg_a, seg_b, seg_refl = self.map.laser_segments
        glass_a, glass_b = self.map.glass_segments
        centre = np.concatenate([pillars, self.gait.legs.reshape(-1, 2), aid_c])
        velocity = np.concatenate([still, self.gait.leg_velocity.reshape(-1, 2), aid_v])
        pose = self.robot.scanner_pose if scanner_pose is None else scanner_pose
        # every array is made here, of the right dtype and shape: the validated constructor is not needed
        return SweepGeometry.trusted(seg_a=seg_a, seg_b=seg_b, circ_center=centre, circ_velocity=velocity,
                                     circ_radius=radius, circ_object=obj, circ_part=part, scanner_pose=pose,
                                     scanner_twist=self.robot.scanner_twist, seg_reflectivity=seg_refl,
                                     circ_reflectivity=refl, glass_a=glass_a, glass_b=glass_b)

    def centers_world(self) -> np.ndarray:
        """Each agent's ground-truth centre: midpoint of the legs, or the footprint centre for aid users, (P,2)."""
        legs = self.gait.legs
        mid = (legs[:, 0] + legs[:, 1]) / 2                 # what legs.mean(axis=1) computes, in two calls
        return np.where(self._aid_user, self._pos, mid) if self._any_aid_user else mid

    def sense(self) -> tuple[Scan, GroundTruth]:
        """The scan centred on the current time and its ground truth, without advancing."""
        pose = self.robot.scanner_pose
        scan = measure(self.scanner, self.sweep_geometry(pose), self.time, self.rng)
        return scan, self._ground_truth(scan, pose)

    def _ground_truth(self, scan: Scan, pose: np.ndarray) -> GroundTruth:
        P = self.num_agents
        R = _rot(pose[2])
        cw = self.centers_world()
        centres = (cw - pose[:2]) @ R
        legs = (self.gait.legs - pose[:2]) @ R
        vel = self._vel @ R
        head = (self.gait.heading - pose[2] + np.pi) % (2 * np.pi) - np.pi
        bo = np.asarray(scan.beam_object, dtype=np.int64)
        seen = bo[(bo >= 0) & (scan.beam_return == 0)]                  # reported returns only
        hits = np.bincount(seen, minlength=P)[:P].astype(np.int32) if P else np.zeros(0, np.int32)
        return GroundTruth(time=float(self.time), ids=self.ids.copy(), classes=self.classes.copy(),
                           centers=centres, velocities=vel, headings=head, legs=legs,
                           leg_radii=self._leg_radii.copy(), beam_hits=hits, beam_object=bo.copy(),
                           beam_part=np.asarray(scan.beam_part, dtype=np.int8).copy(),
                           beam_return=np.asarray(scan.beam_return, dtype=np.int8).copy(), centers_world=cw,
                           scanner_pose=pose.copy(), odom_pose=self.robot.odom_scanner_pose.copy())

    # --- queries -------------------------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """Collider centres (P,2), world frame."""
        return self._pos.copy()

    @property
    def velocities(self) -> np.ndarray:
        return self._vel.copy()

    @property
    def targets(self) -> np.ndarray:
        """Each pedestrian's current immediate target (standing: its anchor), (P,2)."""
        return self._targets.copy()

    @property
    def walking(self) -> np.ndarray:
        """(P,) bool: each agent walks (else stands), now."""
        return self._walking.copy()

    @property
    def groups(self) -> np.ndarray:
        """(P,) int64: each agent's group (0..G-1, the scenario's groups renumbered), -1 for one walking alone."""
        return self._group.copy()

    def min_distance_to_person(self) -> float:
        """Robot surface to the nearest torso surface, m (inf without pedestrians; negative when overlapping)."""
        if not self.num_agents:
            return math.inf
        d = np.hypot(*(self._pos - self.robot.pose[:2]).T) - self.radius - self.robot.radius
        return float(d.min())

    def agent_snapshot(self) -> AgentSnapshot:
        aid_c, _ = self._aid_world()
        return AgentSnapshot(ids=self.ids.copy(), classes=self.classes.copy(), torso_centers=self._pos.copy(),
                             torso_radius=self.radius.copy(), headings=self.gait.heading.copy(),
                             velocities=self._vel.copy(), standing=~self._walking, legs=self.gait.legs.copy(),
                             leg_radii=self.leg_radii.copy(), aid_centers=aid_c, aid_radii=self._aid_radius.copy(),
                             aid_owner=self._aid_owner.copy())
