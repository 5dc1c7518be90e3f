"""DR-SPAAM's tracklets (detector.track.tracklets, Detector(associations=True)) and the tracker that follows them.

Oracles: hand-made attention bands whose answer is known; on a simulated recording with known motion, the exact
identities of the persons the linked detections lie on (the sidecar); the one-stream path against the batched one.
"""
from __future__ import annotations

import numpy as np
import pytest

from detector.track.kalman import Tracker, TrackerConfig
from detector.track.tracklets import associate


def _band(N: int, w: int, shift: np.ndarray) -> np.ndarray:
    """Each point ``n`` attends most to template point ``n + shift[n]`` (the rest of its weight spread thin)."""
    hw = w // 2
    band = np.full((N, w), 0.01)
    band[np.arange(N), hw + shift] = 0.9
    return band


def test_links_follow_the_points_attention():
    N, w = 40, 5
    prev_mask = np.zeros(N, np.int32)
    prev_mask[5:10], prev_mask[20:25] = 1, 2                     # previous detections 0 and 1
    prev_xy = np.array([[2.0, 0.0], [3.0, 1.0]])
    mask = np.zeros(N, np.int32)
    mask[6:11], mask[21:26] = 2, 1                               # the same people, one beam on, rows swapped
    xy = np.array([[3.1, 1.0], [2.1, 0.0]])
    band = _band(N, w, np.full(N, -1))                           # every point looks one beam back
    assert associate(band, mask, prev_mask, xy, prev_xy).tolist() == [1, 0]
    # too far for a link (0.5 m), or no previous scan, or nothing post-processed before
    assert associate(band, mask, prev_mask, xy + [0.6, 0.0], prev_xy).tolist() == [-1, -1]
    assert associate(None, mask, prev_mask, xy, prev_xy).tolist() == [-1, -1]
    assert associate(band, mask, None, xy, prev_xy).tolist() == [-1, -1]
    # two people side by side: the attention decides which one a detection continues
    prev_mask = np.zeros(N, np.int32)
    prev_mask[10:15], prev_mask[15:20] = 1, 2
    prev_xy = np.array([[3.0, 0.0], [3.0, 0.2]])
    mask = np.zeros(N, np.int32)
    mask[13:17] = 1
    xy = np.array([[3.0, 0.1]])
    assert associate(_band(N, w, np.full(N, 2)), mask, prev_mask, xy, prev_xy).tolist() == [1]
    assert associate(_band(N, w, np.full(N, -2)), mask, prev_mask, xy, prev_xy).tolist() == [0]


def test_one_new_detection_per_previous_one_the_nearest():
    N, w = 30, 3
    prev_mask = np.zeros(N, np.int32)
    prev_mask[10:16] = 1
    mask = np.zeros(N, np.int32)
    mask[10:13], mask[13:16] = 1, 2                              # the previous person split in two
    links = associate(_band(N, w, np.zeros(N, int)), mask, prev_mask, [[2.3, 0.0], [2.05, 0.0]], [[2.0, 0.0]])
    assert links.tolist() == [-1, 0]
    with pytest.raises(ValueError, match="disagree"):
        associate(np.ones((N, w)), mask[:-1], prev_mask, [[1.0, 0.0]], [[1.0, 0.0]])


def test_the_tracker_follows_links_where_hungarian_would_swap():
    """Two people who pass within a few cm: the links keep each identity; the Hungarian step alone may not, and
    never needs links."""
    a = np.array([[2.0, 0.0], [2.0, 0.3]])
    b = np.array([[2.0, 0.3], [2.0, 0.0]])                     # they swapped places in one scan
    follow = Tracker(TrackerConfig(association="tracklets", birth_hits=1))
    follow.step(a, [1, 1], 0.08, links=[-1, -1])
    st = follow.step(b, [1, 1], 0.08, links=[0, 1])            # detection 0 continues person 0's
    assert dict(zip(st.det_index.tolist(), st.ids.tolist())) == {0: 0, 1: 1}
    plain = Tracker(TrackerConfig(birth_hits=1))
    plain.step(a, [1, 1], 0.08)
    st = plain.step(b, [1, 1], 0.08)
    assert dict(zip(st.det_index.tolist(), st.ids.tolist())) == {0: 1, 1: 0}   # by position: swapped
    # pure tracklets: an unlinked detection is a new track; with the Hungarian step after, it joins one
    t = Tracker(TrackerConfig(association="tracklets", birth_hits=1))
    t.step(a[:1], [1], 0.08, links=[-1])
    assert t.step(a[:1], [1], 0.08, links=[-1]).ids.tolist() == [1]
    h = Tracker(TrackerConfig(association="tracklets+hungarian", birth_hits=1))
    h.step(a[:1], [1], 0.08, links=[-1])
    assert h.step(a[:1], [1], 0.08, links=[-1]).ids.tolist() == [0]
    with pytest.raises(ValueError, match="needs the detections' links"):
        Tracker(TrackerConfig(association="tracklets")).step(a, [1, 1], 0.08)
    with pytest.raises(ValueError, match="association"):
        TrackerConfig(association="greedy")


@pytest.fixture(scope="module")
def walking(tmp_path_factory):
    """A simulated recording (people walking, the robot parked) with its exact identities."""
    from benchmarks.bench.suite import load_sequences
    from sim_folders import simulated_folder

    root = simulated_folder(tmp_path_factory.mktemp("tl"), 1, 24, seed=47, density=(2.5, 3.0), moving_fraction=0.0)
    (seq,) = load_sequences(root / "test", with_beams=True)
    return seq


def test_dr_spaam_links_join_detections_of_the_same_person(walking):
    """The shipped DR-SPAAM with associations=True on a recording with known motion: most detections after the
    first scan are linked, nearly every link joins two detections on the same person (the sidecar's identities),
    and the batched path gives the links of the one-stream path."""
    from detector import pretrained
    from detector.data.drow import laser_phi, rphi_to_xy
    from detector.runtime.detector import Detector

    det = Detector(pretrained.pretrained_path("DR-SPAAM"), "DR-SPAAM", associations=True,
                   beam_angles=laser_phi(walking.scans.shape[1]))
    ids_of = {int(r): walking.truth.attrs[a]["id"] for a, r in enumerate(walking.annotated_rows)}
    xy_of = {int(r): rphi_to_xy(walking.persons[a]) for a, r in enumerate(walking.annotated_rows)}

    def person(row, p):
        d = np.linalg.norm(xy_of[row] - p, axis=1)
        return int(ids_of[row][np.argmin(d)]) if len(d) and d.min() < 0.5 else None

    good = bad = 0
    prev = None
    calls = []
    for row in range(walking.scans.shape[0]):
        xy, cls, mask = det(walking.scans[row])
        links = det.last_links
        calls.append(links.copy())
        assert links.shape == (len(xy),) and (links < (0 if prev is None else len(prev))).all()
        if prev is not None and row in ids_of and row - 1 in ids_of:
            for k, p in enumerate(links):
                if p >= 0 and cls[k] >= 0.5:
                    a, b = person(row, xy[k]), person(row - 1, prev[p])
                    if a is not None and b is not None:
                        good, bad = good + (a == b), bad + (a != b)
        prev = xy
    assert calls[0].tolist() == [-1] * len(calls[0])               # the first scan has nothing to continue
    assert good >= 50 and bad <= 0.05 * (good + bad), (good, bad)
    det.reset()
    batched = []
    for row in range(walking.scans.shape[0]):
        det.detect_streams(walking.scans[row][None], np.array([3]), np.array([row == 0]), np.array([True]))
        batched.append(det.last_stream_links[0])
    assert all(np.array_equal(a, b) for a, b in zip(calls, batched))
    with pytest.raises(ValueError, match="associations"):
        Detector(pretrained.pretrained_path("DROW3"), "DROW3", associations=True)
