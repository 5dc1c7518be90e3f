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

from detector.data.drow import laser_phi

from crowdsim.sensor.echoes import detection_threshold
from crowdsim.errors import ScannerError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


MAX_BEAMS = 100_000        # beams per scan: every array of a scan is this long
MAX_ROTATIONS = 100        # mirror rotations per delivered scan


@dataclass(frozen=True)
class ScannerSpec:
    """Every property of a scanning 2D lidar. Angles in radians, lengths in metres, times in seconds.

    The echo model (:mod:`crowdsim.sensor.echoes`) and where its constants come from:

    - ``beam_divergence`` 12 mrad: not published for the S300; its SICK siblings are 9-15 mrad (SPEC section 3).
    - ``echo_separation`` 0.3 m: two pulses overlap into one echo when their ranges differ by less than about
      ``c tau / 2`` for a pulse of length ``tau``; SPEC section 3 (a pulse of a few ns is a few tens of cm);
      0.3 m is a 2 ns pulse. DROW v2's spike share (0.34 % of valid triples, REALISM.md), which points strung
      across depth edges would raise, is the check (``crowdsim-stats``).
    - ``reference_reflectivity`` 0.9 at ``reference_range`` 30 m: the S300 measures to 30 m on bright targets
      (S300 data sheet). With the ``cos / r^2`` law the same threshold puts a 15 % target at 12.2 m and the
      safety standard's 1.8 % black test piece at 4.2 m: 1.5x the data sheet's safety-rated ranges for those
      (8 m warning field at 15 %, 3 m protective field at 1.8 %, which must hold with contaminated optics), so
      the two data-sheet figures agree with one threshold and a safety margin of 2.3 in power.
    - ``spot_rays`` 3: how finely the spot is sampled (a numerical choice, not a property of the S300): on
      ``crowdsim-generate OUT --recordings 6 --scans 500 --seed 2024`` every ``crowdsim-stats`` figure with 5
      rays equals that with 3 to the digit shown, but for spikes (0.44 % against 0.43 %) and steps (2.03 %
      against 2.01 %); 3 rays cost less (``benchmarks.perf_sim``).
    - ``detection_sigma`` 0.25: the received power of one pulse fluctuates (speckle of a diffuse target,
      receiver noise); 0.25 in ``ln`` power puts the detection probability at 10 % / 90 % at 1.17x / 0.85x the
      50 % range, and at the safety-rated ranges (2.3x the threshold) at 99.95 %. Not published; the check is
      DROW v2's share of flickering no-returns (9.6 % of invalid readings are 1-2 scan runs, REALISM.md).

    Scanner files written for crowdsim 0.1 with ``mixed_pixels``, ``mixed_pixel_threshold`` or
    ``mixed_pixel_subrays`` are refused with a message naming these fields (the meaning changed).
    """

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
    # --- the echo model (crowdsim.sensor.echoes) ---
    echoes: bool = True                    # rays across the spot, their echoes overlapping or apart
    spot_rays: int = 3                     # rays cast across one spot (odd: the middle one is the centre ray)
    echo_separation: float = 0.3           # m: pulses closer in range overlap into one echo (a 2 ns pulse)
    reflectivity_limit: bool = True        # an echo counts only if enough light returns
    reference_reflectivity: float = 0.9    # a white target filling the spot at normal incidence ...
    reference_range: float = 30.0          # ... is detected with probability 1/2 at this range
    detection_sigma: float = 0.25          # std of ln(received power), pulse to pulse (speckle, receiver noise)
    dropout_prob: float = 0.0              # probability that a beam returns nothing for no physical reason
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
        if self.num_beams > MAX_BEAMS:
            bad("num_beams", f"must be <= {MAX_BEAMS:,} (real 2D lidars have at most a few thousand)")
        if (not isinstance(self.rotations_per_scan, int) or isinstance(self.rotations_per_scan, bool)
                or not 1 <= self.rotations_per_scan <= MAX_ROTATIONS):
            bad("rotations_per_scan", f"must be an integer in [1, {MAX_ROTATIONS}]")
        k = self.spot_rays
        if not isinstance(k, int) or isinstance(k, bool) or k < 1 or k % 2 == 0 or k > 63:
            bad("spot_rays", "must be an odd integer in [1, 63] (the middle ray is the beam's centre ray)")
        for name in ("echoes", "reflectivity_limit", "time_skew"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be true or false")
        if not 0 < self.angle_increment:
            bad("angle_increment", "must be positive")
        if (self.num_beams - 1) * self.angle_increment >= 2 * math.pi + 1e-9:
            bad("angle_increment", f"(num_beams - 1) * increment exceeds 360 deg")
        for name in ("mirror_period", "max_range", "no_return", "reference_reflectivity", "reference_range"):
            if not getattr(self, name) > 0:
                bad(name, "must be positive")
        for name in ("min_range", "range_resolution", "noise_sigma", "beam_divergence", "echo_separation",
                     "detection_sigma"):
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

        ``(i - (N-1)/2) * angle_increment``: the formula is the DROW format's (:func:`detector.data.drow.laser_phi`,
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
        """The same geometry and timing with every imperfection off: the centre ray's exact range (to 1e-9 m)
        from every surface in range, whatever its reflectivity."""
        return self.replace(noise_sigma=0.0, range_bias=0.0, range_resolution=0.0, echoes=False,
                            reflectivity_limit=False, dropout_prob=0.0)

    @property
    def detection_threshold(self) -> float:
        """Received power detected with probability 1/2 (:func:`crowdsim.sensor.echoes.detection_threshold`)."""
        return detection_threshold(self.reference_reflectivity, self.reference_range)

    def detection_range(self, reflectivity: float, cos_incidence: float = 1.0) -> float:
        """Range at which a surface filling the spot is detected with probability 1/2, m (before max_range)."""
        return self.reference_range * math.sqrt(reflectivity * cos_incidence / self.reference_reflectivity)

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
        old = sorted(set(data) & set(_REPLACED_FIELDS))
        if old:
            raise ScannerError(f"{source}: scanner field(s) {old} were replaced by the echo model in crowdsim 0.2: "
                               "use echoes (true/false), spot_rays (odd number of rays across the spot) and "
                               "echo_separation (m: pulses closer in range overlap into one echo), and "
                               "reflectivity_limit, reference_reflectivity, reference_range, detection_sigma for "
                               "what returns (see crowdsim.sensor.scanner.ScannerSpec)")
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


_REPLACED_FIELDS = ("mixed_pixels", "mixed_pixel_threshold", "mixed_pixel_subrays")

PRESETS: dict[str, ScannerSpec] = {
    "drow": ScannerSpec(),
    "s300_full": ScannerSpec(name="s300_full", num_beams=541),
    # JRDB-like: a panoramic ring of 1091 beams (two merged SICK LMS500 in JRDB), 15 Hz.
    "jrdb_like": ScannerSpec(name="jrdb_like", num_beams=1091, angle_increment=2 * math.pi / 1091,
                             mirror_period=1 / 15, rotations_per_scan=1, mounting_height=0.42),
}


# by package, not __file__: benchmarks.perf_sim runs this module's source as a baseline, without a __file__
EXAMPLES_DIR = Path(str(importlib.resources.files("crowdsim.sensor").joinpath("scanners")))


def example_scanners() -> dict[str, Path]:
    """The scanner files shipped with crowdsim (``crowdsim/sensor/scanners/*.toml``), by name (their file stem)."""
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


__all__ = ["ScannerSpec", "PRESETS", "get_scanner", "example_scanners"]
