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

The foot model above moves each ankle's floor point (``feet``): still in stance, eased in swing.

What the laser sees (``legs``): the scanner plane cuts the shank below the knee (SPEC section 4, REALISM.md),
so the circle at scanner height lies on the knee-ankle line, from a sagittal leg with hip, knee and ankle:

- Segment lengths from body height ``H`` (Winter, "Biomechanics and Motor Control of Human Movement", 4th
  ed. 2009, table 4.1): thigh (hip-knee) ``0.245 H``, shank (knee-ankle) ``0.246 H``, ankle height
  ``0.039 H``; ankle to the ball of the foot about half the foot length, ``0.076 H`` (foot length ``0.152 H``).
- The knee flexion angle follows the normal gait curve of the leg's phase (Perry and Burnfield, "Gait
  Analysis", 2nd ed. 2010, sagittal knee: 5 deg at initial contact, about 18 deg at the loading-response
  peak, 5 deg in terminal stance, 38 deg at toe-off, 63 deg peak in initial swing, back to 2 deg before
  contact): :data:`KNEE_FLEXION_KNOTS`, a periodic cubic spline.
- Stance: the ankle stays over its planted floor point; from heel-off (35 % of the cycle, Perry's terminal
  stance) the foot rolls about its ball up to ``toe_off_foot_angle`` at toe-off, which lifts the ankle and
  moves it forward. Swing: the ankle follows the floor path above, lifted from its toe-off height down to
  the ankle height at contact, with ``swing_clearance`` (of body height) more at mid-swing.
- The hip lies above the walking line at the pelvis (plus the leg's lateral offset); its height is not
  imposed: with the knee angle given, the hip-ankle distance is ``d = sqrt(l_t^2 + l_s^2 + 2 l_t l_s cos
  knee)``, and the shank leans forward from the vertical by ``asin(dx / d) + asin(l_t sin(knee) / d)``
  (``dx``: how far the hip is ahead of the ankle), so in stance it pivots over the planted foot.
- The circle at scanner height ``h`` is where that shank line crosses ``h``: ``ankle + (h - z_ankle)
  tan(lean)`` along the heading. A standing (stopped) person relaxes to straight knees and flat feet with
  time constant ``stand_tau`` (the knee angle, the roll's forward offset and the ankle height blend
  linearly between the gait curve and standing), and sways: both shins move together by ``sway_amplitude`` along and across
  the heading, two sinusoids per person at ``sway_frequency`` times 0.7-1.3 with random phases (quiet
  standing: centre-of-pressure sway of about 1 cm RMS, larger in older adults, mostly below 1 Hz; e.g.
  Prieto et al. 1996, IEEE Trans. Biomed. Eng. 43(9); at shin height the body pivots about the ankles, so
  the shin moves less than the centre of mass).

In steady walking at 1.37 m/s this puts the stance shank at 37 cm moving at about 0.4x body speed and the
two circles at most about 0.4 m apart, against a 0.72 m step (tests/crowdsim/sim/test_gait.py measures both).

Velocities (for the laser's linear motion over one sweep) are analytic: of the floor points, zero in stance
and ``s'(u) f / (1 - beta) (landing - lift_off)`` in swing; of the circles at scanner height, the exact
time derivative of the closed form above (forward-mode, term by term, in :meth:`Gait._shanks`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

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
    # the leg at scanner height (module docstring: Winter 2009, Perry and Burnfield 2010)
    thigh_ratio: float = 0.245       # hip-knee length / body height
    shank_ratio: float = 0.246       # knee-ankle length / body height
    ankle_ratio: float = 0.039       # ankle height / body height
    ball_ratio: float = 0.076        # ankle to the ball of the foot / body height
    heel_off: float = 0.35           # share of the cycle at which the heel rises (Perry: terminal stance, 31-50 %)
    # estimates, not fitted (no table at hand; each moves the shank at 37 cm by a few cm at most): the foot's
    # angle to the floor at toe-off (rad, 35 deg: Perry's ~20 deg of plantarflexion plus the forefoot's
    # extension), the ankle's extra lift at mid-swing / body height (3 cm at 1.70 m), and how fast a
    # stopped person relaxes to straight knees and flat feet (s, about a third of a step)
    toe_off_foot_angle: float = 0.61
    swing_clearance: float = 0.018
    stand_tau: float = 0.3
    sway_amplitude: float = 0.012    # m: a standing person's postural sway at shin height, per axis (0.8 cm RMS
    #                                  of a sinusoid: Prieto et al. 1996's ~1 cm RMS centre-of-pressure sway)
    sway_frequency: float = 0.3      # Hz: its typical frequency (Prieto et al. 1996: mostly below 1 Hz)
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
        if not 0 < self.heel_off < self.stance_fraction:
            raise ValueError(f"gait.heel_off = {self.heel_off!r}: must lie in (0, stance_fraction)")
        if not self.toe_off_foot_angle < 1.2:
            raise ValueError(f"gait.toe_off_foot_angle = {self.toe_off_foot_angle!r}: must be below 1.2 rad")
        if self.stand_tau <= 0:
            raise ValueError("gait.stand_tau must be positive")

    def cadence(self, speed: np.ndarray, factor: np.ndarray | float = 1.0) -> np.ndarray:
        """Steps per minute at ``speed`` (m/s)."""
        c = self.ref_cadence * np.asarray(factor) * np.sqrt(np.maximum(speed, 0.0) / self.ref_speed)
        return np.minimum(np.maximum(c, self.min_cadence), self.max_cadence)


#: (share of the gait cycle from initial contact, knee flexion in degrees) of normal walking (Perry and
#: Burnfield 2010): initial contact, loading-response peak, terminal stance, toe-off, swing peak, terminal swing
KNEE_FLEXION_KNOTS = ((0.0, 5.0), (0.13, 18.0), (0.40, 5.0), (0.62, 38.0), (0.73, 63.0), (0.87, 25.0),
                      (0.97, 2.0), (1.0, 5.0))
STAND_KNEE = math.radians(5.0)      # a standing person's knees
_KNEE = CubicSpline([p for p, _ in KNEE_FLEXION_KNOTS], np.radians([a for _, a in KNEE_FLEXION_KNOTS]),
                    bc_type="periodic")

_TABLES: dict = {}
_TABLE_SIZE = 4097


def _walking_tables(q: "GaitParams") -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """The leg's phase-only curves of walking, per unit body height where they are lengths, tabulated on
    4,097 phases with their phase derivatives: the hip-ankle distance ``D`` and the knee's forward tilt of the
    shank from the hip-ankle line ``G`` (both from the knee angle), the foot roll's forward offset of the
    ankle and the ankle's height.

    Returns ``(table, standing)``: ``table`` is ``(16, 4097)``, rows 0-7 the values (D, offset, height, G,
    then their phase derivatives in the same order) and rows 8-15 the slopes, ``slopes[:, i]`` the step to
    column ``i + 1`` (0 in the last): linear interpolation between table phases is ``values[:, i] + frac *
    slopes[:, i]``; ``standing`` is ``(4, 1, 1)``: D, offset, height and G of a standing person. Cached per
    parameter set. (``table.take(i, axis=1)`` gathers all 16 rows at the phases ``i`` in one call, already
    in the ``(16, ...)`` layout the arithmetic wants: C-contiguous, with no transposed views.)"""
    t = _TABLES.get(q)
    if t is not None:
        return t
    x = np.linspace(0.0, 1.0, _TABLE_SIZE)
    beta, span = q.stance_fraction, q.stance_fraction - q.heel_off
    # the knee: hip-ankle distance d = sqrt(lt^2 + ls^2 + 2 lt ls cos k) and the tilt asin(lt sin k / d)
    tr, sr = q.thigh_ratio, q.shank_ratio

    def knee_geometry(k, k_rate):
        ck, sk = np.cos(k), np.sin(k)
        D = np.sqrt(tr * tr + sr * sr + 2.0 * tr * sr * ck)
        D_rate = -tr * sr * sk * k_rate / D
        u = tr * sk / D
        G = np.arcsin(u)
        G_rate = tr * (ck * k_rate * D - sk * D_rate) / (D * D) / np.sqrt(1.0 - u * u)
        return D, D_rate, G, G_rate

    D, D_rate, G, G_rate = knee_geometry(_KNEE(x), _KNEE.derivative()(x))
    D_stand, _, G_stand, _ = knee_geometry(np.array(STAND_KNEE), np.array(0.0))
    r = np.clip((x - q.heel_off) / span, 0.0, 1.0)
    stance = x < beta
    roll = q.toe_off_foot_angle * r * r                                   # the foot's angle to the floor
    roll_rate = np.where(stance, 2.0 * q.toe_off_foot_angle * r / span, 0.0)
    cr, sr_ = np.cos(roll), np.sin(roll)
    b, a = q.ball_ratio, q.ankle_ratio
    offset = np.where(stance, b * (1.0 - cr) + a * sr_, 0.0)
    offset_rate = np.where(stance, (b * sr_ + a * cr) * roll_rate, 0.0)
    u = np.clip((x - beta) / (1.0 - beta), 0.0, 1.0)
    z_to = b * math.sin(q.toe_off_foot_angle) + a * math.cos(q.toe_off_foot_angle)
    c4 = 4.0 * q.swing_clearance
    height = np.where(stance, b * sr_ + a * cr, a + (z_to - a) * (1.0 - u) ** 2 + c4 * u * (1.0 - u))
    height_rate = np.where(stance, (b * cr - a * sr_) * roll_rate,
                           (-2.0 * (z_to - a) * (1.0 - u) + c4 * (1.0 - 2.0 * u)) / (1.0 - beta))
    values = np.stack([D, offset, height, G, D_rate, offset_rate, height_rate, G_rate])
    slopes = np.zeros_like(values)
    slopes[:, :-1] = values[:, 1:] - values[:, :-1]
    table = np.concatenate([values, slopes])                           # (16, 4097), C-contiguous
    standing = np.array([float(D_stand), 0.0, a, float(G_stand)]).reshape(4, 1, 1)
    for arr in (table, standing):
        arr.flags.writeable = False
    _TABLES[q] = t = (table, standing)
    return t


_LEG_OFFSET = np.array([0.0, 0.5])   # local phase offsets: left, right
_LEG_SIDE = np.array([1.0, -1.0])    # lateral sign: left of the heading is +


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


class Gait:
    """The legs of P people. All arrays world frame, float64.

    State of the foot model: ``phase`` (P,), ``heading`` (P,) rad, ``anchor`` (P,2,2) (stance: where the ankle's
    floor point stands; swing: where it stood before lift-off), ``feet`` (P,2,2) the ankles' floor points now,
    ``foot_velocity`` (P,2,2), ``stopped`` (P,). What the laser sees: ``legs`` (P,2,2), the shank's centre at
    ``scan_height``, and ``leg_velocity`` (P,2,2) (see the module docstring).
    Per person: ``half_width`` (P,) lateral offset of each leg from the walking line, ``cadence_factor`` (P,),
    ``pelvis_offset`` (P,) forward offset of the pelvis from the body centre (walker users walk behind
    their frame), ``body_height`` (P,) m, ``seated`` (P,) bool with ``seated_legs`` (P,2,2) leg offsets in the
    body frame (a seated person's shins are vertical: what the laser sees is where they stand).
    """

    def __init__(self, params: GaitParams, centre: np.ndarray, velocity: np.ndarray, heading: np.ndarray,
                 half_width: np.ndarray, cadence_factor: np.ndarray, phase: np.ndarray,
                 standing: np.ndarray, pelvis_offset: np.ndarray | None = None,
                 seated: np.ndarray | None = None, seated_legs: np.ndarray | None = None,
                 scan_height: float = 0.37, body_height: np.ndarray | None = None) -> None:
        P = len(centre)
        self.params = params
        self.scan_height = float(scan_height)
        self.body_height = np.full(P, 1.70) if body_height is None else np.asarray(body_height, np.float64).copy()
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
        self.stand = standing.astype(np.float64)          # posture weight: 1 standing, 0 walking
        self.stand_rate = np.zeros(P)
        self.time = 0.0
        # postural sway: per person two frequencies and phases (a deterministic function of the inputs)
        g = np.random.default_rng(np.random.SeedSequence([P, int(1e6 * float(np.sum(self.half_width)))]))
        self._sway_w = 2.0 * np.pi * self.params.sway_frequency * g.uniform(0.7, 1.3, (P, 2))   # rad/s
        self._sway_phase = g.uniform(0.0, 2.0 * np.pi, (P, 2))
        self._legc = self._leg_constants()
        self._side = _LEG_SIDE[None, :] * self.half_width[:, None]         # (P, 2) lateral offset, left +
        self._toe_off = self._toe_off_offset()
        # legs consistent with steady walking at the current velocity and phase
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        f = self._frequency(speed)
        beta = self.params.stance_fraction
        stride = speed / f
        dfwd = 0.5 * beta * stride
        psi = (self.phase[:, None] + _LEG_OFFSET[None, :]) % 1.0                  # (P,2)
        rest = pelvis[:, None, :] + self._side[..., None] * lat[:, None, :]
        in_stance = psi < beta
        # stance: landed psi/f ago, dfwd ahead of the pelvis of then
        back = np.where(in_stance, dfwd[:, None] - stride[:, None] * psi,
                        -dfwd[:, None] - stride[:, None] * (psi - beta))           # lift-off point (swing)
        self.anchor = rest + back[..., None] * h[:, None, :]
        self.feet = self.anchor.copy()
        self.foot_velocity = np.zeros((P, 2, 2))
        self._swing_update(self._landing_frame(pelvis, speed, f, h, lat), velocity, h, f, psi, ~in_stance)
        self._update_seated(centre, velocity, (h, lat))
        self._pelvis, self._pelvis_velocity, self._f = pelvis, velocity, f
        self._shanks()

    # --- helpers ---------------------------------------------------------------------------------
    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The heading's unit vector and its left normal, each (P, 2); the vector as a complex number is kept
        in ``_e`` (the legs at scanner height use it)."""
        e = self._e = np.exp(1j * self.heading)
        return e.view(np.float64).reshape(-1, 2), (1j * e).view(np.float64).reshape(-1, 2)

    def _frequency(self, speed: np.ndarray) -> np.ndarray:
        return self.params.cadence(speed, self.cadence_factor) / 120.0

    def _toe_off_offset(self) -> np.ndarray:
        """(P, 1, 1) how far the ankle has rolled forward of its floor point at toe-off, m."""
        q = self.params
        a = q.toe_off_foot_angle
        return (self.body_height * (q.ball_ratio * (1.0 - math.cos(a)) + q.ankle_ratio * math.sin(a)))[:, None, None]

    def _landing_frame(self, pelvis, speed, f, h, lat) -> tuple[np.ndarray, np.ndarray]:
        """What the landing points of one update share: the pelvis's forward point (P, 2), ``beta/2`` of a
        stride ahead (``speed`` (P,) = |velocity|), and the legs' lateral offsets in the world (P, 2, 2)
        (computed once per update: the landings of both legs, the lift-off and the rest test use them)."""
        dfwd = 0.5 * self.params.stance_fraction * speed / f
        return pelvis + dfwd[:, None] * h, self._side[..., None] * lat[:, None, :]

    @staticmethod
    def _landing(frame, velocity, t_remaining) -> np.ndarray:
        """Landing points of both legs (P,2,2) if they land ``t_remaining`` (P,2) from now (``frame``: from
        :meth:`_landing_frame`)."""
        # the pelvis's forward point and the legs' sides, then the motion until landing
        ahead, side = frame
        base = side + ahead[:, None, :]                                      # (P, 2, 2)
        base += velocity[:, None, :] * t_remaining[..., None]
        return base

    def _swing_update(self, frame, velocity, h, f, psi, swing) -> None:
        beta, a = self.params.stance_fraction, self.params.swing_ease
        u = np.minimum(np.maximum((psi - beta) * (1.0 / (1.0 - beta)), 0.0), 1.0)
        t_rem = (1.0 - u) * (1.0 - beta) / f[:, None]
        target = self._landing(frame, velocity, t_rem)
        arg = 2 * np.pi * u                                                   # the swing's angle, once
        s = u - a * np.sin(arg) / (2 * np.pi)
        ds = (1.0 - a * np.cos(arg)) * (f[:, None] / (1.0 - beta))
        # the swing starts where the rolled-off ankle is at toe-off, ahead of the planted floor point
        start = self.anchor + self._toe_off * h[:, None, :]
        span = target - start
        self.feet = np.where(swing[..., None], start + s[..., None] * span, self.anchor)
        self.foot_velocity = np.where(swing[..., None], ds[..., None] * span, 0.0)

    def _update_seated(self, centre, velocity, axes: tuple[np.ndarray, np.ndarray]) -> None:
        """Seated people's legs, fixed in the body frame; ``axes``: :meth:`_axes` of the current heading."""
        if not np.count_nonzero(self.seated):
            return
        h, lat = axes
        off = self.seated_legs
        world_off = off[..., 0:1] * h[:, None, :] + off[..., 1:2] * lat[:, None, :]
        legs = centre[:, None, :] + world_off
        # rigid motion: v + omega x r
        rot = np.stack([-world_off[..., 1], world_off[..., 0]], axis=-1) * self.heading_rate[:, None, None]
        vel = velocity[:, None, :] + rot
        m = self.seated[:, None, None]
        self.feet = np.where(m, legs, self.feet)
        self.anchor = np.where(m, legs, self.anchor)
        self.foot_velocity = np.where(m, vel, self.foot_velocity)

    def rest_positions(self, centre: np.ndarray) -> np.ndarray:
        """Where the feet stand when the person stands still, (P,2,2)."""
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        return pelvis[:, None, :] + self._side[..., None] * lat[:, None, :]

    # --- the leg at scanner height ------------------------------------------------------------------
    def _leg_constants(self) -> tuple:
        """Per-leg constants: the shank's length and body height, (P, 2) each, and the walking tables. (Every
        array of the shank's computation is (P, 2): numpy's same-shape loops cost a fifth of its broadcasting
        ones here.)"""
        q = self.params
        H = np.repeat(self.body_height[:, None], 2, axis=1)                            # (P, 2): same shapes
        return q.shank_ratio * H, H, _walking_tables(q)

    def _shanks(self) -> None:
        """``legs`` and ``leg_velocity``: the shank's centre at ``scan_height`` and its exact time derivative.

        Forward mode: every quantity ``q`` is followed by its rate ``q_dot`` (per second), from the phase
        rate, the posture weight's rate, the pelvis and floor-point velocities and the heading rate.
        Horizontal positions are complex numbers ``x + iy``; ``e`` is the heading's unit vector. The knee
        angle, the foot roll's forward offset and the ankle height are functions of the leg's phase alone
        (per unit body height), tabulated with their derivatives once (:func:`_walking_tables`).

        Where a value and its rate take the same operation they are kept stacked, ``(2, ...)``, and take it in
        one numpy call (the arrays are tiny: the call, not the arithmetic, is the cost); each element still
        sees the same operations in the same order, and every complex product keeps its operand order (with
        FMA, ``a * b`` and ``b * a`` can round differently). The stages below hand each other views of the
        same stacked arrays, which they update in place: their order is part of the result.
        """
        P = self.phase.shape[0]
        # per person, repeated for both legs: (4, P, 2)
        per = np.array((self.heading_rate, self._f * ~(self.stopped | self.seated), self.stand,
                        self.stand_rate)).repeat(2, axis=1).reshape(4, P, 2)
        omega = per[0]
        e = self._e.repeat(2).reshape(P, 2)                                # the heading (set by _axes)
        e_dot = (1j * omega) * e
        pair = self._gait_curves(per)
        fv, lean, lean_dot, u1 = self._shank_lean(pair, e, omega)
        lv, along = self._shank_crossing(pair, fv, e, lean, lean_dot)
        legs, vel = lv
        vel += along * e_dot                        # ... + along e_dot
        self._add_sway(lv, e, e_dot)
        if np.count_nonzero(self.seated):
            lv = np.where(self.seated.repeat(2).reshape(-1, 2), fv, lv)
        self.legs, self.leg_velocity = lv[..., None].view(np.float64)
        d, ax, za, _ = pair[0]
        self._joints = (fv[0], ax, za, lean, d, u1, e)        # for joints()

    def _gait_curves(self, per: np.ndarray) -> np.ndarray:
        """The gait curves D (hip-ankle distance), the roll's forward offset, the ankle's height and the knee's
        tilt G of every leg, with their time rates, blended toward standing: ``(2, 4, P, 2)`` (value, rate),
        the lengths in metres. ``per``: heading rate, phase rate, posture weight and its rate, (4, P, 2)."""
        _, H, (base, standing) = self._legc
        P = self.phase.shape[0]
        _, psi_dot, w, _ = per
        psi = self.phase[:, None] + _LEG_OFFSET
        psi %= 1.0                                                         # (P, 2)
        # one lookup in the stacked tables: linear interpolation between table phases
        pos = psi * (_TABLE_SIZE - 1)
        i = pos.astype(np.intp)
        both = base.take(i, axis=1)                                         # (16, P, 2): values, slopes
        cur = both[8:] * (pos - i)
        cur += both[:8]                                                     # (8, P, 2)
        pair = cur.reshape(2, 4, P, 2)                                      # a view: (value, rate) of each
        val, rate = pair                                                    # D, offset, height, G
        rate *= (1.0 - w) * psi_dot                                         # phase rates -> time rates
        # blended toward standing (straight knees, flat feet): x + w (x_stand - x), and its rate
        # x_dot + w_dot (x_stand - x), both at once (the rate with the unblended x, as it must)
        pair += per[2:, None] * (standing - val)
        lengths = pair[:, :3]                                               # (a named view: ``x[k] *= y``
        lengths *= H                                                        # writes x[k] back, a 2nd call)
        return pair

    def _shank_lean(self, pair: np.ndarray, e: np.ndarray, omega: np.ndarray) -> tuple:
        """The shank's lean from the vertical and its rate, (P, 2) each: the hip-ankle line's, plus the knee's
        tilt. Returns ``(fv, lean, lean_dot, u1)``: the floor points and their velocities stacked, (2, P, 2)
        complex, and the line's sine ``u1``. Where the hip is held (ahead of the leg's reach) the rate of D in
        ``pair`` is zeroed in place."""
        val, rate = pair
        d, G = val[0], val[3]
        d_dot, G_dot = rate[0], rate[3]
        # the ankle is its floor point (planted in stance, on its path in swing) rolled ``ax`` forward; how far
        # the hip (above the walking line at the pelvis) is ahead of it. Floor points and pelvis with their
        # velocities, stacked: (2, P, 2) complex each
        ec = np.conj(e)
        fv = np.array((self.feet, self.foot_velocity)).view(np.complex128)[..., 0]
        rel = np.array((self._pelvis, self._pelvis_velocity)).view(np.complex128).repeat(2, axis=2)
        rel -= fv
        rel *= ec                                   # (pelvis - foot) e*, and its rate but for the turn
        dxs = rel.real                              # (2, P, 2) view: dx, then dx_dot
        dx, dx_dot = dxs
        dx_dot += omega * rel[0].imag               # the turn's part, from the relative position's lateral part
        dxs -= pair[:, 1]                           # minus the roll's forward offset and its rate
        inv_d = 1.0 / d
        u1 = dx * inv_d
        held = np.abs(u1) >= 0.95                    # a hip farther ahead than the leg reaches: held there
        if np.count_nonzero(held):                  # (cheaper than .any() on tiny arrays)
            u1 = np.minimum(np.maximum(u1, -0.95), 0.95)
            dx_dot[held] = 0.0
            d_dot[held] = 0.0
        lean = np.arcsin(u1) + G
        lean_dot = (dx_dot - u1 * d_dot) * inv_d / np.sqrt(1.0 - u1 * u1) + G_dot
        return fv, lean, lean_dot, u1

    def _shank_crossing(self, pair: np.ndarray, fv: np.ndarray, e: np.ndarray, lean: np.ndarray,
                        lean_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the shank line crosses the scanner's height, ahead of the floor point along the heading:
        ``lv`` = (legs, velocity but for the turn's part) stacked, (2, P, 2) complex, and the distance along
        ``e`` (P, 2) (the caller adds ``along e_dot``)."""
        P = self.phase.shape[0]
        za, za_dot = pair[0, 2], pair[1, 2]
        # the distance and its rate stacked, (2, P, 2), the roll's offset and its rate added to both at once
        hgt = self.scan_height - za
        tl = np.tan(lean)
        al = np.empty((2, P, 2))
        along, along_dot = al
        np.multiply(hgt, tl, out=along)
        np.multiply(hgt * (1.0 + tl * tl), lean_dot, out=along_dot)
        along_dot -= za_dot * tl
        al += pair[:, 1]
        lv = al * e                                 # (2, P, 2) complex: along e, along_dot e
        lv += fv                                    # legs = feet + along e, vel = feet_dot + along_dot e ...
        return lv, along

    def _add_sway(self, lv: np.ndarray, e: np.ndarray, e_dot: np.ndarray) -> None:
        """Postural sway of a standing person, both shins together, added to ``lv`` (legs, velocities) in
        place."""
        q = self.params
        if not (q.sway_amplitude > 0 and np.count_nonzero(self.stand)):
            return
        P = self.phase.shape[0]
        vel = lv[1]
        arg = self._sway_w * self.time + self._sway_phase                      # (P, 2): along, across
        # per person: the sway and its rate without the amplitude, each (P, 2) float viewed as (P,)
        # complex (along + i across, in the heading's frame), stacked: (2, P)
        raw = np.array((np.sin(arg), self._sway_w * np.cos(arg))).view(np.complex128)[..., 0]
        amp, amp_dot = q.sway_amplitude * np.array((self.stand, self.stand_rate))
        sw = amp * raw                          # amp sway, amp sway_dot
        sway_dot = sw[1]
        sway_dot += amp_dot * raw[0]            # sway_dot = amp sway_dot + amp_dot sway
        sw = sw.repeat(2, axis=1).reshape(2, P, 2)                             # both legs alike
        lv += sw * e                            # legs + sway e, vel + sway_dot e ...
        vel += sw[0] * e_dot                    # ... + sway e_dot

    def joints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ankle, knee and hip of every leg in 3D, each ``(P, 2, 3)`` float64 ``(x, y, z)``, world frame, z up:
        the sagittal leg whose shank :attr:`legs` cuts at ``scan_height`` (seated people: not meaningful).
        The hip lies on the leg's walking line at the pelvis, as far ahead as the leg reaches."""
        feet, ax, za, lean, d, u1, e = self._joints
        ankle = feet + ax * e
        ls = self._legc[0]

        def stack(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
            return np.concatenate([xy[..., None].view(np.float64), np.broadcast_to(z, xy.shape)[..., None]], axis=-1)

        knee = stack(ankle + ls * np.sin(lean) * e, za + ls * np.cos(lean))
        return stack(ankle, za), knee, stack(ankle + d * u1 * e, za + d * np.sqrt(1.0 - u1 * u1))

    # --- the update --------------------------------------------------------------------------------
    def update(self, dt: float, centre: np.ndarray, velocity: np.ndarray) -> None:
        """Advance by ``dt`` seconds to the body state ``centre`` (P,2), ``velocity`` (P,2) at the new time.

        Sub-divides internally so that no phase advances by more than 0.1 of a cycle per sub-step; the legs at
        scanner height are computed once, for the new time.
        """
        centre = np.asarray(centre, dtype=np.float64)
        velocity = np.asarray(velocity, dtype=np.float64)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        f = self._frequency(speed)
        fmax = float(f.max()) if len(speed) else 0.0
        n = max(1, int(math.ceil(fmax * dt / 0.1)))
        for _ in range(n):
            pelvis = self._update(dt / n, centre, velocity, speed, f)
        self.time += dt
        # the last sub-step's pelvis and heading (its _axes set ``_e``) are those of the new time
        self._pelvis = pelvis
        self._pelvis_velocity = velocity
        self._f = f
        self._shanks()

    def _update(self, dt: float, centre, velocity, speed, f) -> np.ndarray:
        """One sub-step of the foot model; returns the pelvis at the new heading, (P, 2)."""
        p = self.params
        beta = p.stance_fraction
        # heading follows the direction of motion
        moving = speed > p.heading_min_speed
        want = np.arctan2(velocity[:, 1], velocity[:, 0])
        k = 1.0 - math.exp(-dt / p.heading_tau)
        # everyone moving turns toward the direction of motion (a wheelchair too: a chair has no lateral slip)
        dh = np.where(moving, _wrap(want - self.heading) * k, 0.0)
        self.heading = _wrap(self.heading + dh)
        self.heading_rate = dh / dt
        h, lat = self._axes()
        pelvis = centre + self.pelvis_offset[:, None] * h
        frame = self._landing_frame(pelvis, speed, f, h, lat)
        # stop when slow and both feet are near their rest positions
        slow = speed < p.stop_speed
        any_slow = np.count_nonzero(slow) > 0        # else nobody stops: the rest test and freeze are skipped
        if any_slow:
            off = self.feet - pelvis[:, None, :]
            off -= frame[1]
            off *= off
            near = (off.sum(axis=2) < p.restep_distance ** 2).all(axis=1)
            stopping = slow & near
            in_double = (self.phase < beta - 0.5) | ((self.phase >= 0.5) & (self.phase < beta))
            self.stopped = stopping & (self.stopped | in_double)
        else:
            self.stopped = slow                      # all False, as ``stopping & ...`` would be
        dphi = np.where(self.stopped | self.seated, 0.0, f * dt)
        old = self.phase
        new = old + dphi
        if any_slow:
            # a stopping person freezes at the start of the next double support (phase 0.5 or 1 = 0)
            cross_half = stopping & (old < 0.5) & (new >= 0.5)
            cross_one = stopping & (new >= 1.0)
            new = np.where(cross_half, 0.5, np.where(cross_one, 1.0, new))
            self.stopped |= cross_half | cross_one
        dphi = new - old                             # (not the dphi above where new was not frozen: rounding)
        psi_old = (old[:, None] + _LEG_OFFSET[None, :]) % 1.0
        psi_raw = psi_old + dphi[:, None]                  # unwrapped
        landed = (psi_old >= beta) & (psi_raw >= 1.0)
        self.phase = new % 1.0
        psi = psi_raw % 1.0
        if np.count_nonzero(landed):                 # (cheaper than .any() on tiny arrays)
            # the landing point as it was when the leg touched down (t_since ago), extrapolated back
            t_since = (psi_raw - 1.0) / f[:, None]
            land = self._landing(frame, velocity, -t_since)
            self.anchor = np.where(landed[..., None], land, self.anchor)
        swing = psi >= beta
        self._swing_update(frame, velocity, h, f, psi, swing)
        self._update_seated(centre, velocity, (h, lat))
        # the posture relaxes toward standing while stopped, toward walking otherwise
        target = (self.stopped | self.seated).astype(np.float64)
        decay = math.exp(-dt / p.stand_tau)
        self.stand = target + (self.stand - target) * decay
        self.stand_rate = (target - self.stand) / p.stand_tau
        return pelvis
