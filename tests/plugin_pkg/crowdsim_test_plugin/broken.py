"""Plug-ins that load but misbehave: a wrong return shape, NaN scores, an exception in the middle of a stream."""
from __future__ import annotations

import numpy as np

from crowdsim_test_plugin.blobs import BlobDetector


class _BadShape(BlobDetector):
    def __call__(self, ranges):
        xy, scores = super().__call__(ranges)
        return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1), scores      # (K, 3)


class _NanScores(BlobDetector):
    def __call__(self, ranges):
        xy, _ = super().__call__(ranges)
        return np.vstack([xy, [[1.0, 0.0]]]), np.full(len(xy) + 1, np.nan)


class _RaisesMidstream(BlobDetector):
    """Fine for the first scans of every stream, then fails (a detector bug that only long streams show)."""

    def __call__(self, ranges):
        if self.scans_seen >= 3:
            raise RuntimeError("internal buffer overflow")
        return super().__call__(ranges)


def bad_shape(*, beam_angles, scan_period, **kwargs):
    return _BadShape(beam_angles, **kwargs)


def nan_scores(*, beam_angles, scan_period, **kwargs):
    return _NanScores(beam_angles, **kwargs)


def raises_midstream(*, beam_angles, scan_period, **kwargs):
    return _RaisesMidstream(beam_angles, **kwargs)
