"""Result and manifest files: strict JSON (non-finite floats become ``null``), written atomically.

One owner for both rules, so every JSON file the project writes (``crowdsim-generate``'s manifests,
``crowdsim-eval``'s and ``crowdsim-bench``'s results) can be read by any JSON parser and is never
left half-written: the text goes to a temporary file in the same folder, then ``os.replace``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers, NaN/inf as ``None`` and dict keys as strings."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike, obj: Any, indent: int = 2) -> Path:
    """Write ``json_safe(obj)`` to ``path`` (sorted keys, trailing newline) atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(json_safe(obj), f, indent=indent, sort_keys=True, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
