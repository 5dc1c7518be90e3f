"""crowdsim: simulated crowds and a faithful SICK S300 for 2D-LiDAR person detection.

Importing the package registers the Gymnasium environment ``crowdsim/Crowd-v0``.
"""
from __future__ import annotations

__version__ = "0.2.0"

import gymnasium as _gym

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import AgentClass, Part
from crowdsim.sensor.scanner import PRESETS as SCANNER_PRESETS, ScannerSpec, get_scanner

if "crowdsim/Crowd-v0" not in _gym.registry:
    _gym.register(id="crowdsim/Crowd-v0", entry_point="crowdsim.env:CrowdEnv", max_episode_steps=500)

__all__ = ["AgentClass", "GroundTruth", "Part", "SCANNER_PRESETS", "ScannerSpec", "get_scanner", "__version__"]
