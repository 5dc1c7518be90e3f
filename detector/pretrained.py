"""The detectors shipped with crowdsim, trained on ``crowdsim-generate`` data (see the README for the commands).

    >>> from detector.pretrained import load_pretrained
    >>> det = load_pretrained("DR-SPAAM")            # a streaming detector.Detector
    >>> dets_xy, dets_cls, mask = det(scan)

The weights live in ``detector/weights/`` as half-precision checkpoints (``{"model_state": ...}`` plus
our metadata; :mod:`detector.runtime.checkpoint`), so the published code can load them too.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

#: name -> (file, Detector model name, Detector kwargs). The attention window and DROW's number of
#: scans come from each checkpoint's own ``model_config``, so a retrained file needs no edit here.
PRETRAINED: dict[str, tuple[str, str, dict[str, Any]]] = {
    "DR-SPAAM": ("dr_spaam_crowdsim.pt", "DR-SPAAM", {}),
    "DROW3": ("drow3_crowdsim.pt", "DROW3", {}),
    "DROW": ("drow5_crowdsim.pt", "DROW", {}),
}


def pretrained_path(name: str) -> Path:
    """The shipped checkpoint of ``name`` (``"DR-SPAAM"``, ``"DROW3"`` or ``"DROW"`` for DROW (T=5))."""
    if name not in PRETRAINED:
        raise ValueError(f"no shipped model {name!r}; shipped: {sorted(PRETRAINED)}")
    path = WEIGHTS_DIR / PRETRAINED[name][0]
    if not path.is_file():
        raise FileNotFoundError(f"shipped model {name!r} is missing: {path} (see the README for how to train it)")
    return path


def available() -> list[str]:
    """Names of the shipped models whose weights are present."""
    return [n for n, (f, _, _) in PRETRAINED.items() if (WEIGHTS_DIR / f).is_file()]


def load_pretrained(name: str, **kwargs: Any):
    """A :class:`detector.Detector` with the shipped weights of ``name``; ``kwargs`` go to the Detector."""
    from detector.runtime.detector import Detector

    file, model, defaults = PRETRAINED[name] if name in PRETRAINED else (None, None, None)
    path = pretrained_path(name)
    return Detector(path, model=model, **{**defaults, **kwargs})


# --- factories of the detector protocol (detector.runtime.protocol.BUILTIN) -----------------------------------
def _factory(name: str, beam_angles, scan_period: float, kwargs: dict[str, Any]):
    del scan_period             # the networks see scans, not times
    return load_pretrained(name, beam_angles=beam_angles, **kwargs)


def dr_spaam(*, beam_angles, scan_period: float, **kwargs: Any):
    """The shipped DR-SPAAM as a :mod:`detector.runtime.protocol` factory (``kwargs`` go to :class:`detector.Detector`)."""
    return _factory("DR-SPAAM", beam_angles, scan_period, kwargs)


def drow3(*, beam_angles, scan_period: float, **kwargs: Any):
    """The shipped DROW3 as a :mod:`detector.runtime.protocol` factory."""
    return _factory("DROW3", beam_angles, scan_period, kwargs)


def drow5(*, beam_angles, scan_period: float, **kwargs: Any):
    """The shipped DROW (T=5) as a :mod:`detector.runtime.protocol` factory."""
    return _factory("DROW", beam_angles, scan_period, kwargs)
