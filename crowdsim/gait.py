"""Two-legged gait at scanner height, analytic and vectorised over all people (legs are numpy, not pymunk).

Model (SPEC section 4). Each person has a gait phase ``phi`` in [0, 1) that advances at the stride frequency
``f = cadence / 120`` (cadence in steps/min, two steps a stride). Leg 0 is the left leg, leg 1 the right
leg, half a cycle later: its local phase is ``psi = phi + 0.5 (mod 1)``. A leg is in stance for
``psi < beta`` (``beta = 0.62``) and in swing for the rest (38%), which gives two double-support phases of
``beta - 0.5 = 12%`` each (``phi`` in [0, 0.12) and [0.5, 0.62)).

- Stance: the leg stays exactly where it landed (the stored array is copied unchanged: it is still to
  the last bit).
- Swing: the leg moves from where it lifted off toward its landing point with an eased profile
  ``s(u) = u - a sin(2 pi u) / (2 pi)`` (``u`` the swing progress, ``a = swing_ease``), i.e. at about
  ``1 / (1 - beta) = 2.6`` times the body speed on average.
- Landing point, re-evaluated every update so that a turn is followed: the pelvis position predicted at
  landing (``pelvis + v t_remaining``), plus ``beta/2 * stride`` forward along the *current* heading, plus
  the leg's lateral offset (left of the heading for the left leg). In steady walking the leg then lands
  ``beta/2`` of a stride ahead of the pelvis and lifts off as far behind it: the stride is ``v / f``.
- Cadence and step length both grow with ``sqrt(speed)``: ``cadence = ref_cadence * k * sqrt(v / ref_speed)``
  clipped to [min_cadence, max_cadence] = [90, 140] (``k`` a per-person factor): above about 0.85 m/s
  both grow with sqrt(speed), slower people take shorter steps at 90 steps/min. The reference, 114 steps/min at
  1.37 m/s, gives the SPEC's 1.44 m stride.
- Stopping: below ``stop_speed`` a person keeps stepping (at least at ``min_cadence``) until both legs are
  within ``restep_distance`` of their rest position beside the pelvis, then freezes the phase in the next
  double-support window: both legs still, side by side. A stopped person who is pushed away from their legs
  (or starts walking) steps again.
- Seated people (wheelchair users) have no gait: their legs are fixed in the body frame.

Leg velocities (for the laser's linear motion over one sweep) are analytic: zero in stance, and
``s'(u) f / (1 - beta) (landing - lift_off)`` in swing (the landing point is stationary at constant velocity).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

# Bare-leg radius (m) against height above the floor (m): adult mean circumferences / 2 pi (ankle 22 cm,
# calf 36 cm around 0.3-0.4 m, knee 37 cm, mid-thigh 50 cm, upper thigh 57 cm). At the DROW height of 0.37 m
# this is 0.056 m (SPEC: shin diameter 10.5-12 cm bare).
_PROFILE_H = np.array([0.0, 0.10, 0.25, 0.37, 0.50, 0.70, 0.85, 2.5])
_PROFILE_R = np.array([0.040, 0.035, 0.048, 0.056, 0.059, 0.080, 0.090, 0.090])


def leg_radius_at(height: float) -> float:
    """Mean bare-leg radius at ``height`` above the floor, m."""
    return float(np.interp(height, _PROFILE_H, _PROFILE_R))


@dataclass(frozen=True)
class GaitParams:
    """Gait constants (SPEC section 4). SI units; cadences in steps per minute."""

    stance_fraction: float = 0.62
    ref_speed: float = 1.37          # m/s
    ref_cadence: float = 114.2       # steps/min at ref_speed: stride 2 * 60 * 1.37 / 114.2 = 1.44 m
    min_cadence: float = 90.0        # SPEC: 90-120 steps/min; slower walkers take shorter steps
    max_cadence: float = 140.0
    stop_speed: float = 0.08         # m/s
    restep_distance: float = 0.10    # m
    swing_ease: float = 0.6
    heading_tau: float = 0.25        # s: the heading follows the direction of motion with this lag
    heading_min_speed: float = 0.1   # m/s: slower than this the heading is kept

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"gait.{f.name} = {v!r}: must be a finite non-negative number")
        if not 0.5 < self.stance_fraction < 1.0:
            raise ValueError(f"gait.stance_fraction = {self.stance_fraction!r}: must lie in (0.5, 1)")
        if not 0 < self.min_cadence <= self.max_cadence:
            raise ValueError(f"gait.min_cadence = {self.min_cadence!r}: must lie in (0, max_cadence]")
        if self.ref_speed <= 0 or self.ref_cadence <= 0 or self.heading_tau <= 0:
            raise ValueError("gait.ref_speed, ref_cadence and heading_tau must be positive")
        if self.swing_ease > 1:
            raise ValueError(f"gait.swing_ease = {self.swing_ease!r}: must lie in [0, 1]")

    def cadence(self, speed: np.ndarray, factor: np.ndarray | float = 1.0) -> np.ndarray:
        """Steps per minute at ``speed`` (m/s)."""
        c = self.ref_cadence * np.asarray(factor) * np.sqrt(np.maximum(speed, 0.0) / self.ref_speed)
        return np.clip(c, self.min_cadence, self.max_cadence)


_LEG_OFFSET = np.array([0.0, 0.5])   # local phase offsets: left, right
_LEG_SIDE = np.array([1.0, -1.0])    # lateral sign: left of the heading is +


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


class Gait:
    """The legs of P people. All arrays world frame, float64.

    State: ``phase`` (P,), ``heading`` (P,) rad, ``anchor`` (P,2,2) (stance: where the leg stands; swing:
    where it lifted off), ``legs`` (P,2,2) current leg centres, ``leg_velocity`` (P,2,2), ``stopped`` (P,).
    Per person: ``half_width`` (P,) lateral offset of each leg from the walking line, ``cadence_factor`` (P,),
    ``pelvis_offset`` (P,) forward offset of the pelvis from the body centre (walker users walk behind
    their frame), ``seated`` (P,) bool with ``seated_legs`` (P,2,2) leg offsets in the body frame.
    """

    def __init__(self, params: GaitParams, centre: np.ndarray, velocity: np.ndarray, heading: np.ndarray,
                 half_width: np.ndarray, cadence_factor: np.ndarray, phase: np.ndarray,
                 standing: np.ndarray, pelvis_offset: np.ndarray | None = None,
                 seated: np.ndarray | None = None, seated_legs: np.ndarray | None = None) -> None:
        P = len(centre)
        self.p = params
        self.half_width = np.asarray(half_width, dtype=np.float64).copy()
        self.cadence_factor = np.asarray(cadence_factor, dtype=np.float64).copy()
        self.pelvis_offset = np.zeros(P) if pelvis_offset is None else np.asarray(pelvis_offset, np.float64).copy()
        self.seated = np.zeros(P, bool) if seated is None else np.asarray(seated, bool).copy()
        self.seated_legs = np.zeros((P, 2, 2)) if seated_legs is None else np.asarray(seated_legs, np.float64).copy()
        self.heading = np.asarray(heading, dtype=np.float64).copy()
        self.heading_rate = np.zeros(P)
        standing = np.asarray(standing, bool) | self.seated
        centre = np.asarray(centre, dtype=np.float64)
        velocity = np.where(standing[:, None], 0.0, np.asarray(velocity, dtype=np.float64))
        self.phase = np.where(standing, 0.0, np.asarray(phase, dtype=np.float64) % 1.0)
        self.stopped = standing.copy()
        # legs consistent with steady walking at the current velocity and phase
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        f = self._frequency(speed)
        beta = self.p.stance_fraction
        stride = speed / f
        dfwd = 0.5 * beta * stride
        psi = (self.phase[:, None] + _LEG_OFFSET[None, :]) % 1.0                  # (P,2)
        rest = pelvis[:, None, :] + (_LEG_SIDE[None, :, None] * self.half_width[:, None, None]) * lat[:, None, :]
        in_stance = psi < beta
        # stance: landed psi/f ago, dfwd ahead of the pelvis of then
        back = np.where(in_stance, dfwd[:, None] - stride[:, None] * psi,
                        -dfwd[:, None] - stride[:, None] * (psi - beta))           # lift-off point (swing)
        self.anchor = rest + back[..., None] * h[:, None, :]
        self.legs = self.anchor.copy()
        self.leg_velocity = np.zeros((P, 2, 2))
        self._swing_update(pelvis, velocity, h, lat, f, psi, ~in_stance)
        self._update_seated(centre, velocity)

    # --- helpers ---------------------------------------------------------------------------------
    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        h = np.stack([np.cos(self.heading), np.sin(self.heading)], axis=1)
        return h, np.stack([-h[:, 1], h[:, 0]], axis=1)

    def _frequency(self, speed: np.ndarray) -> np.ndarray:
        return self.p.cadence(speed, self.cadence_factor) / 120.0

    def _landing(self, pelvis, velocity, h, lat, f, t_remaining) -> np.ndarray:
        """Landing points of both legs (P,2,2) if they land ``t_remaining`` (P,2) from now."""
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        dfwd = 0.5 * self.p.stance_fraction * speed / f
        base = pelvis[:, None, :] + velocity[:, None, :] * t_remaining[..., None] + dfwd[:, None, None] * h[:, None, :]
        return base + (_LEG_SIDE[None, :, None] * self.half_width[:, None, None]) * lat[:, None, :]

    def _swing_update(self, pelvis, velocity, h, lat, f, psi, swing) -> None:
        beta, a = self.p.stance_fraction, self.p.swing_ease
        u = np.clip((psi - beta) / (1.0 - beta), 0.0, 1.0)
        t_rem = (1.0 - u) * (1.0 - beta) / f[:, None]
        target = self._landing(pelvis, velocity, h, lat, f, t_rem)
        s = u - a * np.sin(2 * np.pi * u) / (2 * np.pi)
        ds = (1.0 - a * np.cos(2 * np.pi * u)) * (f[:, None] / (1.0 - beta))
        span = target - self.anchor
        self.legs = np.where(swing[..., None], self.anchor + s[..., None] * span, self.anchor)
        self.leg_velocity = np.where(swing[..., None], ds[..., None] * span, 0.0)

    def _update_seated(self, centre, velocity) -> None:
        if not self.seated.any():
            return
        h, lat = self._axes()
        off = self.seated_legs
        world_off = off[..., 0:1] * h[:, None, :] + off[..., 1:2] * lat[:, None, :]
        legs = centre[:, None, :] + world_off
        # rigid motion: v + omega x r
        rot = np.stack([-world_off[..., 1], world_off[..., 0]], axis=-1) * self.heading_rate[:, None, None]
        vel = velocity[:, None, :] + rot
        m = self.seated[:, None, None]
        self.legs = np.where(m, legs, self.legs)
        self.anchor = np.where(m, legs, self.anchor)
        self.leg_velocity = np.where(m, vel, self.leg_velocity)

    def rest_positions(self, centre: np.ndarray) -> np.ndarray:
        """Where the legs stand when the person stands still, (P,2,2)."""
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        return pelvis[:, None, :] + (_LEG_SIDE[None, :, None] * self.half_width[:, None, None]) * lat[:, None, :]

    # --- the update --------------------------------------------------------------------------------
    def update(self, dt: float, centre: np.ndarray, velocity: np.ndarray) -> None:
        """Advance by ``dt`` seconds to the body state ``centre`` (P,2), ``velocity`` (P,2) at the new time.

        Sub-divides internally so that no phase advances by more than 0.1 of a cycle per sub-step.
        """
        centre = np.asarray(centre, dtype=np.float64)
        velocity = np.asarray(velocity, dtype=np.float64)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        fmax = float(np.max(self._frequency(speed))) if len(speed) else 0.0
        n = max(1, int(math.ceil(fmax * dt / 0.1)))
        for _ in range(n):
            self._update(dt / n, centre, velocity, speed)

    def _update(self, dt: float, centre, velocity, speed) -> None:
        p = self.p
        beta = p.stance_fraction
        # heading follows the direction of motion
        moving = speed > p.heading_min_speed
        want = np.arctan2(velocity[:, 1], velocity[:, 0])
        k = 1.0 - math.exp(-dt / p.heading_tau)
        dh = np.where(moving & ~self.seated, _wrap(want - self.heading) * k, 0.0)
        # wheelchairs turn with their velocity too (a chair has no lateral slip)
        dh = np.where(moving & self.seated, _wrap(want - self.heading) * k, dh)
        self.heading = _wrap(self.heading + dh)
        self.heading_rate = dh / dt
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        f = self._frequency(speed)
        # stop when slow and both legs are near their rest positions
        rest = pelvis[:, None, :] + (_LEG_SIDE[None, :, None] * self.half_width[:, None, None]) * lat[:, None, :]
        off = self.legs - rest
        near = np.all(np.einsum("pjk,pjk->pj", off, off) < p.restep_distance ** 2, axis=1)
        stopping = (speed < p.stop_speed) & near
        in_double = (self.phase < beta - 0.5) | ((self.phase >= 0.5) & (self.phase < beta))
        self.stopped = stopping & (self.stopped | in_double)
        dphi = np.where(self.stopped | self.seated, 0.0, f * dt)
        old = self.phase
        new = old + dphi
        # a stopping person freezes at the start of the next double support (phase 0.5 or 1 = 0)
        cross_half = stopping & (old < 0.5) & (new >= 0.5)
        cross_one = stopping & (new >= 1.0)
        new = np.where(cross_half, 0.5, np.where(cross_one, 1.0, new))
        dphi = new - old
        psi_old = (old[:, None] + _LEG_OFFSET[None, :]) % 1.0
        psi_raw = psi_old + dphi[:, None]                  # unwrapped
        landed = (psi_old >= beta) & (psi_raw >= 1.0)
        self.phase = new % 1.0
        self.stopped |= cross_half | cross_one
        psi = psi_raw % 1.0
        if landed.any():
            # the landing point as it was when the leg touched down (t_since ago), extrapolated back
            t_since = (psi_raw - 1.0) / f[:, None]
            land = self._landing(pelvis, velocity, h, lat, f, -t_since)
            self.anchor = np.where(landed[..., None], land, self.anchor)
        swing = psi >= beta
        self._swing_update(pelvis, velocity, h, lat, f, psi, swing)
        self._update_seated(centre, velocity)
