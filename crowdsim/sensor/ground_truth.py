"""Exact ground truth of one scan. The label codes it uses (what an agent is, what each beam hit, why it brought
nothing back) belong to the data format: :mod:`detector.data.labels`."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from detector.data.labels import AgentClass


def fields_equal(a, b) -> bool:
    """Field-by-field equality of two dataclass instances whose fields may be arrays (dtype and values,
    NaN equal to NaN); used by the array-holding records (GroundTruth, Scan) for ``==``."""
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None:
                return False
            if x.dtype != np.asarray(y).dtype or not np.array_equal(x, y, equal_nan=True):
                return False
        elif x != y:
            return False
    return True


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The exact state of the world behind one scan.

    Everything positional is in the laser frame (x forward, y left) at the scan's reference time
    (the middle beam), P agents, N beams. ``beam_object`` and ``beam_part`` describe the surface each
    beam's detected echo came from, at that beam's own time (NO_OBJECT / NOTHING where no echo was
    detected), as in :class:`~crowdsim.sensor.measurement.Scan`; ``beam_return`` says whether the sensor reported it
    and if not why, and ``beam_hits`` counts the reported returns: what a detector can see. Equality compares
    every array (so gymnasium's checker and vector envs can compare infos that hold different numbers of
    agents).
    """

    time: float                  # the scan's reference time, s since the episode start
    ids: np.ndarray              # (P,) int64, stable over an episode
    classes: np.ndarray          # (P,) int8, AgentClass
    centers: np.ndarray          # (P, 2) float64, centre on the floor (midpoint of the legs; aid users: of the footprint)
    velocities: np.ndarray       # (P, 2) float64, ground velocity expressed in laser-frame axes
    headings: np.ndarray         # (P,) float64, walking direction in the laser frame
    legs: np.ndarray             # (P, 2, 2) float64, left and right leg centres
    leg_radii: np.ndarray        # (P, 2) float64
    beam_hits: np.ndarray        # (P,) int32, how many beams returned from the agent (legs or aid)
    beam_object: np.ndarray      # (N,) int64, the id of the agent each beam hit, or NO_OBJECT
    beam_part: np.ndarray        # (N,) int8, Part
    centers_world: np.ndarray    # (P, 2) float64, the same centres in the world frame
    scanner_pose: np.ndarray     # (3,) float64, true (x, y, theta) of the scanner in the world at the reference time
    odom_pose: np.ndarray        # (3,) float64, the robot's odometry estimate of the same pose
    # (N,) int8 ReturnCause: whether each beam returned and if not why; None (ground truth built by hand,
    # e.g. in a user's test): every beam returned
    beam_return: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.beam_return is None:
            object.__setattr__(self, "beam_return", np.zeros(np.shape(self.beam_object)[0], dtype=np.int8))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GroundTruth):
            return NotImplemented
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    @property
    def num_agents(self) -> int:
        return int(self.ids.shape[0])

    @property
    def ranges(self) -> np.ndarray:
        """Distance of each agent's centre from the scanner, (P,)."""
        return np.hypot(self.centers[:, 0], self.centers[:, 1])

    @property
    def angles(self) -> np.ndarray:
        """Bearing of each agent's centre, (P,), CCW positive from the x axis."""
        return np.arctan2(self.centers[:, 1], self.centers[:, 0])

    def polar(self) -> np.ndarray:
        """``(r, phi)`` of each agent, (P, 2): the DROW annotation form."""
        return np.stack([self.ranges, self.angles], axis=1)

    def select(self, mask: np.ndarray) -> "GroundTruth":
        """The same scan restricted to the agents where ``mask`` is true (per-beam arrays unchanged)."""
        mask = np.asarray(mask, dtype=bool)
        per_agent = {"ids", "classes", "centers", "velocities", "headings", "legs", "leg_radii", "beam_hits",
                     "centers_world"}
        kw = {f.name: (getattr(self, f.name)[mask] if f.name in per_agent else getattr(self, f.name))
              for f in fields(self)}
        return GroundTruth(**kw)

    def of_class(self, cls: AgentClass) -> "GroundTruth":
        return self.select(self.classes == int(cls))

    def in_view(self, fov: float, max_range: float = 15.0) -> np.ndarray:
        """Mask of agents inside the field of view (|phi| <= fov/2) and within ``max_range``."""
        return (np.abs(self.angles) <= fov / 2 + 1e-12) & (self.ranges <= max_range)
