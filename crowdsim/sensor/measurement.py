"""The measurement: one sweep of the laser over a world, with the sensor's imperfections.

:class:`SweepGeometry` is everything the laser can see during one sweep (walls, glass, moving circles, their
reflectivities, the scanner's motion); :func:`measure` turns it into a :class:`Scan` (what the sensor reports
and the truth behind every beam) for a :class:`~crowdsim.sensor.scanner.ScannerSpec`: the exact raycaster
(:mod:`crowdsim.sensor.raycast`), then the echo model (:mod:`crowdsim.sensor.echoes`), then noise, bias, rounding
and dropout. (:mod:`crowdsim.sensor.scanner` holds the spec only; these names live here.)
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from crowdsim.sensor import echoes
from crowdsim.sensor.ground_truth import fields_equal
from detector.data.labels import NO_OBJECT, Part, ReturnCause
from crowdsim.sensor.materials import DEFAULT_WALL, MATERIALS
from crowdsim.sensor.raycast import cast_rays, prepare_subrays, raycast_prepared
from crowdsim.sensor.scanner import ScannerSpec

__all__ = ["SweepGeometry", "Scan", "measure", "sweep_rays", "sweep_offsets"]

def _arr(owner: str, name: str, value: Any, dtype: Any, shape: tuple) -> np.ndarray:
    """``value`` as a C-contiguous array of ``dtype`` with ``shape`` (-1: any length), else ValueError."""
    if type(value) is np.ndarray and value.dtype == dtype and value.flags.c_contiguous:
        a = value
    else:
        try:
            a = np.ascontiguousarray(value, dtype=dtype)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{owner}: field {name!r}: cannot convert to {np.dtype(dtype).name}: {e}") from None
    if a.ndim != len(shape) or any(w != -1 and w != n for w, n in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if w == -1 else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{owner}: field {name!r} must have shape {want}, got {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class SweepGeometry:
    """Everything the laser can see during one sweep, in the world frame.

    S static opaque segments (walls; polygons are given as their edges, see
    ``crowdsim.sensor.raycast.polygon_edges``), G glass segments (transparent: the beam passes them; they only
    tell why a beam returned nothing) and C circles (legs, walking-aid tubes, pillars), each opaque one
    with its reflectivity (:mod:`crowdsim.sensor.materials`). Arrays are converted to C-contiguous float64 /
    int64 / int8 on construction; bad shapes raise ValueError naming the field.
    """

    seg_a: np.ndarray          # (S, 2) float64, static wall segments
    seg_b: np.ndarray          # (S, 2)
    circ_center: np.ndarray    # (C, 2) float64, circle centres at the scan's reference time
    circ_velocity: np.ndarray  # (C, 2) float64; positions at beam time t are center + velocity * (t - t_ref)
    circ_radius: np.ndarray    # (C,) float64, positive
    circ_object: np.ndarray    # (C,) int64, agent id, or NO_OBJECT for static circles (pillars)
    circ_part: np.ndarray      # (C,) int8, Part (LEFT_LEG / RIGHT_LEG / AID / WALL for pillars)
    scanner_pose: np.ndarray   # (3,) float64, (x, y, theta) of the laser in the world at the reference time
    scanner_twist: np.ndarray  # (3,) float64, (vx, vy, omega) world frame: pose at beam time = pose + twist * dt
    seg_reflectivity: np.ndarray | None = None    # (S,) float64 in (0, 10]; None: painted walls
    circ_reflectivity: np.ndarray | None = None   # (C,) float64 in (0, 10]; None: painted walls
    glass_a: np.ndarray | None = None             # (G, 2) float64 transparent segments; None: none
    glass_b: np.ndarray | None = None             # (G, 2)

    def __post_init__(self) -> None:
        own = "SweepGeometry"
        set_ = object.__setattr__
        set_(self, "seg_a", _arr(own, "seg_a", self.seg_a, np.float64, (-1, 2)))
        S = self.seg_a.shape[0]
        set_(self, "seg_b", _arr(own, "seg_b", self.seg_b, np.float64, (S, 2)))
        set_(self, "circ_center", _arr(own, "circ_center", self.circ_center, np.float64, (-1, 2)))
        C = self.circ_center.shape[0]
        set_(self, "circ_velocity", _arr(own, "circ_velocity", self.circ_velocity, np.float64, (C, 2)))
        set_(self, "circ_radius", _arr(own, "circ_radius", self.circ_radius, np.float64, (C,)))
        set_(self, "circ_object", _arr(own, "circ_object", self.circ_object, np.int64, (C,)))
        set_(self, "circ_part", _arr(own, "circ_part", self.circ_part, np.int8, (C,)))
        set_(self, "scanner_pose", _arr(own, "scanner_pose", self.scanner_pose, np.float64, (3,)))
        set_(self, "scanner_twist", _arr(own, "scanner_twist", self.scanner_twist, np.float64, (3,)))
        wall = MATERIALS[DEFAULT_WALL].reflectivity
        for name, n in (("seg_reflectivity", S), ("circ_reflectivity", C)):
            v = getattr(self, name)
            a = np.full(n, wall) if v is None else _arr(own, name, v, np.float64, (n,))
            if n and not (a.min() > 0 and a.max() <= 10):
                k = int(np.flatnonzero(~((a > 0) & (a <= 10)))[0])
                raise ValueError(f"{own}: field {name!r}[{k}] = {a[k]!r}: reflectivities must lie in (0, 10]")
            set_(self, name, a)
        set_(self, "glass_a", np.zeros((0, 2)) if self.glass_a is None else _arr(own, "glass_a", self.glass_a, np.float64, (-1, 2)))
        G = self.glass_a.shape[0]
        set_(self, "glass_b", np.zeros((G, 2)) if self.glass_b is None else _arr(own, "glass_b", self.glass_b, np.float64, (G, 2)))
        if C and not self.circ_radius.min() > 0:
            k = int(np.flatnonzero(~(self.circ_radius > 0))[0])
            raise ValueError(f"{own}: field 'circ_radius'[{k}] = {self.circ_radius[k]!r}: radii must be positive")
        # one sum per array is the cheap test (one is built per scan); nan/inf anywhere make it non-finite
        for name in ("seg_a", "seg_b", "circ_center", "circ_velocity", "scanner_pose", "scanner_twist", "glass_a",
                     "glass_b"):
            a = getattr(self, name)
            if not math.isfinite(float(a.sum())) and not np.all(np.isfinite(a)):
                raise ValueError(f"{own}: field {name!r} holds non-finite values")

    @classmethod
    def trusted(cls, **fields: np.ndarray) -> "SweepGeometry":
        """A geometry from arrays that are already of the right dtype, shape and contiguity, without the
        constructor's checks (the simulator builds one every scan from arrays it made itself). Every field
        must be given; the arrays are used as they are (not copied)."""
        g = object.__new__(cls)
        for f in dataclasses.fields(cls):
            object.__setattr__(g, f.name, fields[f.name])
        return g

    @classmethod
    def build(cls, *, seg_a: Any = None, seg_b: Any = None, circ_center: Any = None, circ_velocity: Any = None,
              circ_radius: Any = None, circ_object: Any = None, circ_part: Any = None,
              scanner_pose: Any = (0.0, 0.0, 0.0), scanner_twist: Any = (0.0, 0.0, 0.0),
              seg_reflectivity: Any = None, circ_reflectivity: Any = None, glass_a: Any = None,
              glass_b: Any = None) -> "SweepGeometry":
        """Convenience constructor: missing walls/circles are empty, velocities zero, objects NO_OBJECT,
        parts WALL (so a bare list of circles is a set of pillars), reflectivities those of painted walls."""
        seg_a = np.zeros((0, 2)) if seg_a is None else seg_a
        seg_b = np.zeros((0, 2)) if seg_b is None else seg_b
        cc = np.zeros((0, 2)) if circ_center is None else np.asarray(circ_center, dtype=np.float64)
        C = cc.shape[0] if cc.ndim == 2 else 0
        return cls(seg_a=seg_a, seg_b=seg_b, circ_center=cc,
                   circ_velocity=np.zeros((C, 2)) if circ_velocity is None else circ_velocity,
                   circ_radius=np.zeros(C) if circ_radius is None else circ_radius,
                   circ_object=np.full(C, NO_OBJECT) if circ_object is None else circ_object,
                   circ_part=np.full(C, int(Part.WALL)) if circ_part is None else circ_part,
                   scanner_pose=scanner_pose, scanner_twist=scanner_twist, seg_reflectivity=seg_reflectivity,
                   circ_reflectivity=circ_reflectivity, glass_a=glass_a, glass_b=glass_b)

    @property
    def _complex(self) -> tuple:
        """(seg_a, seg_b, circ_center, circ_velocity) as complex128 views, and circ_radius, for the raycaster."""
        c = lambda a: a.view(np.complex128).reshape(a.shape[0])  # noqa: E731
        return c(self.seg_a), c(self.seg_b), c(self.circ_center), c(self.circ_velocity), self.circ_radius

    @property
    def num_segments(self) -> int:
        return int(self.seg_a.shape[0])

    @property
    def num_circles(self) -> int:
        return int(self.circ_center.shape[0])


@dataclass(frozen=True, eq=False)
class Scan:
    """One delivered scan: what the sensor reports, and the exact truth behind every beam.

    N beams, beam 0 the rightmost (SPEC section 2). ``exact_ranges``, ``beam_object`` and ``beam_part``
    describe the echo the sensor reported, at that beam's own time: its range before noise, bias and
    rounding (the centre ray's exact range when the echo lies on the surface the centre ray hit), and the
    surface that gave most of its light; ``no_return`` / NO_OBJECT / NOTHING where no echo was detected.
    An echo the sensor detected but discarded (nearer than ``min_range``, pushed past ``max_range`` by
    noise, a random dropout) keeps its truth: mask with ``ranges == spec.no_return`` where needed, and
    ``beam_return`` says why each such beam reported nothing. Equality compares every array.
    """

    time: float                # reference time (the middle beam)
    ranges: np.ndarray         # (N,) float64, what the sensor reports (no_return where nothing returned)
    exact_ranges: np.ndarray   # (N,) float64, the detected echo's true range (no_return where none)
    beam_object: np.ndarray    # (N,) int64, agent id the detected echo came from, or NO_OBJECT
    beam_part: np.ndarray      # (N,) int8, Part
    beam_return: np.ndarray    # (N,) int8, ReturnCause
    beam_angles: np.ndarray | None = None   # (N,) float64 laser-frame beam directions (spec.beam_angles())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scan):
            return NotImplemented
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    @property
    def num_beams(self) -> int:
        return int(self.ranges.shape[0])

    def points(self, angles: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) float64 laser-frame ``(x, y)`` of every beam's reported range (no-return beams included,
        at ``no_return``), using ``beam_angles`` (or ``angles`` when given)."""
        a = self.beam_angles if angles is None else np.asarray(angles, dtype=np.float64)
        if a is None:
            raise ValueError("Scan.points: this scan has no beam_angles; pass angles=spec.beam_angles()")
        if a.shape != self.ranges.shape:
            raise ValueError(f"Scan.points: angles must have shape {self.ranges.shape}, got {a.shape}")
        return np.stack([self.ranges * np.cos(a), self.ranges * np.sin(a)], axis=1)


@dataclass(frozen=True)
class _Plan:
    """What a spec's sweeps share, computed once per spec (all arrays read-only)."""

    angles: np.ndarray      # (N,) beam angles in the laser frame
    dt: np.ndarray          # (N,) beam time offsets
    offsets: np.ndarray | None  # (K,) ray angles across the spot, or None without echoes
    sub: tuple | None       # raycast.prepare_subrays(offsets)
    centre: int             # index of the centre sub-ray (K // 2; 0 without sub-rays)
    step: float             # angle increment between beams
    dt_first: float         # dt[0], dt[-1], the middle of the sweep and the half-span of its times
    dt_last: float
    dt_mid: float
    dt_half: float


_PLANS: dict[ScannerSpec, _Plan] = {}
# (spec, plan) of the last call, one tuple (read and replaced atomically): a World asks with the same spec
# every step, and the identity test saves hashing the spec's 18 fields
_LAST_PLAN: tuple = (None, None)


def _plan(spec: ScannerSpec) -> _Plan:
    global _LAST_PLAN
    last = _LAST_PLAN
    if last[0] is spec:
        return last[1]
    p = _PLANS.get(spec)
    if p is not None:
        _LAST_PLAN = (spec, p)
        return p
    angles = spec.beam_angles()
    dt = spec.beam_time_offsets()
    K = spec.spot_rays
    offsets = None
    if spec.echoes and K > 1 and spec.beam_divergence > 0:
        # K sub-rays at the centres of K equal slices of the spot (full angle beam_divergence); the middle
        # one has offset exactly 0, so it is bitwise the centre ray.
        offsets = ((np.arange(K) + 0.5) / K - 0.5) * spec.beam_divergence
        offsets[K // 2] = 0.0
    for a in (angles, dt, offsets):
        if a is not None:
            a.flags.writeable = False
    first, last = float(dt[0]), float(dt[-1])
    p = _Plan(angles=angles, dt=dt, offsets=offsets, sub=None if offsets is None else prepare_subrays(offsets),
              centre=0 if offsets is None else K // 2, step=spec.angle_increment,
              dt_first=first, dt_last=last, dt_mid=0.5 * (first + last), dt_half=0.5 * (last - first))
    if len(_PLANS) < 256:
        _PLANS[spec] = p
    _LAST_PLAN = (spec, p)
    return p


def _sweep(spec: ScannerSpec, geometry: SweepGeometry, plan: _Plan | None = None):
    """Centre rays of one sweep as complex arrays, plus the raycaster's broad-phase hint."""
    if plan is None:
        plan = _plan(spec)
    x, y, th = geometry.scanner_pose.tolist()
    vx, vy, om = geometry.scanner_twist.tolist()
    dt = plan.dt
    N = dt.shape[0]
    moving = spec.time_skew and (vx != 0.0 or vy != 0.0)
    if moving:
        # (x + vx dt) + i (y + vy dt) in two complex operations (the same numbers: dt's zero imaginary part
        # adds only zeros)
        o = dt * complex(vx, vy)
        o += complex(x, y)
    else:
        o = np.empty(N, dtype=np.complex128)
        o.fill(complex(x, y))
    turning = spec.time_skew and om != 0.0
    world = ((th + om * dt) + plan.angles) if turning else (th + plan.angles)
    d = np.empty(N, dtype=np.complex128)
    d.real = np.cos(world)
    d.imag = np.sin(world)
    # Broad-phase hint: the origins lie on a segment (linear motion), so their bounding circle is known;
    # beam angles relative to the middle beam increase with the mirror unless the robot turns against it
    # faster than the mirror (2 pi / mirror_period, 157 rad/s for the S300), which is checked.
    a_ref = float(world[N // 2])
    rel = world - a_ref
    hint = None
    if (not turning or plan.step + om * spec.beam_period > 0) and -math.pi <= rel[0] and rel[-1] <= math.pi:
        if moving:
            c = plan.dt_mid
            o_ref = complex(x + vx * c, y + vy * c)
            d_o = math.hypot(vx, vy) * plan.dt_half * (1 + 1e-12)
        else:
            o_ref, d_o = complex(x, y), 0.0
        hint = (o_ref, d_o, a_ref, rel, None, plan.dt_first, plan.dt_last)
    return o, d, dt, world, hint


def sweep_rays(spec: ScannerSpec, geometry: SweepGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The centre rays of one sweep in the world frame.

    Beam ``i`` is measured at ``t_ref + dt_i`` (``spec.beam_time_offsets()``); the scanner has then moved
    to ``pose + twist dt_i``. Returns ``origins (N, 2)``, ``directions (N, 2)`` unit, ``dt (N,)`` and the
    world angles ``(N,)`` of the directions. The rays across a beam's spot (the echo model) turn it by
    ``sweep_offsets(spec)`` (see ``crowdsim.sensor.raycast.cast_spots``).
    """
    o, d, dt, world, _ = _sweep(spec, geometry)
    N = dt.shape[0]
    return o.view(np.float64).reshape(N, 2), d.view(np.float64).reshape(N, 2), dt, world


def sweep_offsets(spec: ScannerSpec) -> np.ndarray | None:
    """(K,) angles of the rays across a spot relative to each beam's centre ray, or None without echoes."""
    return _plan(spec).offsets


def measure(spec: ScannerSpec, geometry: SweepGeometry, time: float,
            rng: np.random.Generator | None) -> Scan:
    """Simulate one scan of ``spec`` over ``geometry`` with reference time ``time`` (its middle beam).

    The pipeline, per beam:

    1. Geometry (exact, float64, ``crowdsim.sensor.raycast``): ``K = spec.spot_rays`` rays across the beam's spot
       (one, the centre ray, with ``spec.echoes`` off), each from where the scanner is at the beam's time,
       against the opaque walls and against each circle where it is at that time. Glass is passed through.
    2. Echoes (:mod:`crowdsim.sensor.echoes`): the power each ray returns (reflectivity, incidence, range), the
       echoes they form (overlapping within ``spec.echo_separation``), and the first echo strong enough to
       be detected (``spec.reflectivity_limit``: against the threshold of ``reference_reflectivity`` at
       ``reference_range``, over the beam's log-normal fluctuation ``detection_sigma``; without the limit
       every echo is detected). Gives ``exact_ranges`` and the labels (the surface that gave the echo most
       of its light).
    3. ``+ range_bias``, ``+ N(0, noise_sigma)``, rounding to the nearest multiple of ``range_resolution``;
       anything ``> max_range``, ``< min_range`` or not positive, and a random dropout (``dropout_prob``),
       becomes no return. No return is exactly ``spec.no_return``, and ``beam_return`` says why
       (:class:`~detector.data.labels.ReturnCause`).

    With ``spec.ideal()`` the reported ranges equal ``exact_ranges``, the centre ray's exact range (to
    1e-9 m), wherever a surface is in range and not nearer than ``min_range``. Randomness only from ``rng``,
    drawn for all N beams in this order when the spec needs it: the fluctuation, the noise, the dropout;
    so equal inputs give equal scans. ``rng`` may be None when the spec needs none.
    """
    time = _checked_args(spec, geometry, time, rng)
    plan = _plan(spec)
    g = geometry
    o, d, dt, world, hint = _sweep(spec, g, plan)
    t, hit, cos = _cast(spec, plan, g, o, d, dt, world, hint)
    threshold, noise, keep = _draws(spec, rng)
    hk = hit.T                                              # (K, N) contiguous
    echo, label = _spot_echoes(spec, plan, g, t, hit, hk, cos, threshold)
    ranges, ok, in_range, not_near = _reported(spec, echo, noise, keep)
    cause = _return_causes(spec, g, o, d, dt, world, hk, echo, ok, in_range, not_near, keep)
    # the truth keeps an echo the sensor then discarded (too near, noise past max_range, dropout): what was
    # there; beam_return says why it was not reported
    exact = np.where(np.isfinite(echo), echo, spec.no_return)
    # labels: one lookup in [walls..., circles..., nothing] (label -1 takes the last entry)
    walls_obj, walls_part = _wall_labels(g.seg_a.shape[0])
    table = np.concatenate((walls_obj, g.circ_object, _NO_OBJECT))
    ptable = np.concatenate((walls_part, g.circ_part, _NOTHING))
    return Scan(time=time, ranges=ranges, exact_ranges=exact, beam_object=table[label], beam_part=ptable[label],
                beam_return=cause, beam_angles=plan.angles)


# The stages of :func:`measure`, in the order it runs them. Each works on all N beams at once, with the very
# numpy calls (and so the very floating-point operations and random draws) of the one-piece function it was
# split from: the world digests and the recorded data sets depend on them bit for bit.

def _checked_args(spec: ScannerSpec, geometry: SweepGeometry, time: float, rng: Any) -> float:
    """``time`` as a float, after :func:`measure`'s TypeErrors (in this order: spec, geometry, time, rng)."""
    if not isinstance(spec, ScannerSpec):
        raise TypeError(f"measure: spec must be a ScannerSpec, got {type(spec).__name__}")
    if not isinstance(geometry, SweepGeometry):
        raise TypeError(f"measure: geometry must be a SweepGeometry, got {type(geometry).__name__}")
    time = float(time)
    limit = spec.reflectivity_limit
    needs_rng = spec.noise_sigma > 0 or spec.dropout_prob > 0 or (limit and spec.detection_sigma > 0)
    if needs_rng and not isinstance(rng, np.random.Generator):
        raise TypeError(f"measure: spec {spec.name!r} has noise, dropout or a fluctuating detection and needs a "
                        f"numpy Generator, got {type(rng).__name__}")
    return time


def _cast(spec: ScannerSpec, plan: _Plan, g: SweepGeometry, o, d, dt, world, hint) -> tuple:
    """Stage 1, the geometry: ``(t, hit, cos)``, (N, K) each, ``cos`` None where no light is weighed."""
    sa, sb, cc, cv, cr = g._complex
    # incidence only where light is weighed: the reflectivity limit, or echoes across surfaces
    if spec.reflectivity_limit or plan.sub is not None:
        t, hit, cos = raycast_prepared(o, d, plan.sub, dt, world, sa, sb, cc, cv, cr, spec.max_range, True, hint,
                                       incidence=True)                                    # (N, K) views
        return t, hit, cos
    t, hit = raycast_prepared(o, d, plan.sub, dt, world, sa, sb, cc, cv, cr, spec.max_range, True, hint)
    return t, hit, None


def _draws(spec: ScannerSpec, rng: np.random.Generator | None) -> tuple:
    """The random draws, in a fixed order: ``(threshold, noise, keep)``, (N,) each or None where the spec has
    no reflectivity limit, no noise, no dropout."""
    N = spec.num_beams
    limit = spec.reflectivity_limit
    # (one standard-normal call for the fluctuation and the noise: the same numbers as two calls, since the
    # generator draws them in sequence and normal(0, s) is s times a standard normal)
    threshold = noise = None
    fluct = limit and spec.detection_sigma > 0
    if fluct or spec.noise_sigma > 0:
        z = rng.standard_normal(N * (fluct + (spec.noise_sigma > 0)))
        if fluct:
            threshold = np.exp(z[:N] * -spec.detection_sigma)
            threshold *= spec.detection_threshold
        if spec.noise_sigma > 0:
            noise = z[N * fluct:] * spec.noise_sigma
    if limit and threshold is None:
        threshold = np.full(N, spec.detection_threshold)
    keep = rng.random(N) >= spec.dropout_prob if spec.dropout_prob > 0 else None
    return threshold, noise, keep


def _spot_echoes(spec: ScannerSpec, plan: _Plan, g: SweepGeometry, t, hit, hk, cos, threshold) -> tuple:
    """Stage 2, the echoes: each beam's detected echo range (inf: none) and its label (the index of the
    surface in [walls..., circles...], -1: nothing), (N,) each. ``hk`` is ``hit.T``."""
    limit = spec.reflectivity_limit
    c = plan.centre
    t_c, hit_c = t[:, c], hit[:, c]
    # the power every ray returns (echoes.spot_power: (1/K) rho cos / t^2, 0 where it hit nothing)
    if limit or plan.sub is not None:
        reflectivity = np.concatenate((g.seg_reflectivity, g.circ_reflectivity, _ZERO))   # hit -1: nothing, 0
    # spots whose rays all hit the same surface (or all nothing) and the others, the candidates for echoes
    # (row by row: numpy's axis reductions cost more than K - 1 comparisons of N values)
    same = None
    for k in range(1, hk.shape[0]):
        e = hk[k] == hk[0]
        same = e if same is None else (same & e)
    cand = _EMPTY if same is None else (~same).nonzero()[0]
    # every spot as if it lay on its centre ray's surface; the candidates are overwritten below
    echo = t_c.copy()
    label = hit_c.copy()
    if limit:
        # a spot wholly on one surface: its power from the centre ray (the spot fills it): rho cos < threshold
        # t^2 (no division: t is inf where nothing was hit, and then rho = cos = 0)
        weak = reflectivity[hit_c] * cos[:, c] < threshold * (t_c * t_c)
        echo[weak] = np.inf
        label[weak] = -1
    # spots across several surfaces (or partly on nothing): their echoes
    if cand.size:
        tc, hc = t[cand], hit[cand]                                    # (n, K)
        power = echoes.spot_power(tc, reflectivity[hc], cos[cand])
        thr = threshold[cand] if limit else np.full(cand.size, echoes.ANY_LIGHT)
        echo[cand], label[cand], _ = echoes.resolve_spots(tc, hc, power, spec.echo_separation, thr)
    return echo, label


def _reported(spec: ScannerSpec, echo, noise, keep) -> tuple:
    """Stage 3, the sensor's own errors: ``(ranges, ok, in_range, not_near)``, the reported ranges and the
    masks of the beams that report one, lie within ``max_range`` and are not too near."""
    r = echo + noise if noise is not None else echo.copy()
    if spec.range_bias != 0.0:
        r += spec.range_bias
    # a beam without an echo is inf here and stays so (noise and bias are finite): `r <= max_range` drops it
    if spec.range_resolution > 0:
        r = np.rint(r / spec.range_resolution) * spec.range_resolution    # what np.round(x) computes
    in_range = r <= spec.max_range
    not_near = (r >= spec.min_range) if spec.min_range > 0 else (r > 0.0)   # nan fails every comparison
    ok = in_range & not_near
    if keep is not None:
        ok &= keep
    return np.where(ok, r, spec.no_return), ok, in_range, not_near


def _return_causes(spec: ScannerSpec, g: SweepGeometry, o, d, dt, world, hk, echo, ok, in_range, not_near,
                   keep) -> np.ndarray:
    """Why each beam that reports nothing does so, (N,) int8 :class:`ReturnCause` (0 where it reports)."""
    N = spec.num_beams
    cause = np.zeros(N, dtype=np.int8)
    if np.count_nonzero(ok) < N:                           # (count_nonzero: cheaper than .all())
        any_hit = np.maximum.reduce(hk, axis=0) >= 0          # (the ufunc's reduce: less overhead than .max)
        found = np.isfinite(echo)
        cause[~found & any_hit] = ReturnCause.TOO_DARK
        empty = ~found & ~any_hit
        cause[empty] = ReturnCause.OUT_OF_RANGE
        if g.glass_a.shape[0] and np.count_nonzero(empty):
            e = np.flatnonzero(empty)
            tg, _ = cast_rays(o[e].view(np.float64).reshape(-1, 2), d[e].view(np.float64).reshape(-1, 2), dt[e],
                              g.glass_a, g.glass_b, _NO_CIRCLES, _NO_CIRCLES, _NO_RADII, spec.max_range,
                              ray_angles=world[e])
            cause[e[np.isfinite(tg)]] = ReturnCause.GLASS
        cause[found & ~in_range] = ReturnCause.OUT_OF_RANGE
        cause[found & in_range & ~not_near] = ReturnCause.TOO_NEAR
        if keep is not None:
            cause[found & in_range & not_near & ~keep] = ReturnCause.DROPOUT
    return cause


_EMPTY = np.zeros(0, dtype=np.int64)
_ZERO = np.zeros(1)
_NO_OBJECT = np.array([NO_OBJECT], dtype=np.int64)
_NOTHING = np.array([Part.NOTHING], dtype=np.int8)
_WALL_LABELS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _wall_labels(S: int) -> tuple[np.ndarray, np.ndarray]:
    """(S,) NO_OBJECT and (S,) Part.WALL, the labels of S walls (cached per S)."""
    w = _WALL_LABELS.get(S)
    if w is None:
        w = (np.full(S, NO_OBJECT, dtype=np.int64), np.full(S, int(Part.WALL), dtype=np.int8))
        if len(_WALL_LABELS) < 256:
            _WALL_LABELS[S] = w
    return w


_NO_CIRCLES = np.zeros((0, 2))
_NO_RADII = np.zeros(0)


