"""Tracking by detection: a constant-velocity Kalman filter per person, Hungarian assignment (issue 25).

Any detector of :mod:`detector.runtime.protocol` gives per scan ``(xy (K, 2), scores (K,))`` in the laser frame;
:class:`Tracker` turns a stream of them into tracks with identities and velocities:

1. the detections scoring at least ``min_score`` are moved into the odometry frame with the scan's pose (when
   the stream has one: a moving robot's own motion is not the persons'), so that the filters see the persons'
   own motion;
2. every track's filter (:class:`filterpy.kalman.KalmanFilter`, state ``[x, y, vx, vy]``) is predicted by
   ``dt``, the stream's real time between two of its scans (``stride x`` the scan period: a slower scanner's
   filter predicts further and is less sure, as it would be on the robot);
3. tracks and detections are assigned by :func:`scipy.optimize.linear_sum_assignment` on the squared
   Mahalanobis distance of the detection from the track's predicted position, pairs beyond the gate
   (``gate_chi2``, a chi-square quantile with 2 degrees of freedom) left unassigned;
4. assigned tracks are updated; a track is *confirmed* after ``birth_hits`` hits and deleted after
   ``death_misses`` scans in a row without one; every unassigned detection starts a new (tentative) track.

Each scan's output (:class:`TrackState`) holds the confirmed tracks that were hit on that scan, in the laser
frame of that scan: the position is the filter's (updated) estimate, the velocity its estimate rotated into
the laser's axes (the person's own velocity, not relative to the moving robot), the score the detection's.

The defaults (:class:`TrackerConfig`) were chosen on a validation split, never on a benchmark suite:
``python -m benchmarks.tune_tracker data/train/val --detector DROW3`` (``make models``' validation recordings,
their first 40 scans, strides 1 and 3, the shipped DROW3 of issue 24) tracked the same detections with 252
configurations (``min_score`` 0.3-0.9 x ``death_misses`` 2, 3, 5 x ``gate_chi2`` 5.99, 9.21, 13.8 x
``accel_std`` 0.5, 1, 2, 4) and ranked them by the mean HOTA of both strides. ``min_score`` decides: the best
per value 35.9 (0.3), 37.7 (0.4), 39.5 (0.5), 42.2 (0.6), 45.3 (0.7), 43.9 (0.8), 7.5 (0.9), a peak inside the grid. The
rest is flat: the best configuration (``accel_std`` 0.5) 45.33, the defaults kept here 45.28 (rank 4; HOTA 44.9
at stride 1, 45.6 at stride 3); the first guess (``min_score`` 0.5, ``accel_std`` 2) 39.2. The same grid on the
shipped DR-SPAAM (``--detector DR-SPAAM``) peaks at ``min_score`` 0.7 too (best 45.47 with ``death_misses`` 5,
the defaults 45.28, rank 5): one set of defaults serves both, within 0.2 HOTA of each one's best.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Iterator, Optional, Sequence

import numpy as np

#: how detections join tracks (:class:`TrackerConfig`'s ``association``)
ASSOCIATIONS = ("hungarian", "tracklets", "tracklets+hungarian")

__all__ = ["ASSOCIATIONS", "TrackerConfig", "TrackState", "Tracker", "track_stream", "EMPTY"]


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's parameters (all validated).

    Fields:
        min_score: detections scoring below are not tracked.
        gate_chi2: squared Mahalanobis gate of an assignment (9.21: the 99 % quantile of chi-square, 2 dof).
        birth_hits: hits before a track is reported (``k``).
        death_misses: scans in a row without a hit after which a track is deleted (``m``).
        accel_std: the white-noise acceleration of the constant-velocity model (m/s^2): walking people turn
            and change pace by about 1 m/s within a second (1.0 ranked best of 1, 2, 4 on validation).
        meas_std: the standard deviation of a detection's position (m): DROW-protocol detections of the
            shipped models lie about 0.1 m from the person's centre.
        init_speed_std: the prior standard deviation of a new track's velocity per axis (m/s; DROW's
            pedestrians walk at up to about 1.5 m/s).
        association: ``"hungarian"`` (the baseline), ``"tracklets"`` (DR-SPAAM's own: a detection continues
            the track of the previous scan's detection it is linked to, :mod:`detector.track.tracklets`; an
            unlinked one starts a new track; the filters only estimate the velocities), or
            ``"tracklets+hungarian"`` (the links first, then the Hungarian step for the rest).
    """

    min_score: float = 0.7
    gate_chi2: float = 9.21
    birth_hits: int = 2
    death_misses: int = 3
    accel_std: float = 1.0
    meas_std: float = 0.1
    init_speed_std: float = 1.0
    association: str = "hungarian"

    def __post_init__(self) -> None:
        if self.association not in ASSOCIATIONS:
            raise ValueError(f"TrackerConfig: association = {self.association!r} must be one of "
                             f"{', '.join(ASSOCIATIONS)}")
        for f in ("min_score", "gate_chi2", "accel_std", "meas_std", "init_speed_std"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"TrackerConfig: {f} = {v!r} must be a finite number")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"TrackerConfig: min_score = {self.min_score!r} must lie in [0, 1]")
        for f in ("gate_chi2", "accel_std", "meas_std", "init_speed_std"):
            if getattr(self, f) <= 0:
                raise ValueError(f"TrackerConfig: {f} = {getattr(self, f)!r} must be positive")
        for f in ("birth_hits", "death_misses"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrackerConfig: {f} = {v!r} must be an integer >= 1")


@dataclass(frozen=True, eq=False)
class TrackState:
    """The reported tracks of one scan, in that scan's laser frame.

    Fields: ``ids`` (T,) int64 (unique within a stream, never reused), ``xy`` (T, 2) and ``velocity`` (T, 2)
    float64 (m, m/s), ``score`` (T,) float64 (the detection's), ``det_index`` (T,) int64 (the detection of this
    scan each track was updated with, in the order the detector gave them).
    """

    ids: np.ndarray
    xy: np.ndarray
    velocity: np.ndarray
    score: np.ndarray
    det_index: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])


EMPTY = TrackState(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64))


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


class _Track:
    """One person's filter and bookkeeping."""

    def __init__(self, tid: int, z: np.ndarray, cfg: TrackerConfig) -> None:
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([z[0], z[1], 0.0, 0.0])
        kf.P = np.diag([cfg.meas_std ** 2, cfg.meas_std ** 2, cfg.init_speed_std ** 2, cfg.init_speed_std ** 2])
        kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        kf.R = np.eye(2) * cfg.meas_std ** 2
        self.kf, self.id, self.hits, self.misses = kf, tid, 1, 0

    def predict(self, dt: float, cfg: TrackerConfig) -> None:
        from filterpy.common import Q_discrete_white_noise

        self.kf.F = np.array([[1.0, 0, dt, 0], [0, 1.0, 0, dt], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
        # state order [x, y, vx, vy]: filterpy's blocks ordered by derivative, not by axis
        self.kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=cfg.accel_std ** 2, block_size=2, order_by_dim=False)
        self.kf.predict()

    def mahalanobis2(self, z: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distances of detections ``z (K, 2)`` from the predicted position."""
        S = self.kf.H @ self.kf.P @ self.kf.H.T + self.kf.R
        d = z - self.kf.x[:2]
        return np.einsum("ki,ij,kj->k", d, np.linalg.inv(S), d)


class Tracker:
    """Online tracking by detection over one stream of scans (see the module's docstring).

    ``step(xy, scores, dt, pose)`` takes one scan's detections (laser frame), the time since the stream's
    previous scan (ignored on the first) and the scan's odometry pose ``(x, y, theta)`` (None: the laser frame
    is the tracking frame, a parked robot), and returns the scan's :class:`TrackState`. :meth:`reset` starts a
    new stream (identities restart at 0).
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = TrackerConfig() if config is None else config
        if not isinstance(self.config, TrackerConfig):
            raise TypeError(f"Tracker: config must be a TrackerConfig, got {type(self.config).__name__}")
        self.reset()

    def reset(self) -> None:
        self._tracks: list[_Track] = []
        self._next_id = 0
        self._started = False
        self._track_of_det: dict[int, _Track] = {}     # the previous scan's detection (its row) -> its track

    def step(self, xy, scores, dt: float, pose: Optional[Sequence[float]] = None, links=None) -> TrackState:
        """One scan; ``links`` ``(K,)`` (the ``tracklets`` associations): each detection's row in the previous
        scan's detections (-1: none), as :func:`detector.track.tracklets.associate` gives them."""
        cfg = self.config
        if cfg.association != "hungarian" and links is None:
            raise ValueError(f"Tracker.step: association = {cfg.association!r} needs the detections' links")
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        scores = np.asarray(scores, np.float64).reshape(-1)
        if xy.shape[0] != scores.shape[0]:
            raise ValueError(f"Tracker.step: {xy.shape[0]} positions but {scores.shape[0]} scores")
        if self._started and not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"Tracker.step: dt = {dt!r} must be a positive time (s)")
        R, origin = (np.eye(2), np.zeros(2)) if pose is None else (_rot(float(pose[2])), np.asarray(pose[:2], float))
        keep = np.flatnonzero(scores >= cfg.min_score)
        z = xy[keep] @ R.T + origin                                        # odometry frame
        if self._started:
            for tr in self._tracks:
                tr.predict(float(dt), cfg)
        self._started = True
        assigned = []
        if cfg.association != "hungarian":
            links = np.asarray(links, np.int64).reshape(-1)
            if links.shape[0] != xy.shape[0]:
                raise ValueError(f"Tracker.step: {links.shape[0]} links for {xy.shape[0]} detections")
            index = {id(tr): t for t, tr in enumerate(self._tracks)}
            for di, k in enumerate(keep):
                tr = self._track_of_det.get(int(links[k]))
                if tr is not None and id(tr) in index:
                    assigned.append((index.pop(id(tr)), di))
        if cfg.association != "tracklets":
            used_t, used_d = {t for t, _ in assigned}, {d for _, d in assigned}
            rest_t = [t for t in range(len(self._tracks)) if t not in used_t]
            rest_d = np.array([d for d in range(len(keep)) if d not in used_d], np.int64)
            for t, d in self._assign(z[rest_d], [self._tracks[t] for t in rest_t]):
                assigned.append((rest_t[t], int(rest_d[d])))
        hit_track, hit_det = [], []
        taken = np.zeros(len(keep), bool)
        for ti, di in assigned:
            tr = self._tracks[ti]
            tr.kf.update(z[di])
            tr.hits, tr.misses = tr.hits + 1, 0
            taken[di] = True
            hit_track.append(tr)
            hit_det.append(di)
        hit = {id(tr) for tr in hit_track}
        for tr in self._tracks:
            if id(tr) not in hit:
                tr.misses += 1
        self._tracks = [tr for tr in self._tracks if tr.misses < cfg.death_misses]
        for di in np.flatnonzero(~taken):
            tr = _Track(self._next_id, z[di], cfg)
            self._next_id += 1
            self._tracks.append(tr)
            hit_track.append(tr)
            hit_det.append(int(di))
        self._track_of_det = {int(keep[di]): tr for tr, di in zip(hit_track, hit_det)}
        out = [(tr, di) for tr, di in zip(hit_track, hit_det) if tr.hits >= cfg.birth_hits]
        if not out:
            return EMPTY
        out.sort(key=lambda p: p[0].id)
        pos = np.array([tr.kf.x[:2] for tr, _ in out])
        vel = np.array([tr.kf.x[2:] for tr, _ in out])
        det = keep[np.array([di for _, di in out], np.int64)]
        return TrackState(np.array([tr.id for tr, _ in out], np.int64), (pos - origin) @ R, vel @ R,
                          scores[det], det)

    def _assign(self, z: np.ndarray, tracks: list) -> list[tuple[int, int]]:
        """Hungarian assignment of ``tracks`` to detections ``z``: ``(track, detection)`` positions in them."""
        from scipy.optimize import linear_sum_assignment

        if not tracks or z.shape[0] == 0:
            return []
        cost = np.stack([tr.mahalanobis2(z) for tr in tracks])            # (tracks, detections)
        # pairs beyond the gate priced out of the assignment (never chosen over an admissible pair), then dropped
        rows, cols = linear_sum_assignment(np.where(cost <= self.config.gate_chi2, cost, 1e12))
        return [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] <= self.config.gate_chi2]


def track_stream(frames: Iterable[tuple], dt: float, config: TrackerConfig | None = None,
                 poses: Optional[Iterable[Sequence[float]]] = None) -> Iterator[TrackState]:
    """A new :class:`Tracker` run over one stream: ``frames`` yields ``(xy, scores)`` (or ``(xy, scores, links)``)
    per scan, ``dt`` the time between two of its scans, ``poses`` (optional) each scan's odometry pose; yields
    each scan's tracks."""
    tracker = Tracker(config)
    poses = iter(poses) if poses is not None else None
    for frame in frames:
        yield tracker.step(frame[0], frame[1], dt, None if poses is None else next(poses),
                           frame[2] if len(frame) > 2 else None)
