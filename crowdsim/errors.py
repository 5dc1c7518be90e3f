"""The simulator's error types: each a ``ValueError``, so existing ``except ValueError`` handlers still catch them.

* :class:`ScenarioError`: a scenario file or preset that cannot be built; the message names the file (or
  preset) and the field, e.g. ``lobby.toml: pedestrians[3].start = (1.0, 2.0): is inside a wall``.
* :class:`ScannerError`: a scanner file or preset that cannot be built, naming the file and the field.

Data-set errors are the detector layer's (:class:`detector.data.drow.DrowFormatError`,
:class:`detector.data.manifest.DatasetError`), since the DROW format lives there.
"""
from __future__ import annotations

__all__ = ["ScenarioError", "ScannerError"]


class ScenarioError(ValueError):
    """A scenario (file, dict or preset) that cannot be built; names the source and the field."""


class ScannerError(ValueError):
    """A scanner (file, dict or preset name) that cannot be built; names the source and the field."""
