"""A working plug-in as a user would write one: the centre of every narrow blob of the scan is a person.

It imports nothing from crowdsim: the protocol is plain methods and numpy arrays.
"""
from __future__ import annotations

import numpy as np


class BlobDetector:
    """Cut the scan at range jumps; every segment narrower than ``max_width`` is a person, scored by narrowness."""

    def __init__(self, beam_angles: np.ndarray, jump: float = 0.2, max_width: float = 0.5) -> None:
        self.cos, self.sin = np.cos(beam_angles), np.sin(beam_angles)
        self.jump, self.max_width = float(jump), float(max_width)
        self.scans_seen = 0                      # since reset(): shows the runner's reset/observe calls

    def reset(self) -> None:
        self.scans_seen = 0

    def __call__(self, ranges):
        self.scans_seen += 1
        r = np.asarray(ranges, np.float64)
        ok = r < 15.0
        cut = np.flatnonzero((np.abs(np.diff(r)) > self.jump) | ~ok[1:] | ~ok[:-1]) + 1
        xy, scores = [], []
        for seg in np.split(np.arange(r.size), cut):
            seg = seg[ok[seg]]
            if seg.size == 0:
                continue
            pts = np.stack([r[seg] * self.cos[seg], r[seg] * self.sin[seg]], axis=1)
            width = float(np.hypot(*(pts[-1] - pts[0])))
            if width <= self.max_width:
                xy.append(pts.mean(axis=0))
                scores.append(1.0 - width / self.max_width / 2)
        return np.asarray(xy, np.float64).reshape(-1, 2), np.asarray(scores, np.float64)


def make_detector(*, beam_angles, scan_period, **kwargs):
    """The factory: ``kwargs`` are ``jump`` and ``max_width`` (``--detector-arg test-blobs:max_width=0.4``)."""
    del scan_period
    return BlobDetector(beam_angles, **kwargs)
