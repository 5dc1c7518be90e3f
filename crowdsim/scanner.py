"""The scanner model: one frozen :class:`ScannerSpec` holds every property of a 2D lidar.

The DROW preset is a SICK S300 as DROW recorded it (SPEC section 3): 450 beams at 0.5 deg,
a 40 ms mirror period, one scan delivered every second rotation (12.5 Hz), 1 cm range
resolution and 29.96 m for "no return". Beam ``i`` of ``N`` points at
``(i - (N-1)/2) * increment`` in the laser frame (x forward, y left, CCW positive), so beam 0 is
the rightmost one and is measured first: the mirror turns right to left.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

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
        """Beam directions in the laser frame (float64, (N,)); beam 0 is the rightmost. The one source of beam angles."""
        return (np.arange(self.num_beams, dtype=np.float64) - (self.num_beams - 1) / 2.0) * self.angle_increment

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
        """Build a spec from a mapping; ``base = "<preset>"`` starts from a preset. Unknown keys are rejected."""
        data = dict(data)
        base = data.pop("base", None)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown scanner field(s) {unknown}; known fields: {sorted(known)}")
        if base is not None and base not in PRESETS:
            raise ValueError(f"{source}: unknown base preset {base!r}; presets: {sorted(PRESETS)}")
        start = PRESETS[base] if base is not None else cls()
        try:
            return dataclasses.replace(start, **data)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> "ScannerSpec":
        """Load a user's lidar from a TOML (or JSON) file with the same field names as this class."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ValueError(f"{path}: cannot read scanner file: {e}") from None
        try:
            data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (ValueError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{path}: not a valid scanner file: {e}") from None
        data = data.get("scanner", data)
        return cls.from_dict(data, source=str(path))


PRESETS: dict[str, ScannerSpec] = {
    "drow": ScannerSpec(),
    "s300_full": ScannerSpec(name="s300_full", num_beams=541),
    # JRDB-like: a panoramic ring of 1091 beams (two merged SICK LMS500 in JRDB), 15 Hz.
    "jrdb_like": ScannerSpec(name="jrdb_like", num_beams=1091, angle_increment=2 * math.pi / 1091,
                             mirror_period=1 / 15, rotations_per_scan=1, mounting_height=0.42),
}


def get_scanner(name_or_path: str | Path | ScannerSpec) -> ScannerSpec:
    """A preset by name (``drow``, ``s300_full``, ``jrdb_like``) or a user's scanner file (TOML/JSON)."""
    if isinstance(name_or_path, ScannerSpec):
        return name_or_path
    key = str(name_or_path)
    if key in PRESETS:
        return PRESETS[key]
    p = Path(key)
    if p.suffix in (".toml", ".json"):
        return ScannerSpec.from_file(p)
    raise ValueError(f"unknown scanner {key!r}: use a preset {sorted(PRESETS)} or a .toml/.json scanner file")
