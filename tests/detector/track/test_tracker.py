"""The tracking-by-detection baseline (detector.track.kalman) and its scores (detector.track.scoring), on closed-form
scenes whose answers are known: people on straight lines at known speeds seen by a perfect detector, an identity
swap made on purpose, don't-care persons, a moving robot.

Oracles: the scenes' own positions, identities and velocities; ``trackeval`` computes every tracking metric.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from detector.track.kalman import EMPTY, Tracker, TrackerConfig, track_stream
from detector.track.scoring import (MATCH_RADIUS, TrackFrame, combine, score_sequence, score_sequences, summary,
                                    trackeval_data)

DT = 0.08            # the S300's scan period (s)
#: a tracker for a perfect detector: it trusts its detections to a millimetre
EXACT = TrackerConfig(meas_std=0.001, min_score=0.5)


def straight_lines(num_scans: int, dt: float = DT):
    """Three people on straight lines at known constant velocities (laser frame, parked robot):
    ``(ids (3,), positions (S, 3, 2), velocities (3, 2))``."""
    start = np.array([[2.0, -3.0], [4.0, 3.0], [6.0, -2.0]])
    vel = np.array([[0.0, 1.2], [0.0, -1.0], [0.3, 0.8]])
    t = np.arange(num_scans)[:, None, None] * dt
    pos = start[None] + t * vel[None]
    apart = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1) + 9 * np.eye(3)
    assert apart.min() > 1.5             # never near each other: every answer is unambiguous
    return np.array([7, 3, 11]), pos, vel


def frames_of(states, ids, pos, vel, warmup: int, ignore=None):
    out = []
    for s, st in enumerate(states):
        if s < warmup:
            continue
        out.append(TrackFrame.of(ids, pos[s], vel, None if ignore is None else ignore[s], st.ids, st.xy,
                                 st.velocity))
    return out


@pytest.mark.parametrize("stride", [1, 3])
def test_a_perfect_detector_on_straight_lines_gives_hota_1_and_exact_velocities(stride):
    """HOTA, DetA, AssA and IDF1 are 1, no ID switch, and the velocity error below 1 cm/s, at strides 1 and 3
    (dt = stride x the scan period), once the tracker has seen its ``birth_hits`` scans. The median error is
    below 1 cm/s; the RMSE too at stride 1, and below 2 cm/s at stride 3, where the first velocity of a track
    (from its first two detections) overshoots by the model's acceleration noise (5 % at dt = 0.24 s, measured
    1.16 cm/s RMSE over the 39 scans) before the filter settles."""
    dt = stride * DT
    ids, pos, vel = straight_lines(40, dt)
    states = list(track_stream(((p, np.ones(3)) for p in pos), dt, EXACT))
    frames = frames_of(states, ids, pos, vel, warmup=EXACT.birth_hits - 1)
    s = summary(combine([score_sequence(frames)]))
    for k in ("HOTA", "DetA", "AssA", "IDF1", "MOTA"):
        assert s[k] == pytest.approx(100.0, abs=1e-9), k
    assert s["IDSW"] == 0 and s["vel_pairs"] == 3 * (40 - 1)
    assert s["vel_median"] < 0.01 and s["vel_rmse"] < (0.01 if stride == 1 else 0.02)
    late = frames_of(states, ids, pos, vel, warmup=5)
    assert summary(combine([score_sequence(late)]))["vel_rmse"] < 0.01           # settled
    assert len(states[0]) == 0 and all(len(st) == 3 for st in states[1:])      # born on the second hit
    assert all(sorted(st.ids.tolist()) == [0, 1, 2] for st in states[1:])       # one identity each, for good


def test_an_identity_swap_is_one_id_switch():
    """Two tracks exchange their identities once, half-way through: CLEAR counts the swap, per person: two ID
    switches, one for each person whose track identity changes; HOTA's association drops, its detection does not."""
    ids, pos, vel = straight_lines(30)
    frames, swapped = [], []
    for s in range(30):
        tid = np.array([0, 1, 2]) if s < 15 else np.array([1, 0, 2])
        frames.append(TrackFrame.of(ids, pos[s], vel, None, tid, pos[s], np.repeat(vel[None], 1, 0)[0]))
    ok = summary(combine([score_sequence([TrackFrame.of(ids, pos[s], vel, None, [0, 1, 2], pos[s], vel)
                                          for s in range(30)])]))
    sw = summary(combine([score_sequence(frames)]))
    assert ok["IDSW"] == 0 and sw["IDSW"] == 2
    assert sw["DetA"] == pytest.approx(100.0) and sw["AssA"] < 60 and ok["AssA"] == pytest.approx(100.0)
    # one person's track taken over by a fresh identity: exactly one switch
    one = [TrackFrame.of(ids, pos[s], vel, None, [0, 1, 2] if s < 15 else [0, 1, 9], pos[s], vel) for s in range(30)]
    assert summary(combine([score_sequence(one)]))["IDSW"] == 1


def test_similarity_and_match_radius():
    """A track 0.4 m from its person matches (a pair for CLEAR, HOTA's low thresholds); at 0.6 m it is a false
    positive and the person a miss."""
    ids = np.array([1])
    near = [TrackFrame.of(ids, [[3.0, 0.0]], [[0.0, 0.0]], None, [5], [[3.4, 0.0]], [[0.0, 0.0]])]
    far = [TrackFrame.of(ids, [[3.0, 0.0]], [[0.0, 0.0]], None, [5], [[3.0 + MATCH_RADIUS + 0.1, 0.0]],
                         [[0.0, 0.0]])]
    a, b = summary(combine([score_sequence(near)])), summary(combine([score_sequence(far)]))
    assert a["MOTA"] == 100.0 and a["vel_pairs"] == 1 and 0 < a["HOTA"] < 100
    assert b["MOTA"] == -100.0 and b["vel_pairs"] == 0 and b["HOTA"] == 0.0


def test_dont_care_persons_and_the_tracks_on_them_are_left_out():
    """A don't-care person: the track on it is neither a true nor a false positive; a missed don't-care person is
    no miss; the scores equal those of the scene without that person and that track."""
    ids, pos, vel = straight_lines(20)
    ignore = np.tile([False, True, False], (20, 1))
    with_dc = [TrackFrame.of(ids, pos[s], vel, ignore[s], [0, 1, 2], pos[s], vel) for s in range(20)]
    missed_dc = [TrackFrame.of(ids, pos[s], vel, ignore[s], [0, 2], pos[s][[0, 2]], vel[[0, 2]]) for s in range(20)]
    without = [TrackFrame.of(ids[[0, 2]], pos[s][[0, 2]], vel[[0, 2]], None, [0, 2], pos[s][[0, 2]], vel[[0, 2]])
               for s in range(20)]
    ref = summary(combine([score_sequence(without)]))
    assert summary(combine([score_sequence(with_dc)])) == ref == summary(combine([score_sequence(missed_dc)]))
    assert trackeval_data(with_dc)["num_gt_dets"] == 40 and trackeval_data(with_dc)["num_tracker_dets"] == 40


def test_a_moving_robot_tracks_in_the_odometry_frame():
    """The robot drives and turns; the detections are the people's positions in its laser frame. With the poses
    the tracker reports the people's own velocities (laser axes), exactly; without them it sees the robot's
    motion in theirs."""
    ids, world, vel = straight_lines(40)
    S = world.shape[0]
    t = np.arange(S) * DT
    poses = np.stack([0.6 * t, 0.1 * t ** 2, 0.3 * t], axis=1)                # (x, y, theta)
    laser, laser_vel = [], []
    for s in range(S):
        c, sn = math.cos(poses[s, 2]), math.sin(poses[s, 2])
        R = np.array([[c, -sn], [sn, c]])
        laser.append((world[s] - poses[s, :2]) @ R)
        laser_vel.append(vel @ R)
    laser = np.array(laser)
    states = list(track_stream(((p, np.ones(3)) for p in laser), DT, EXACT, poses=poses))
    frames = [TrackFrame.of(ids, laser[s], laser_vel[s], None, st.ids, st.xy, st.velocity)
              for s, st in enumerate(states) if s >= 1]
    s_ok = summary(combine([score_sequence(frames)]))
    assert s_ok["HOTA"] == pytest.approx(100.0) and s_ok["vel_rmse"] < 0.01
    blind = list(track_stream(((p, np.ones(3)) for p in laser), DT, EXACT))
    frames_b = [TrackFrame.of(ids, laser[s], laser_vel[s], None, st.ids, st.xy, st.velocity)
                for s, st in enumerate(blind) if s >= 1]
    assert summary(combine([score_sequence(frames_b)]))["vel_rmse"] > 0.3


def test_gating_birth_death_and_scores():
    """Below min_score nothing is tracked; a detection far outside the gate starts a new identity; a track missed
    for death_misses scans is gone and a return gets a new identity; shorter gaps keep it."""
    cfg = dataclasses.replace(EXACT, death_misses=3)
    tr = Tracker(cfg)
    assert len(tr.step([[3.0, 0.0]], [0.4], DT)) == 0 and len(tr.step([[3.0, 0.0]], [0.4], DT)) == 0
    tr = Tracker(cfg)
    tr.step([[3.0, 0.0]], [0.9], DT)
    st = tr.step([[3.0, 0.0]], [0.8], DT)
    assert st.ids.tolist() == [0] and st.score.tolist() == [0.8] and st.det_index.tolist() == [0]
    jump = tr.step([[6.0, 0.0]], [0.9], DT)                   # 3 m in 80 ms: not the same person
    assert len(jump) == 0                                     # a new, tentative track
    assert tr.step([[6.0, 0.0]], [0.9], DT).ids.tolist() == [1]
    tr.step(np.zeros((0, 2)), np.zeros(0), DT)                # a gap of two scans: identity kept
    assert tr.step([[6.0, 0.0]], [0.9], DT).ids.tolist() == [1]
    for _ in range(3):
        tr.step(np.zeros((0, 2)), np.zeros(0), DT)            # three misses: deleted
    tr.step([[6.0, 0.0]], [0.9], DT)
    assert tr.step([[6.0, 0.0]], [0.9], DT).ids.tolist() == [2]
    assert EMPTY.ids.shape == (0,)


def test_config_and_inputs_are_checked():
    for bad in (dict(min_score=1.5), dict(gate_chi2=0), dict(birth_hits=0), dict(death_misses=1.5),
                dict(meas_std=float("nan")), dict(accel_std=True)):
        with pytest.raises(ValueError, match="TrackerConfig"):
            TrackerConfig(**bad)
    tr = Tracker()
    tr.step([[1.0, 0.0]], [0.9], DT)
    with pytest.raises(ValueError, match="dt"):
        tr.step([[1.0, 0.0]], [0.9], 0.0)
    with pytest.raises(ValueError, match="scores"):
        tr.step([[1.0, 0.0]], [0.9, 0.1], DT)
    with pytest.raises(ValueError, match="unique"):
        TrackFrame.of([1, 1], np.zeros((2, 2)), None, None, [], np.zeros((0, 2)), np.zeros((0, 2)))


def test_combining_a_multiset_of_sequences():
    """combine() of a sequence given twice counts it twice: the integer fields double, the rates stay."""
    ids, pos, vel = straight_lines(10)
    seq = [TrackFrame.of(ids, pos[s], vel, None, [0, 1, 2] if s < 5 else [1, 0, 2], pos[s], vel) for s in range(10)]
    one, two = score_sequences([seq]), score_sequences([seq, seq])
    a, b = combine(one), combine(two)
    assert np.array_equal(2 * a["HOTA"]["HOTA_TP"], b["HOTA"]["HOTA_TP"]) and b["CLEAR"]["IDSW"] == 2 * a["CLEAR"]["IDSW"]
    assert summary(a)["HOTA"] == pytest.approx(summary(b)["HOTA"])
