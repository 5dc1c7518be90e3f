"""What the laser sees of a surface: its diffuse reflectivity at the S300's wavelength, or that it passes light.

Every wall, pillar, obstacle, leg, walking aid and robot in crowdsim has a :class:`Material`. The scanner
(:func:`crowdsim.sensor.measurement.measure`) returns an echo from a surface only when enough of its light comes back:
the received power of a Lambertian surface is ``reflectivity * cos(incidence) / range^2`` (per unit of the
spot it covers), compared with the scanner's detection threshold (``ScannerSpec.reference_reflectivity``
at ``reference_range``). Transparent materials (glass) pass the beam on to whatever lies behind them.

Reflectivities are diffuse reflectances ("remission") at 905 nm, the wavelength of the S300's pulsed laser
diode (S300 operating instructions, 8010948, technical data). Sources for the defaults below:

- SICK's remission table of reference materials, printed in the operating instructions of its time-of-flight
  scanners (e.g. LMS1xx, TiM5xx): black rubber 2 %, black photo card 10 %, grey concrete 18 %, untreated
  wood 20-40 %, grey PVC 50 %, white paper / white matt paint 80-90 %; the safety standard's black test
  piece is 1.8 % (IEC 61496-3). White matt paint is the 90 % reference target of lidar data sheets.
- Textiles at 905 nm (NIR) are brighter than they look: many dyes, indigo among them, are transparent in
  the near infrared, so that the fibre's own reflectance shows. Measured NIR reflectances of clothing span
  about 5 % (carbon-black dyed synthetics) to 60 % (light cotton); denim is around 30-40 %, skin 40-60 %
  (e.g. the 900 nm reflectance spectra of fabrics and skin in the remote-sensing and lidar-safety
  literature; Kashani et al. 2015, "A review of LiDAR radiometric processing", for the cos/R^2 law).
- Glass: clear float glass transmits about 90 % at 905 nm and reflects 4 % specularly (Fresnel, n = 1.5):
  back into the receiver only at normal incidence, which is ignored here. It passes the beam.

A scene's own materials (scenario files, ``[materials]``) are added to :data:`MATERIALS` for that scenario.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ["Material", "MATERIALS", "DEFAULT_WALL", "get_material", "material_from_dict",
           "CLOTHING", "WALKER_TUBES", "WHEELCHAIR_TYRES", "WHEELCHAIR_FRAME", "ROBOT_BODY"]


@dataclass(frozen=True)
class Material:
    """A surface as the laser sees it.

    Fields:
        name: the name scenario files use.
        reflectivity: diffuse reflectance at 905 nm, in (0, 10] (above 1: retro-reflectors, which return far
            more light toward the source than a white Lambertian surface).
        transparent: the beam passes through it (glass); reflectivity is then ignored.
    """

    name: str
    reflectivity: float
    transparent: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Material: field 'name' = {self.name!r}: must be a non-empty string")
        r = self.reflectivity
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or not 0 < r <= 10:
            raise ValueError(f"Material {self.name!r}: field 'reflectivity' = {r!r}: must be a number in (0, 10]")
        object.__setattr__(self, "reflectivity", float(r))
        if not isinstance(self.transparent, bool):
            raise ValueError(f"Material {self.name!r}: field 'transparent' = {self.transparent!r}: must be true or false")


#: the built-in materials (reflectivity at 905 nm; sources in the module docstring). Where no table gives the
#: value ("estimate" below), it is placed between the SICK table's neighbours by what the surface is; the
#: check on them together is ``crowdsim-stats``' no-return share and its too-dark causes on the default scenes
MATERIALS: dict[str, Material] = {m.name: m for m in (
    Material("white_paint", 0.85),        # white matt wall paint (the 90 % reference target class)
    Material("painted_wall", 0.60),       # light, slightly soiled wall paint (estimate: between grey PVC 50 % and white 80-90 %)
    Material("concrete", 0.25),           # grey concrete (SICK table: 18 %), a bit lighter when painted over
    Material("wood", 0.35),               # doors and furniture, untreated to varnished
    Material("grey_plastic", 0.50),       # PVC, skirting boards (SICK table: grey PVC 50 %)
    Material("dark_furniture", 0.10),     # dark varnished wood, black upholstery (estimate: the black photo card's 10 %)
    Material("black_rubber", 0.03),       # tyres, door bumpers (SICK table: 2 %)
    Material("steel", 0.40),              # brushed steel posts and frames, diffuse part (estimate)
    Material("aluminium", 0.45),          # anodised tubes of walkers and handrails, diffuse part (estimate)
    Material("glass", 0.04, transparent=True),   # passes the beam (the 4 % Fresnel reflection is specular)
    Material("dark_trousers", 0.08),      # black or navy synthetics
    Material("jeans", 0.35),              # indigo denim (indigo is NIR-transparent)
    Material("light_trousers", 0.55),     # beige, grey or white cotton
    Material("skin", 0.50),               # bare shins, stockings
    Material("robot_shell", 0.30),        # a grey plastic robot base (estimate; only another scanner would see it)
    Material("retroreflector", 8.0),      # reflective tape (SICK: > 2,000 % relative to white; capped here)
)}

DEFAULT_WALL = "painted_wall"
#: (material, share of people) of trouser or skin materials at shin height; each person draws one, and then
#: a reflectivity within +-30 % of it (one garment differs from another of its kind). The shares and the
#: spread are assumptions (no survey of clothing at 905 nm was at hand); the too-dark share of no-returns
#: and the persons' beam counts in ``crowdsim-stats`` / the sidecar are what they move
CLOTHING: tuple[tuple[str, float], ...] = (("dark_trousers", 0.35), ("jeans", 0.30), ("light_trousers", 0.25),
                                           ("skin", 0.10))
WALKER_TUBES = "aluminium"
WHEELCHAIR_TYRES = "black_rubber"
WHEELCHAIR_FRAME = "steel"
ROBOT_BODY = "robot_shell"


def get_material(name: str, extra: Mapping[str, Material] | None = None) -> Material:
    """The material called ``name``: a scenario's own (``extra``) first, then the built-in ones."""
    if extra and name in extra:
        return extra[name]
    if name in MATERIALS:
        return MATERIALS[name]
    known = sorted(set(MATERIALS) | set(extra or ()))
    raise ValueError(f"unknown material {name!r}; known materials: {known}")


def material_from_dict(name: str, data: Mapping[str, Any]) -> Material:
    """A scenario file's ``[materials.<name>]`` table: ``reflectivity`` (required), ``transparent``."""
    if not isinstance(data, Mapping):
        raise ValueError(f"materials.{name} = {data!r}: must be a table with reflectivity (and transparent)")
    unknown = sorted(set(data) - {"reflectivity", "transparent"})
    if unknown:
        raise ValueError(f"materials.{name}: unknown key(s) {unknown}; known keys: ['reflectivity', 'transparent']")
    if "reflectivity" not in data:
        raise ValueError(f"materials.{name}.reflectivity is required")
    return Material(name, data["reflectivity"], data.get("transparent", False))
