"""The simulator's error types: each a ``ValueError``, so existing ``except ValueError`` handlers still catch them.

* :class:`ScenarioError`: a scenario file or preset that cannot be built; the message names the file (or
  preset) and the field, e.g. ``lobby.toml: pedestrians[3].start = (1.0, 2.0): is inside a wall``.
* :class:`ScannerError`: a scanner file or preset that cannot be built, naming the file and the field.

Data-set errors are the detector layer's (:class:`detector.data.drow.DrowFormatError`,
:class:`detector.data.manifest.DatasetError`), since the DROW format lives there.
"""
from __future__ import annotations

__all__ = ["ScenarioError", "ScannerError", "not_text"]


class ScenarioError(ValueError):
    """A scenario (file, dict or preset) that cannot be built; names the source and the field."""


class ScannerError(ValueError):
    """A scanner (file, dict or preset name) that cannot be built; names the source and the field."""


def not_text(path: object, e: UnicodeDecodeError, what: str = "scenario") -> ScenarioError:
    """The error for a scenario file that is not text (a binary file given by mistake), naming the file and
    the first byte that is not UTF-8, instead of the codec's words alone."""
    bad = e.object[e.start:e.start + 1] if isinstance(e.object, (bytes, bytearray)) else b""
    return ScenarioError(f"{path}: not a text {what} file: byte {e.start} ({bad!r}) is not UTF-8; a {what} file is "
                         "TOML or JSON text")
