"""Where agents start: rejection sampling of non-overlapping, wall-clear points, and walking speeds (the presets
of :mod:`crowdsim.scenes` and :meth:`crowdsim.sim.scenario.Scenario.with_pedestrians` draw from these)."""
from __future__ import annotations

import numpy as np

from crowdsim.errors import ScenarioError
from crowdsim.sim.maps import Map

__all__ = ["Spawner", "walking_speed"]

Point = tuple[float, float]




def walking_speed(rng: np.random.Generator, mean: float = 1.34, sd: float = 0.26, lo: float = 0.5,
           hi: float = 2.0) -> float:
    return float(np.clip(rng.normal(mean, sd), lo, hi))


class Spawner:
    """Rejection sampling of non-overlapping, wall-clear points."""

    def __init__(self, m: Map, rng: np.random.Generator) -> None:
        self.m, self.rng = m, rng
        self.taken: list[tuple[np.ndarray, float]] = []

    def free_point(self, b, clearance: float, tries: int = 400) -> Point:
        for _ in range(tries):
            p = np.array([self.rng.uniform(b[0], b[2]), self.rng.uniform(b[1], b[3])])
            if self.m.contains_point(p, clearance=clearance)[0]:
                return (float(p[0]), float(p[1]))
        raise ScenarioError(f"no free point with clearance {clearance} m in box {tuple(b)}")

    def place_any(self, boxes, r: float, tries: int = 300) -> Point | None:
        """Place in the first of ``boxes`` (in a random order) that has room, or None."""
        for k in self.rng.permutation(len(boxes)):
            try:
                return self.place(boxes[int(k)], r, tries=tries)
            except ValueError:
                continue
        return None

    def place(self, b, r: float, gap: float = 0.15, tries: int = 2000, near: np.ndarray | None = None,
              spread: float = 0.0) -> Point:
        for _ in range(tries):
            if near is not None:
                p = near + self.rng.normal(0.0, spread, 2)
            else:
                p = np.array([self.rng.uniform(b[0], b[2]), self.rng.uniform(b[1], b[3])])
            if not self.m.contains_point(p, clearance=r + 0.05)[0]:
                continue
            if all(np.hypot(*(q - p)) >= rq + r + gap for q, rq in self.taken):
                self.taken.append((p, r))
                return (float(p[0]), float(p[1]))
        raise ScenarioError(f"cannot place another agent of radius {r} m in box {tuple(b)}: the preset is full "
                         "(ask for fewer pedestrians)")
