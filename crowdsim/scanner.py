"""The scanner model: one frozen :class:`ScannerSpec` holds every property of a 2D lidar.

The DROW preset is a SICK S300 as DROW recorded it (SPEC section 3): 450 beams at 0.5 deg,
a 40 ms mirror period, one scan delivered every second rotation (12.5 Hz), 1 cm range
resolution and 29.96 m for "no return". Beam ``i`` of ``N`` points at
``(i - (N-1)/2) * increment`` in the laser frame (x forward, y left, CCW positive), so beam 0 is
the rightmost one and is measured first: the mirror turns right to left.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from detector.drow import laser_phi

from crowdsim.errors import ScannerError
from crowdsim.ground_truth import NO_OBJECT, Part, fields_equal
from crowdsim.raycast import _cast_c, _subrays

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class ScannerSpec:
    """Every property of a scanning 2D lidar. Angles in radians, lengths in metres, times in seconds."""

    name: str = "drow"
    num_beams: int = 450
    angle_increment: float = math.radians(0.5)
    mirror_period: float = 0.040           # one full turn of the mirror
    rotations_per_scan: int = 2            # the S300 delivers every second rotation: 12.5 Hz
    max_range: float = 29.95               # farther surfaces give no return
    min_range: float = 0.0                 # nearer surfaces give no return
    no_return: float = 29.96               # the value reported when nothing returns (DROW "N/A")
    range_resolution: float = 0.01         # reported ranges are multiples of this (0 disables)
    noise_sigma: float = 0.012             # statistical range noise, per beam
    range_bias: float = 0.0                # systematic range error of this unit
    beam_divergence: float = 0.012         # full angle of the beam spot; the spot is wider than the spacing
    mixed_pixels: bool = True              # a spot straddling a depth edge returns a range in between
    mixed_pixel_threshold: float = 0.05    # depth gap inside one spot above which it counts as an edge
    mixed_pixel_subrays: int = 5           # rays cast across one beam spot for mixed pixels (odd: one is the centre)
    dropout_prob: float = 0.0              # probability that a beam returns nothing
    mounting_height: float = 0.37          # above the floor: what a person looks like depends on it
    time_skew: bool = True                 # beams measured one after another as the mirror turns

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> None:
            raise ValueError(f"ScannerSpec {self.name!r}: field {field!r} = {getattr(self, field)!r}: {why}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", float) and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
                bad(f.name, "must be a number")
            if isinstance(v, float) and not math.isfinite(v):
                bad(f.name, "must be finite")
        if not isinstance(self.num_beams, int) or isinstance(self.num_beams, bool) or self.num_beams < 2:
            bad("num_beams", "must be an integer >= 2")
        if not isinstance(self.rotations_per_scan, int) or self.rotations_per_scan < 1:
            bad("rotations_per_scan", "must be an integer >= 1")
        k = self.mixed_pixel_subrays
        if not isinstance(k, int) or isinstance(k, bool) or k < 1 or k % 2 == 0 or k > 63:
            bad("mixed_pixel_subrays", "must be an odd integer in [1, 63] (the middle sub-ray is the beam's centre)")
        if not 0 < self.angle_increment:
            bad("angle_increment", "must be positive")
        if (self.num_beams - 1) * self.angle_increment >= 2 * math.pi + 1e-9:
            bad("angle_increment", f"(num_beams - 1) * increment exceeds 360 deg")
        for name in ("mirror_period", "max_range", "no_return"):
            if not getattr(self, name) > 0:
                bad(name, "must be positive")
        for name in ("min_range", "range_resolution", "noise_sigma", "beam_divergence", "mixed_pixel_threshold"):
            if getattr(self, name) < 0:
                bad(name, "must not be negative")
        if not 0.0 <= self.dropout_prob <= 1.0:
            bad("dropout_prob", "must lie in [0, 1]")
        if self.min_range >= self.max_range:
            bad("min_range", f"must be below max_range = {self.max_range}")
        if self.mounting_height <= 0 or self.mounting_height > 2.5:
            bad("mounting_height", "must lie in (0, 2.5] m")
        if self.beam_divergence >= 0.5:
            bad("beam_divergence", "must be below 0.5 rad (a full angle; real scanners: about 0.01)")

    # --- geometry and timing -------------------------------------------------------------
    @property
    def fov(self) -> float:
        """Angle from the first to the last beam: (N-1) x increment (224.5 deg for DROW)."""
        return (self.num_beams - 1) * self.angle_increment

    @property
    def scan_period(self) -> float:
        """Time between two delivered scans (0.08 s for the S300)."""
        return self.mirror_period * self.rotations_per_scan

    @property
    def scan_rate(self) -> float:
        return 1.0 / self.scan_period

    @property
    def beam_period(self) -> float:
        """Time between two consecutive beams (55.6 us for 0.5 deg at 40 ms a turn)."""
        return self.mirror_period * self.angle_increment / (2 * math.pi)

    @property
    def sweep_duration(self) -> float:
        """Time from the first to the last beam of one scan."""
        return (self.num_beams - 1) * self.beam_period

    @property
    def panoramic(self) -> bool:
        return self.num_beams * self.angle_increment >= 2 * math.pi - 1e-9

    def beam_angles(self) -> np.ndarray:
        """Beam directions in the laser frame (float64, (N,)); beam 0 is the rightmost. The one source of beam angles.

        ``(i - (N-1)/2) * angle_increment``: the formula is the DROW format's (:func:`detector.drow.laser_phi`,
        which the detector layer uses when no scanner is given), so simulator and detector cannot disagree.
        """
        return laser_phi(self.num_beams, self.angle_increment)

    def beam_time_offsets(self) -> np.ndarray:
        """When each beam is measured relative to the scan's reference time (its middle beam), (N,) float64.

        All zeros when ``time_skew`` is off (an idealised scanner that sees the world at one instant).
        """
        if not self.time_skew:
            return np.zeros(self.num_beams)
        return (np.arange(self.num_beams, dtype=np.float64) - (self.num_beams - 1) / 2.0) * self.beam_period

    # --- variants and files ----------------------------------------------------------------
    def replace(self, **changes: Any) -> "ScannerSpec":
        return dataclasses.replace(self, **changes)

    def ideal(self) -> "ScannerSpec":
        """The same geometry and timing with every imperfection off: exact ranges (to 1e-9 m)."""
        return self.replace(noise_sigma=0.0, range_bias=0.0, range_resolution=0.0, mixed_pixels=False,
                            dropout_prob=0.0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> "ScannerSpec":
        """Build a spec from a mapping; ``base = "<preset>"`` starts from a preset. Unknown keys are rejected.

        Raises:
            ScannerError: naming ``source`` and the field.
        """
        if not isinstance(data, Mapping):
            raise ScannerError(f"{source}: expected a table of scanner fields, got {type(data).__name__}")
        data = dict(data)
        base = data.pop("base", None)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(map(str, set(data) - known))
        if unknown:
            raise ScannerError(f"{source}: unknown scanner field(s) {unknown}; known fields: {sorted(known)}")
        if base is not None and (not isinstance(base, str) or base not in PRESETS):
            raise ScannerError(f"{source}: unknown base preset {base!r}; presets: {sorted(PRESETS)}")
        start = PRESETS[base] if base is not None else cls()
        try:
            return dataclasses.replace(start, **data)
        except (TypeError, ValueError) as e:
            raise ScannerError(f"{source}: {e}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> "ScannerSpec":
        """Load a user's lidar from a TOML (or JSON) file with the same field names as this class."""
        path = Path(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ScannerError(f"{path}: cannot read scanner file: {e}") from None
        try:
            data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (ValueError, tomllib.TOMLDecodeError) as e:
            raise ScannerError(f"{path}: not a valid scanner file: {e}") from None
        if isinstance(data, Mapping):
            data = data.get("scanner", data)
        return cls.from_dict(data, source=str(path))


PRESETS: dict[str, ScannerSpec] = {
    "drow": ScannerSpec(),
    "s300_full": ScannerSpec(name="s300_full", num_beams=541),
    # JRDB-like: a panoramic ring of 1091 beams (two merged SICK LMS500 in JRDB), 15 Hz.
    "jrdb_like": ScannerSpec(name="jrdb_like", num_beams=1091, angle_increment=2 * math.pi / 1091,
                             mirror_period=1 / 15, rotations_per_scan=1, mounting_height=0.42),
}


# by package, not __file__: benchmarks.perf_sim runs this module's source as a baseline, without a __file__
EXAMPLES_DIR = Path(str(importlib.resources.files("crowdsim").joinpath("scanners")))


def example_scanners() -> dict[str, Path]:
    """The scanner files shipped with crowdsim (``crowdsim/scanners/*.toml``), by name (their file stem)."""
    return {p.stem: p for p in sorted(EXAMPLES_DIR.glob("*.toml"))}


def get_scanner(name_or_path: str | Path | ScannerSpec) -> ScannerSpec:
    """A preset by name (``drow``, ``s300_full``, ``jrdb_like``), a shipped example file by name
    (:func:`example_scanners`) or a user's scanner file (TOML/JSON).

    Raises:
        ScannerError: an unknown name, or a file that cannot be read or holds a bad field.
    """
    if isinstance(name_or_path, ScannerSpec):
        return name_or_path
    key = str(name_or_path)
    if key in PRESETS:
        return PRESETS[key]
    examples = example_scanners()
    if key in examples:
        return ScannerSpec.from_file(examples[key])
    p = Path(key)
    if p.suffix in (".toml", ".json"):
        return ScannerSpec.from_file(p)
    raise ScannerError(f"unknown scanner {key!r}: use a preset {sorted(PRESETS)}, a shipped example "
                       f"{sorted(examples)} or a .toml/.json scanner file")


# =====================================================================================================
# The measurement: one sweep of the laser over a world, with the sensor's imperfections.
# =====================================================================================================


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

    S static segments (walls; polygons are given as their edges, see ``crowdsim.raycast.polygon_edges``)
    and C circles (legs, walking-aid tubes, pillars). Arrays are converted to C-contiguous float64 /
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
        if C and not self.circ_radius.min() > 0:
            k = int(np.flatnonzero(~(self.circ_radius > 0))[0])
            raise ValueError(f"{own}: field 'circ_radius'[{k}] = {self.circ_radius[k]!r}: radii must be positive")
        # one sum per array is the cheap test (one is built per scan); nan/inf anywhere make it non-finite
        for name in ("seg_a", "seg_b", "circ_center", "circ_velocity", "scanner_pose", "scanner_twist"):
            a = getattr(self, name)
            if not math.isfinite(float(a.sum())) and not np.all(np.isfinite(a)):
                raise ValueError(f"{own}: field {name!r} holds non-finite values")

    @classmethod
    def build(cls, *, seg_a: Any = None, seg_b: Any = None, circ_center: Any = None, circ_velocity: Any = None,
              circ_radius: Any = None, circ_object: Any = None, circ_part: Any = None,
              scanner_pose: Any = (0.0, 0.0, 0.0), scanner_twist: Any = (0.0, 0.0, 0.0)) -> "SweepGeometry":
        """Convenience constructor: missing walls/circles are empty, velocities zero, objects NO_OBJECT,
        parts WALL (so a bare list of circles is a set of pillars)."""
        seg_a = np.zeros((0, 2)) if seg_a is None else seg_a
        seg_b = np.zeros((0, 2)) if seg_b is None else seg_b
        cc = np.zeros((0, 2)) if circ_center is None else np.asarray(circ_center, dtype=np.float64)
        C = cc.shape[0] if cc.ndim == 2 else 0
        return cls(seg_a=seg_a, seg_b=seg_b, circ_center=cc,
                   circ_velocity=np.zeros((C, 2)) if circ_velocity is None else circ_velocity,
                   circ_radius=np.zeros(C) if circ_radius is None else circ_radius,
                   circ_object=np.full(C, NO_OBJECT) if circ_object is None else circ_object,
                   circ_part=np.full(C, int(Part.WALL)) if circ_part is None else circ_part,
                   scanner_pose=scanner_pose, scanner_twist=scanner_twist)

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
    describe the geometry along each beam's centre ray at that beam's own time (labels are kept for beams
    the sensor dropped or reported as no return, e.g. nearer than ``min_range``: mask them with
    ``ranges == spec.no_return`` where needed). Equality compares every array.
    """

    time: float                # reference time (the middle beam)
    ranges: np.ndarray         # (N,) float64, what the sensor reports (no_return where nothing returned)
    exact_ranges: np.ndarray   # (N,) float64, the true distance along the centre ray (no_return where none)
    beam_object: np.ndarray    # (N,) int64, agent id hit by the centre ray, or NO_OBJECT
    beam_part: np.ndarray      # (N,) int8, Part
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
    offsets: np.ndarray | None  # (K,) sub-ray angles across the spot, or None without mixed pixels
    sub: tuple | None       # raycast._subrays(offsets)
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
    K = spec.mixed_pixel_subrays
    offsets = None
    if spec.mixed_pixels and K > 1 and spec.beam_divergence > 0:
        # K sub-rays at the centres of K equal slices of the spot (full angle beam_divergence); the middle
        # one has offset exactly 0, so it is bitwise the centre ray.
        offsets = ((np.arange(K) + 0.5) / K - 0.5) * spec.beam_divergence
        offsets[K // 2] = 0.0
    for a in (angles, dt, offsets):
        if a is not None:
            a.flags.writeable = False
    first, last = float(dt[0]), float(dt[-1])
    p = _Plan(angles=angles, dt=dt, offsets=offsets, sub=None if offsets is None else _subrays(offsets),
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
    o = np.empty(N, dtype=np.complex128)
    moving = spec.time_skew and (vx != 0.0 or vy != 0.0)
    if moving:
        o.real = x + vx * dt
        o.imag = y + vy * dt
    else:
        o[:] = complex(x, y)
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
    world angles ``(N,)`` of the directions. The sub-rays of a beam (mixed pixels) turn its direction by
    ``sweep_offsets(spec)`` (see ``crowdsim.raycast.cast_spots``).
    """
    o, d, dt, world, _ = _sweep(spec, geometry)
    N = dt.shape[0]
    return o.view(np.float64).reshape(N, 2), d.view(np.float64).reshape(N, 2), dt, world


def sweep_offsets(spec: ScannerSpec) -> np.ndarray | None:
    """(K,) angles of the mixed-pixel sub-rays relative to each beam's centre ray, or None when off."""
    return _plan(spec).offsets


def measure(spec: ScannerSpec, geometry: SweepGeometry, time: float,
            rng: np.random.Generator | None) -> Scan:
    """Simulate one scan of ``spec`` over ``geometry`` with reference time ``time`` (its middle beam).

    The pipeline, per beam:

    1. Geometry (exact, float64, ``crowdsim.raycast``): the beam's centre ray from where the scanner is at
       the beam's time, against walls and against each circle where it is at that time. Gives
       ``exact_ranges`` and the labels (what the centre ray hit).
    2. Mixed pixels (``spec.mixed_pixels``): ``K = spec.mixed_pixel_subrays`` sub-rays across the spot
       (full angle ``spec.beam_divergence``, at the centres of K equal slices; the middle one is the centre
       ray), each from the beam's origin at the beam's time. The spot straddles a depth edge when two
       successive sub-rays that hit something hit different surfaces at depths more than
       ``spec.mixed_pixel_threshold`` apart; then the return is the mean depth of the sub-rays that hit
       something: for two surfaces, the near range plus the fraction of the spot on the far surface times
       the gap. Why: the S300 is a pulsed time-of-flight sensor; a spot straddling an edge returns the sum
       of two echoes, and the time its receiver detects moves from the near to the far echo as the far
       echo's share grows, which strings the SICK "veiling points" between a leg and the wall behind it.
       Sub-rays that see nothing within range send no echo: they neither pull the range outward nor count
       as a far surface, so a leg edge against empty space gives no veiling points; nor does a spot return
       anything unless its centre ray hits (for one convex object: unless at least half of the spot lies on
       it, a stand-in for the receiver's detection threshold). Surfaces that meet inside the spot at about
       the same depth (a wall corner) are no edge, and a spot on one surface keeps the centre range however
       oblique. Labels stay the centre ray's.
    3. ``+ range_bias``, ``+ N(0, noise_sigma)``, dropout (no return with ``dropout_prob``), rounding to
       the nearest multiple of ``range_resolution``, then anything ``< min_range``, ``> max_range`` or not
       positive becomes no return. No return is exactly ``spec.no_return``.

    With ``spec.ideal()`` the reported ranges equal ``exact_ranges`` (exact to 1e-9 m) wherever the surface
    is not nearer than ``min_range``. Randomness only from ``rng`` (noise first, then dropout, each drawn
    for all N beams when enabled), so equal inputs give equal scans; ``rng`` may be None when the spec
    needs none.
    """
    if not isinstance(spec, ScannerSpec):
        raise ValueError(f"measure: spec must be a ScannerSpec, got {type(spec).__name__}")
    if not isinstance(geometry, SweepGeometry):
        raise ValueError(f"measure: geometry must be a SweepGeometry, got {type(geometry).__name__}")
    time = float(time)
    needs_rng = spec.noise_sigma > 0 or spec.dropout_prob > 0
    if needs_rng and not isinstance(rng, np.random.Generator):
        raise ValueError(f"measure: spec {spec.name!r} has noise or dropout and needs a numpy Generator, "
                         f"got {type(rng).__name__}")
    plan = _plan(spec)
    N = spec.num_beams
    g = geometry
    o, d, dt, world, hint = _sweep(spec, g, plan)
    sa, sb, cc, cv, cr = g._complex
    c = plan.centre
    t, hit = _cast_c(o, d, plan.sub, dt, world, sa, sb, cc, cv, cr, spec.max_range, True, hint)  # (N, K) views
    t_c, hit_c = t[:, c], hit[:, c]
    r = t_c.copy()
    if plan.sub is not None:
        _mix(r, t, hit, c, spec.mixed_pixel_threshold)
    has = np.isfinite(t_c)                   # (hit_c == -1 exactly where t_c is inf)
    exact = np.where(has, t_c, spec.no_return)
    # labels: one lookup in [walls..., circles..., nothing] (hit -1 takes the last entry)
    S = g.seg_a.shape[0]
    C = g.circ_object.shape[0]
    table = np.empty(S + C + 1, dtype=np.int64)
    table[:S] = NO_OBJECT
    table[S:S + C] = g.circ_object
    table[-1] = NO_OBJECT
    beam_object = table[hit_c]
    ptable = np.empty(S + C + 1, dtype=np.int8)
    ptable[:S] = Part.WALL
    ptable[S:S + C] = g.circ_part
    ptable[-1] = Part.NOTHING
    beam_part = ptable[hit_c]

    if spec.range_bias != 0.0:
        r += spec.range_bias
    if spec.noise_sigma > 0:
        r += rng.normal(0.0, spec.noise_sigma, N)
    # a beam without a hit is inf here and stays so (noise and bias are finite): `r <= max_range` drops it
    if spec.dropout_prob > 0:
        keep = rng.random(N) >= spec.dropout_prob
    else:
        keep = None
    if spec.range_resolution > 0:
        r = np.rint(r / spec.range_resolution) * spec.range_resolution    # what np.round(x) computes
    # in [min_range, max_range] and positive (min_range >= 0, so `r >= min_range` implies `r > 0` unless
    # it is 0); nan fails every comparison
    ok = r <= spec.max_range
    ok &= (r >= spec.min_range) if spec.min_range > 0 else (r > 0.0)
    if keep is not None:
        ok &= keep
    ranges = np.where(ok, r, spec.no_return)
    return Scan(time=time, ranges=ranges, exact_ranges=exact, beam_object=beam_object, beam_part=beam_part,
                beam_angles=plan.angles)


def _mix(r: np.ndarray, t: np.ndarray, hit: np.ndarray, centre: int, threshold: float) -> None:
    """Mixed pixels, in place on ``r`` (N,): see :func:`measure`. ``t``, ``hit``: (N, K) sub-ray results,
    (N, K) views of C-contiguous (K, N) arrays as the raycaster returns them."""
    tk, hk = t.T, hit.T                 # (K, N): reductions over the sub-rays run along contiguous memory
    h_c = hk[centre]
    # candidates: the centre ray hits, and some sub-ray hits another primitive
    other = hk != h_c
    other &= hk >= 0
    has = other.any(axis=0)
    has &= h_c >= 0
    cand = np.flatnonzero(has)
    if cand.shape[0] == 0:
        return
    hk = hk[:, cand]
    fin = hk >= 0
    every = bool(fin.all())             # no misses (the usual case indoors)
    tk = tk[:, cand] if every else np.where(fin, tk[:, cand], 0.0)    # misses: no echo, no depth
    # a depth edge: successive sub-rays that hit something (misses skipped) hit different primitives at
    # depths that differ by more than the threshold
    if every:                           # successive = adjacent
        jump = hk[1:] != hk[:-1]
        jump &= np.abs(tk[1:] - tk[:-1]) > threshold
    else:
        F = cand.shape[0]
        K = tk.shape[0]
        last = np.maximum.accumulate(np.where(fin, np.arange(K)[:, None], -1), axis=0)  # last hit at or before k
        prev = np.maximum(last[:-1], 0) * F + np.arange(F)                             # flat index into (K, F)
        jump = (fin[1:] & (last[:-1] >= 0) & (hk[1:] != hk.ravel()[prev])
                & (np.abs(tk[1:] - tk.ravel()[prev]) > threshold))
    edge = jump.any(axis=0)
    e = np.flatnonzero(edge)
    if e.size:
        r[cand[e]] = tk[:, e].sum(axis=0) / fin[:, e].sum(axis=0)
