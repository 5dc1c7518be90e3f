"""detector: DROW3 and DR-SPAAM person detectors for 2D range data, the DROW data format and evaluation.

The numpy-only modules (``detector.data.drow``, ``detector.eval.evaluation``, ``detector.nets.postprocess``,
``detector.nets.cutout``) never import torch; the torch parts (``detector.nets.models``, ``detector.Detector``)
are imported on first use, so ``import detector`` stays light for the simulator.
"""
from __future__ import annotations

import importlib

__all__ = ["Detector", "DrowNet", "DrSpaam"]

_LAZY = {"Detector": "detector.runtime.detector", "DrowNet": "detector.nets.models", "DrSpaam": "detector.nets.models"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'detector' has no attribute {name!r}")
