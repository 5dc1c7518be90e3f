"""The robot: a differential-drive base (dynamic pymunk body), a mounted laser, odometry and two controllers.

The body is DYNAMIC and driven through its ``velocity_func`` (STACK.md gotcha 3): chipmunk integrates positions
before it solves contacts, so overwriting ``body.velocity`` from outside would drive the robot through a
wall, while a velocity set inside ``velocity_func`` is corrected by the contact solver of the same step.
Its moment is infinite (contacts never spin it); its heading changes only by the commanded turn rate.

Odometry (:class:`OdometryNoise`): every scan period the true motion of the base, expressed in the base
frame at the previous pose, is composed onto the estimate with two independent Gaussian errors:

- the travelled distance ``d`` gets ``N(0, sigma_per_metre^2 * |d|)``, so after driving ``D`` metres straight
  the along-track error has standard deviation ``sigma_per_metre * sqrt(D)``;
- the rotation ``dtheta`` gets ``N(0, sigma_per_radian^2 * |dtheta| + sigma_heading_per_metre^2 * |d|)``, so after
  turning ``A`` radians on the spot the heading error has standard deviation ``sigma_per_radian * sqrt(A)``.

Without a noise model the estimate is the true pose, exactly.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from crowdsim.sim.maps import CAT_ROBOT, CAT_TORSO, CAT_WALL

ROBOT_COLLISION_TYPE = 7


@dataclass(frozen=True)
class OdometryNoise:
    """Drift of the odometry: standard deviations after one metre driven / one radian turned."""

    sigma_per_metre: float = 0.02           # m per sqrt(m): along-track distance error
    sigma_per_radian: float = 0.02          # rad per sqrt(rad): heading error from turning
    sigma_heading_per_metre: float = 0.0    # rad per sqrt(m): heading error from driving

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"OdometryNoise.{f.name} = {v!r}: must be a finite non-negative number")


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _stack3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``np.stack([a, b, c], axis=-1)`` for three arrays of one shape, without np.stack's Python wrapper (a
    single pose, 0-d parts, is the common case: one ``np.array`` call)."""
    if np.ndim(a) == 0:
        return np.array((a, b, c))
    out = np.empty(np.shape(a) + (3,), dtype=np.result_type(a, b, c))
    out[..., 0], out[..., 1], out[..., 2] = a, b, c
    return out


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``pose (+) delta``: a local increment (dx, dy, dtheta) applied to poses (..., 3)."""
    x, y, t = pose[..., 0], pose[..., 1], pose[..., 2]
    c, s = np.cos(t), np.sin(t)
    return _stack3(x + c * delta[..., 0] - s * delta[..., 1], y + s * delta[..., 0] + c * delta[..., 1],
                   _wrap(t + delta[..., 2]))


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The increment from pose ``a`` to pose ``b`` in ``a``'s frame, (..., 3): ``a (+) relative(a, b) = b``."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return _stack3(c * dx + s * dy, -s * dx + c * dy, _wrap(b[..., 2] - a[..., 2]))


def noisy_increment(delta: np.ndarray, noise: OdometryNoise, rng: np.random.Generator) -> np.ndarray:
    """The odometry's reading of the true increment(s) ``delta`` (..., 3), with the documented errors."""
    d = np.hypot(delta[..., 0], delta[..., 1])
    e_d = rng.standard_normal(d.shape) * noise.sigma_per_metre * np.sqrt(d)
    e_t = rng.standard_normal(d.shape) * np.sqrt(noise.sigma_per_radian ** 2 * np.abs(delta[..., 2])
                                                 + noise.sigma_heading_per_metre ** 2 * d)
    scale = np.where(d > 0, (d + e_d) / np.where(d > 0, d, 1.0), 1.0)
    return _stack3(delta[..., 0] * scale, delta[..., 1] * scale, delta[..., 2] + e_t)


def _robot_velocity_func(body, gravity, damping, dt):
    """Module-level (picklable) velocity_func: the commanded (v, omega) along the body's heading."""
    v, w = body.crowdsim_command
    a = body.angle
    body.velocity = (v * math.cos(a), v * math.sin(a))
    body.angular_velocity = w


class Robot:
    """A differential-drive robot with a laser at ``scanner_offset`` (x forward, y left, yaw) on its base.

    Attributes: pose (3,) true (x, y, theta) of the base; scanner_pose (3,); velocity (v, omega) as actuated
    (after limits; the body may move slower when blocked); radius; max_speed; max_turn_rate; max_accel;
    max_angular_accel; goal (2,) or None (the current waypoint); odometry (3,) estimate of the base pose.
    """

    def __init__(self, spec, space=None, odometry_noise: OdometryNoise | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.spec = spec
        self.radius = float(spec.radius)
        self.max_speed = float(spec.max_speed)
        self.max_turn_rate = float(spec.max_turn_rate)
        self.max_accel = float(spec.max_accel)
        self.max_angular_accel = float(spec.max_angular_accel)
        self.cruise_speed = float(min(spec.cruise_speed, spec.max_speed))
        self.scanner_offset = np.asarray(spec.scanner_offset, dtype=np.float64)
        self.controller = spec.controller
        self.waypoints = [np.asarray(w, dtype=np.float64) for w in spec.route()]
        self.loop = bool(spec.loop)
        self.dwell = float(getattr(spec, "dwell", 0.0))
        self._dwell_left = 0.0
        self._wp = 0
        self.odometry_noise = odometry_noise
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self.velocity = np.zeros(2)
        self.body = None
        self.shape = None
        self.pose = np.asarray(spec.start, dtype=np.float64).copy()
        self.twist = np.zeros(3)
        self.odometry = self.pose.copy()
        self._odom_ref = self.pose.copy()
        if space is not None:
            self._add_to_space(space)

    def _add_to_space(self, space) -> None:
        import pymunk

        body = pymunk.Body(40.0, float("inf"))
        body.position = (float(self.pose[0]), float(self.pose[1]))
        body.angle = float(self.pose[2])
        body.crowdsim_command = (0.0, 0.0)
        body.velocity_func = _robot_velocity_func
        shape = pymunk.Circle(body, self.radius)
        shape.filter = pymunk.ShapeFilter(categories=CAT_ROBOT, mask=CAT_WALL | CAT_TORSO)
        shape.friction = 0.0
        shape.elasticity = 0.0
        shape.collision_type = ROBOT_COLLISION_TYPE
        space.add(body, shape)
        self.body, self.shape = body, shape

    # --- state --------------------------------------------------------------------------------
    @property
    def goal(self) -> np.ndarray | None:
        """The current waypoint (whatever drives the robot), or None when there is none (left)."""
        if self._wp >= len(self.waypoints):
            return None
        return self.waypoints[self._wp]

    @property
    def scanner_pose(self) -> np.ndarray:
        """True (x, y, theta) of the laser."""
        return compose(self.pose, self.scanner_offset)

    @property
    def odom_scanner_pose(self) -> np.ndarray:
        """The odometry's estimate of the laser pose."""
        return compose(self.odometry, self.scanner_offset)

    @property
    def scanner_twist(self) -> np.ndarray:
        """(vx, vy, omega) of the laser in the world frame (rigid motion of the base)."""
        vx, vy, w = self.twist
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        ox, oy = c * self.scanner_offset[0] - s * self.scanner_offset[1], s * self.scanner_offset[0] + c * self.scanner_offset[1]
        return np.array([vx - w * oy, vy + w * ox, w])

    def sync_from_body(self) -> None:
        """Read the true pose and twist from the pymunk body (after a physics step)."""
        b = self.body
        x, y = b.position
        vx, vy = b.velocity
        self.pose = np.array([x, y, float(_wrap(b.angle))])
        self.twist = np.array([vx, vy, b.angular_velocity])

    # --- control ---------------------------------------------------------------------------------
    def controller_command(self, people: np.ndarray | None = None, people_radius: np.ndarray | None = None,
                           dt: float | None = None) -> tuple[float, float]:
        """The built-in controller's (v, omega): parked, or pure-pursuit-ish waypoint following.

        Turns toward the current waypoint (omega proportional to the bearing error), drives at the cruise speed
        scaled by the cosine of the bearing error and slowed within 1 m of the waypoint, and slows to a stop when
        a torso is closer than 0.6 m ahead (within +-45 deg). The waypoint advances within 0.3 m (loops if asked);
        there the robot first stands for ``spec.dwell`` seconds (``dt``: the time since the last call).
        """
        if self.controller != "waypoints" or not self.waypoints:
            return 0.0, 0.0
        if self._wp >= len(self.waypoints):
            return 0.0, 0.0
        if self._dwell_left > 0.0:
            if dt is None or not dt > 0:
                raise ValueError(f"controller_command: dt = {dt!r}: a robot that dwells needs the time since the "
                                 "last call (seconds > 0)")
            self._dwell_left -= dt
            return 0.0, 0.0
        to = self.waypoints[self._wp] - self.pose[:2]
        dist = math.hypot(to[0], to[1])
        if dist < 0.3:
            self._wp += 1
            if self._wp >= len(self.waypoints):
                if not self.loop:
                    return 0.0, 0.0
                self._wp = 0
            if self.dwell > 0.0:
                self._dwell_left = self.dwell
                return 0.0, 0.0
            to = self.waypoints[self._wp] - self.pose[:2]
            dist = math.hypot(to[0], to[1])
        err = float(_wrap(math.atan2(to[1], to[0]) - self.pose[2]))
        w = max(-self.max_turn_rate, min(self.max_turn_rate, 2.0 * err))
        v = self.cruise_speed * max(0.0, math.cos(err)) ** 2 * min(1.0, dist / 1.0 + 0.2)
        if people is not None and len(people):
            rel = people - self.pose[:2]
            c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
            fx = c * rel[:, 0] + s * rel[:, 1]
            fy = -s * rel[:, 0] + c * rel[:, 1]
            gap = np.hypot(fx, fy) - people_radius - self.radius
            ahead = (fx > 0) & (np.abs(fy) < fx + self.radius)
            if np.any(ahead):
                g = float(gap[ahead].min())
                v *= min(1.0, max(0.0, (g - 0.15) / 0.45))
        return v, w

    def actuate(self, command: tuple[float, float], dt: float) -> None:
        """Clip (v, omega) to the limits, rate-limit it by the accelerations, and hand it to the body."""
        v = min(self.max_speed, max(-self.max_speed, float(command[0])))
        w = min(self.max_turn_rate, max(-self.max_turn_rate, float(command[1])))
        dv = self.max_accel * dt
        dw = self.max_angular_accel * dt
        v0, w0 = float(self.velocity[0]), float(self.velocity[1])
        v = min(v0 + dv, max(v0 - dv, v))
        w = min(w0 + dw, max(w0 - dw, w))
        self.velocity = np.array([v, w])
        if self.body is not None:
            self.body.crowdsim_command = (v, w)

    def update_odometry(self) -> None:
        """Fold the true motion since the last call into the odometry estimate."""
        if self.odometry_noise is None:
            self.odometry = self.pose.copy()
        else:
            delta = relative(self._odom_ref, self.pose)
            self.odometry = compose(self.odometry, noisy_increment(delta, self.odometry_noise, self._rng))
        self._odom_ref = self.pose.copy()
