"""crowdsim.testing: scoring against exact ground truth, the oracle, the assertion messages, the pytest plugin."""
from __future__ import annotations

import importlib.metadata
import math
import textwrap

import numpy as np
import pytest

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import NO_OBJECT, AgentClass, Part
from crowdsim.testing import (DetectionScore, ScenarioStream, assert_detects_all, assert_min_ap,
                              assert_no_false_positives, oracle_detector, scenario_stream, score_detections)

pytest_plugins = ["pytester"]


def make_gt(centers, hits, classes=None, ids=None, n_beams=450) -> GroundTruth:
    """A hand-made ground truth: agent i is hit by hits[i] consecutive beams."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    p = len(c)
    ids = np.arange(10, 10 + p, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    bo = np.full(n_beams, NO_OBJECT, np.int64)
    bp = np.full(n_beams, int(Part.WALL), np.int8)
    start = 0
    for i, h in enumerate(hits):
        bo[start:start + h] = ids[i]
        bp[start:start + h] = int(Part.LEFT_LEG)
        start += h
    return GroundTruth(time=0.0, ids=ids, classes=np.zeros(p, np.int8) if classes is None else np.asarray(classes, np.int8),
                       centers=c, velocities=np.zeros((p, 2)), headings=np.zeros(p), legs=np.repeat(c[:, None], 2, axis=1),
                       leg_radii=np.full((p, 2), 0.06), beam_hits=np.asarray(hits, np.int32), beam_object=bo, beam_part=bp,
                       centers_world=c.copy(), scanner_pose=np.zeros(3), odom_pose=np.zeros(3))


@pytest.fixture
def scene():
    """Three scans, 6 visible persons, one occluded (0 beams), one wheelchair."""
    return [make_gt([[2.0, 0.0], [3.0, 1.0], [5.0, -1.0]], [5, 4, 3]),
            make_gt([[2.0, 0.5], [4.0, 0.0], [6.0, 2.0]], [6, 0, 2], classes=[0, 0, 2], ids=[10, 11, 12]),
            make_gt([[1.5, -0.5], [7.0, 3.0]], [9, 1], ids=[10, 13])]


# --- the oracle and the DROW trapezoid ----------------------------------------------------------------
def test_oracle_reports_exactly_the_hit_agents_of_the_asked_classes(scene):
    xy, sc = oracle_detector(None, scene[1])
    np.testing.assert_array_equal(xy, [[2.0, 0.5]])           # the occluded person and the wheelchair are absent
    np.testing.assert_allclose(sc, [6 / 7])
    xy, _ = oracle_detector(None, scene[1], classes=None)
    np.testing.assert_array_equal(xy, [[2.0, 0.5], [6.0, 2.0]])


def test_oracle_precision_one_recall_one_and_ap_is_one_minus_one_over_n(scene):
    dets = [oracle_detector(None, g) for g in scene]
    s = score_detections(dets, scene, min_beams=1)
    n = 6                                                     # persons hit by >= 1 beam
    assert s.num_ground_truth == n and s.num_ignored == 1
    assert np.all(s.precisions == 1.0)
    assert s.recalls[0] == pytest.approx(1 / n) and s.recalls[-1] == 1.0
    # The curve starts at (1/N, 1): the trapezoid covers recall 1/N..1 at precision 1.
    assert s.ap == pytest.approx(1 - 1 / n, abs=1e-6)
    assert s.peak_f1 == 1.0 and s.eer == 1.0
    assert s.missed == () and s.false_detections == ()
    assert s.precision == 1.0 and s.recall == 1.0
    assert_detects_all(dets, scene, min_beams=1)
    assert_no_false_positives(dets, scene, min_beams=1)
    assert_min_ap(dets, scene, 1 - 1 / n - 1e-6, min_beams=1)


def test_unignored_occluded_person_is_a_miss(scene):
    dets = [oracle_detector(None, g) for g in scene]
    s = score_detections(dets, scene)                         # min_beams 0: the occluded person counts
    assert s.num_ground_truth == 7
    assert [(m.scan, m.id, m.beams) for m in s.missed] == [(1, 11, 0)]
    assert s.recall == pytest.approx(6 / 7)


def test_a_deliberate_miss_is_named_by_scan_id_and_position(scene):
    dets = [oracle_detector(None, g) for g in scene]
    xy, sc = dets[2]
    dets[2] = (xy[1:], sc[1:])                                # drop person 10 in scan 2 at (1.5, -0.5)
    with pytest.raises(AssertionError) as e:
        assert_detects_all(dets, scene, min_beams=1)
    msg = str(e.value)
    assert "1 of 6 agents missed" in msg
    assert "scan 2: person id 10 at (1.50, -0.50) m" in msg and "9 beams" in msg
    s = score_detections(dets, scene, min_beams=1)
    assert s.per_scan[2].missed == (10,) and s.per_scan[0].missed == ()


def test_false_positive_is_named_and_ignored_person_is_dont_care(scene):
    dets = [oracle_detector(None, g) for g in scene]
    xy, sc = dets[1]
    # a ghost far from everyone, and a detection on the occluded (ignored) person 11 at (4, 0)
    dets[1] = (np.vstack([xy, [[0.0, 8.0]], [[4.1, 0.0]]]), np.concatenate([sc, [0.9, 0.5]]))
    s = score_detections(dets, scene, min_beams=1)
    assert [(f.scan, f.index) for f in s.false_detections] == [(1, 1)]
    assert s.per_scan[1].ignored_detections == (2,)
    with pytest.raises(AssertionError, match=r"scan 1: detection 1 at \(0\.00, 8\.00\) m, score 0\.9"):
        assert_no_false_positives(dets, scene, min_beams=1)
    # Above the ghost's score the scan is clean.
    assert_no_false_positives(dets, scene, min_beams=1, threshold=0.95)
    # Without the ignore rule the detection on person 11 is a true positive.
    s0 = score_detections(dets, scene)
    assert s0.missed == () and len(s0.false_detections) == 1


def test_wheelchair_is_not_a_person_but_counts_when_asked(scene):
    dets = [oracle_detector(None, g, classes=None) for g in scene]
    s = score_detections(dets, scene, min_beams=1)
    assert [(f.scan, f.nearest_id) for f in s.false_detections] == [(1, 12)]
    s2 = score_detections(dets, scene, min_beams=1, classes=(AgentClass.PERSON, AgentClass.WHEELCHAIR))
    assert s2.false_detections == () and s2.num_ground_truth == 7


def test_operating_point_matches_the_curve(scene):
    rng = np.random.default_rng(0)
    dets = []
    for g in scene:
        xy, _ = oracle_detector(None, g)
        noisy = xy + rng.normal(0, 0.3, xy.shape)
        ghosts = rng.uniform(-5, 5, (2, 2))
        dets.append((np.vstack([noisy, ghosts]), rng.random(len(xy) + 2)))
    for thr in (None, 0.3, 0.7):
        s = score_detections(dets, scene, min_beams=1, threshold=thr)
        allsc = np.concatenate([d[1] for d in dets])
        k = len(s.precisions) if thr is None else int((allsc >= thr).sum())
        if k:
            assert s.precision == pytest.approx(float(s.precisions[k - 1]), abs=1e-6)
            assert s.recall == pytest.approx(float(s.recalls[k - 1]), abs=1e-6)
        assert s.true_positives + len(s.missed) == s.num_ground_truth


def test_min_ap_failure_message_shows_the_score_and_the_misses(scene):
    dets = [(np.zeros((0, 2)), np.zeros(0)) for _ in scene]
    with pytest.raises(AssertionError) as e:
        assert_min_ap(dets, scene, 0.5, min_beams=1)
    msg = str(e.value)
    assert "AP@0.5 m = 0.0000 is below the required 0.5000" in msg
    assert "scan 0: person id 10 at (2.00, 0.00) m" in msg
    s = score_detections(dets, scene, min_beams=1)
    assert isinstance(s, DetectionScore)
    assert_min_ap(s, min_ap=0.0)


def test_bad_input_is_a_value_error(scene):
    with pytest.raises(ValueError, match="2 detection entries for 3 scans"):
        score_detections([(np.zeros((0, 2)), np.zeros(0))] * 2, scene)
    with pytest.raises(ValueError, match=r"detections\[1\]: dets_xy has shape \(3,\)"):
        score_detections([(np.zeros((0, 2)), np.zeros(0)), (np.zeros(3), np.zeros(3)), (np.zeros((0, 2)), [])], scene)
    with pytest.raises(ValueError, match="radius"):
        score_detections([(np.zeros((0, 2)), np.zeros(0))] * 3, scene, radius=0)


def test_field_of_view_bounds_the_ground_truth():
    behind = make_gt([[-3.0, 0.0], [3.0, 0.0], [20.0, 0.0]], [0, 4, 0])
    s = score_detections([(np.zeros((0, 2)), np.zeros(0))], [behind])      # DROW fov, 15 m
    assert s.num_ground_truth == 1 and s.num_ignored == 2
    # a detection of the person behind the scanner is don't-care, not a false positive
    s = score_detections([(np.array([[-3.0, 0.1]]), np.ones(1))], [behind])
    assert s.false_detections == () and s.per_scan[0].ignored_detections == (0,)
    s = score_detections([(np.zeros((0, 2)), np.zeros(0))], [behind], scanner=None, max_range=math.inf)
    assert s.num_ground_truth == 3


# --- simulated streams ---------------------------------------------------------------------------------
def test_stream_is_deterministic_and_reiterable():
    stream = ScenarioStream("hall", seed=4, num_scans=6, num_pedestrians=4)
    a = list(stream)
    b = list(scenario_stream("hall", seed=4, num_scans=6, num_pedestrians=4))
    assert len(a) == len(b) == len(stream) == 6
    for (sa, ga), (sb, gb) in zip(a, b):
        assert np.array_equal(sa.ranges, sb.ranges) and ga == gb
    c = list(ScenarioStream("hall", seed=5, num_scans=2, num_pedestrians=4))
    assert not np.array_equal(c[1][0].ranges, a[1][0].ranges)


def test_ideal_stream_has_exact_ranges():
    scans, truth = ScenarioStream("hall", seed=1, num_scans=3, num_pedestrians=3, ideal=True).collect()
    for s in scans:
        np.testing.assert_allclose(s.ranges, s.exact_ranges, atol=1e-9)


def test_oracle_on_a_simulated_scene():
    scans, truth = ScenarioStream("hall", seed=2, num_scans=20, num_pedestrians=4, ideal=True).collect()
    dets = [oracle_detector(s, g) for s, g in zip(scans, truth)]
    s = score_detections(dets, truth, min_beams=1)
    n = s.num_ground_truth
    assert n > 0
    assert np.all(s.precisions == 1.0) and s.recalls[-1] == 1.0
    assert s.ap == pytest.approx(1 - 1 / n, abs=1e-6)
    # miss one person on purpose: the message names it
    k = next(r.scan for r in s.per_scan if r.matched)
    d, victim, _ = s.per_scan[k].matched[0]
    xy, sc = dets[k]
    keep = np.arange(len(xy)) != d
    dets[k] = (xy[keep], sc[keep])
    with pytest.raises(AssertionError, match=rf"scan {k}: person id {victim} at "):
        assert_detects_all(dets, truth, min_beams=1)


# --- the pytest plugin ---------------------------------------------------------------------------------
def _plugin_args() -> list[str]:
    eps = importlib.metadata.entry_points(group="pytest11")
    registered = any(ep.value == "crowdsim.testing.plugin" for ep in eps)
    return [] if registered else ["-p", "crowdsim.testing.plugin"]


def test_plugin_fixtures_in_a_user_test_suite(pytester):
    pytester.makepyfile(test_user=textwrap.dedent("""
        import numpy as np
        import pytest

        def test_oracle_scores(crowd_stream, score_detections, oracle_detector):
            stream = crowd_stream("hall", num_scans=5, seed=3, num_pedestrians=3)
            assert crowd_stream("hall", num_scans=5, seed=3, num_pedestrians=3) is stream   # cached
            dets = [oracle_detector(s, g) for s, g in stream]
            score = score_detections(dets, stream.truth, min_beams=1)
            assert score.recall == 1.0 and score.precision == 1.0

        def test_missing_everything_fails(crowd_stream, crowd_assert):
            stream = crowd_stream("hall", num_scans=5, seed=3, num_pedestrians=3)
            crowd_assert.detects_all([(np.zeros((0, 2)), np.zeros(0))] * len(stream), stream.truth, min_beams=1)
    """))
    result = pytester.runpytest(*_plugin_args(), "-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*agents missed*", "*scan 0: person id * at (*) m*"])
