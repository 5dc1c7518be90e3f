"""detector.eval.evaluation: golden_eval.npz (the published implementation's curves and numbers), the tie
order, a brute-force cross-check of the incremental matching, the ignore mask, edge cases."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from detector.eval.evaluation import (EvalResult, PRCurve, _score_order, ap_f1_eer, evaluate, evaluate_frames,
                                   precision_recall)
from testpaths import golden_arrays

TAGS = [("r03", 0.3), ("r05", 0.5)]


@pytest.fixture(scope="module")
def g():
    return golden_arrays("golden_eval.npz")


def _inputs(g):
    return g["det_xy"], g["det_scores"], g["det_frames"], g["gt_xy"], g["gt_frames"]


# ---------------------------------------------------------------------------------------------
# golden


@pytest.mark.parametrize("tag,radius", TAGS)
def test_curve_matches_golden(g, tag, radius):
    c = precision_recall(*_inputs(g), radius=radius)
    for k in ("precisions", "recalls", "thresholds"):
        a = getattr(c, k)
        assert a.dtype == np.float32 and a.shape == (1017,)
        np.testing.assert_allclose(a, g[f"{tag}_{k}"], rtol=0, atol=1e-7)
        assert np.array_equal(a, g[f"{tag}_{k}"])          # in fact bit-identical
    assert c.num_gt == 886 and c.num_dropped == 0
    ap, f1, eer = ap_f1_eer(c)
    assert ap == pytest.approx(float(g[f"{tag}_ap"]), abs=1e-6)
    assert f1 == pytest.approx(float(g[f"{tag}_peak_f1"]), abs=1e-6)
    assert eer == pytest.approx(float(g[f"{tag}_eer"]), abs=1e-6)


def test_evaluate_matches_golden_and_readme_table(g):
    res = evaluate(*_inputs(g))
    assert res.radii == (0.3, 0.5)
    table = {0.3: (0.5861627, 0.7145466, 0.6907449, 0.6077, 0.6975),
             0.5: (0.7803831, 0.8314060, 0.7990971, 0.6981, 0.8014)}
    for tag, radius in TAGS:
        r = res[radius]
        assert r.ap == pytest.approx(float(g[f"{tag}_ap"]), abs=1e-6)
        assert r.peak_f1 == pytest.approx(float(g[f"{tag}_peak_f1"]), abs=1e-6)
        assert r.eer == pytest.approx(float(g[f"{tag}_eer"]), abs=1e-6)
        ap, f1, eer, p, rc = table[radius]
        assert (r.ap, r.peak_f1, r.eer) == pytest.approx((ap, f1, eer), abs=1e-6)
        assert (r.precision, r.recall) == pytest.approx((p, rc), abs=1e-4)
        assert r.num_gt == 886 and r.num_dets == 1017
        np.testing.assert_array_equal(r.curve.precisions, g[f"{tag}_precisions"])
    d = json.loads(json.dumps(res.to_dict()))
    assert set(d) == {"0.3", "0.5"}
    assert d["0.5"]["ap"] == pytest.approx(0.7803831, abs=1e-6) and d["0.3"]["num_dets"] == 1017
    with pytest.raises(KeyError):
        res[0.4]


def test_tie_order(g):
    """Exact score ties: the later input index goes first (reversed stable sort), and it matters."""
    s = g["det_scores"]
    c = precision_recall(*_inputs(g), radius=0.3)
    t, idx = c.thresholds, c.det_indices
    assert np.all(np.diff(t) <= 0)
    same = t[1:] == t[:-1]
    assert same.sum() > 50                                   # the golden set has many ties
    assert np.all(idx[1:][same] < idx[:-1][same])
    np.testing.assert_array_equal(s[idx], t)
    # Reversing the input order flips the order among ties and must change the curve, so the
    # golden comparison above does pin the tie order down.
    rev = [a[::-1] for a in _inputs(g)[:3]] + list(_inputs(g)[3:])
    c_rev = precision_recall(*rev, radius=0.3)
    np.testing.assert_array_equal(c_rev.thresholds, g["r03_thresholds"])
    assert not np.array_equal(c_rev.precisions, g["r03_precisions"])


def test_fast_score_order_equals_reversed_stable_argsort():
    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 17, 5000):
        s = rng.normal(0, 2, n).astype(np.float32)
        s = np.where(rng.random(n) < 0.5, np.round(s * 4) / 4, s).astype(np.float32)   # many exact ties
        s[rng.random(n) < 0.1] = 0.0
        s[rng.random(n) < 0.1] = -0.0                      # ties with +0.0
        s[rng.random(n) < 0.05] = np.float32(3.4e38)
        s[rng.random(n) < 0.05] = np.float32(-1e-45)       # subnormal
        ref = np.argsort(s, kind="mergesort")[::-1]
        np.testing.assert_array_equal(_score_order(s), ref)
        np.testing.assert_array_equal(_score_order(s.astype(np.float64)), ref)


def test_frame_ids_sparse_or_shifted(g):
    """Frame ids need not be compact: a huge offset or a sparse relabelling changes nothing."""
    x = list(_inputs(g))
    ref = precision_recall(*x, radius=0.5)
    for f in (lambda a: a + 10**15, lambda a: a * 7_000_000_019 - 5):
        y = x[:2] + [f(x[2])] + [x[3], f(x[4])]
        c = precision_recall(*y, radius=0.5)
        np.testing.assert_array_equal(c.precisions, ref.precisions)
        np.testing.assert_array_equal(c.recalls, ref.recalls)


def test_float64_inputs_agree(g):
    x = [a.astype(np.float64) if a.dtype == np.float32 else a for a in _inputs(g)]
    for tag, radius in TAGS:
        c = precision_recall(*x, radius=radius)
        np.testing.assert_allclose(c.precisions, g[f"{tag}_precisions"], atol=1e-7)
        assert ap_f1_eer(c)[0] == pytest.approx(float(g[f"{tag}_ap"]), abs=1e-6)


# ---------------------------------------------------------------------------------------------
# brute-force cross-check


def brute_force(det_xy, scores, frames, gt_xy, gt_frames, radius, ignore=None):
    """Re-solve every frame's maximum matching from scratch after each accepted detection."""
    det_xy, gt_xy = np.asarray(det_xy, float).reshape(-1, 2), np.asarray(gt_xy, float).reshape(-1, 2)
    ignore = np.zeros(len(gt_xy), bool) if ignore is None else np.asarray(ignore, bool)
    num_gt = int((~ignore).sum())
    order = np.argsort(scores, kind="stable")[::-1]
    accepted, tp_frame = {}, {}
    tp_total = kept = 0
    out = {"p": [], "r": [], "t": [], "i": [], "tp": []}
    for d in order:
        f = frames[d]
        accepted.setdefault(f, []).append(d)
        cnt = (gt_frames == f) & ~ignore
        tp = 0
        if cnt.any():
            ok = cdist(det_xy[accepted[f]], gt_xy[cnt]) <= radius
            rows, cols = linear_sum_assignment(ok, maximize=True)
            tp = int(ok[rows, cols].sum())
        inc = tp - tp_frame.get(f, 0)
        assert inc in (0, 1)
        tp_frame[f] = tp
        tp_total += inc
        ign = (gt_frames == f) & ignore
        if inc == 0 and ign.any() and (cdist(det_xy[[d]], gt_xy[ign]) <= radius).any():
            continue                                          # dropped
        kept += 1
        out["p"].append(tp_total / kept)
        out["r"].append(tp_total / num_gt if num_gt else math.nan)
        out["t"].append(scores[d])
        out["i"].append(d)
        out["tp"].append(bool(inc))
    return ({k: np.asarray(v, np.float32) for k, v in out.items() if k in "prt"},
            np.asarray(out["i"], np.int64), np.asarray(out["tp"], bool), len(scores) - kept)


@st.composite
def cases(draw):
    nf = draw(st.integers(1, 3))
    nd = draw(st.integers(0, 14))
    ng = draw(st.integers(0, 8))
    coord = st.integers(0, 4)             # integer coordinates: distances == radius happen exactly
    det_xy = np.array(draw(st.lists(st.tuples(coord, coord), min_size=nd, max_size=nd)), float).reshape(-1, 2)
    gt_xy = np.array(draw(st.lists(st.tuples(coord, coord), min_size=ng, max_size=ng)), float).reshape(-1, 2)
    scores = np.array(draw(st.lists(st.sampled_from([0.1, 0.2, 0.3, 0.7]), min_size=nd, max_size=nd)))
    frames = np.array(draw(st.lists(st.integers(0, nf - 1), min_size=nd, max_size=nd)), np.int64)
    gt_frames = np.array(draw(st.lists(st.integers(0, nf - 1), min_size=ng, max_size=ng)), np.int64)
    ignore = np.array(draw(st.lists(st.booleans(), min_size=ng, max_size=ng)), bool)
    radius = draw(st.sampled_from([1.0, 1.5, 2.0, 3.0]))
    return det_xy, scores, frames, gt_xy, gt_frames, radius, ignore


@settings(max_examples=400, deadline=None, derandomize=True)
@given(cases(), st.booleans())
def test_incremental_matches_brute_force(case, use_ignore):
    det_xy, scores, frames, gt_xy, gt_frames, radius, ignore = case
    ignore = ignore if use_ignore else None
    ref, idx, tp, ndrop = brute_force(det_xy, scores, frames, gt_xy, gt_frames, radius, ignore)
    c = precision_recall(det_xy, scores, frames, gt_xy, gt_frames, radius, gt_ignore=ignore)
    np.testing.assert_array_equal(c.det_indices, idx)
    np.testing.assert_array_equal(c.is_tp, tp)
    np.testing.assert_array_equal(c.precisions, ref["p"])
    np.testing.assert_array_equal(c.recalls, ref["r"])
    np.testing.assert_array_equal(c.thresholds, ref["t"])
    assert c.num_dropped == ndrop


def test_brute_force_on_dense_random_frames():
    """Bigger frames (many detections and persons, many augmenting paths) than hypothesis draws."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        nd, ng, nf = 120, 40, 3
        det_xy = rng.uniform(0, 3, (nd, 2))
        gt_xy = rng.uniform(0, 3, (ng, 2))
        scores = np.round(rng.random(nd), 1)
        frames, gt_frames = rng.integers(0, nf, nd), rng.integers(0, nf, ng)
        ignore = rng.random(ng) < 0.2
        for ign in (None, ignore):
            ref, idx, tp, _ = brute_force(det_xy, scores, frames, gt_xy, gt_frames, 0.5, ign)
            c = precision_recall(det_xy, scores, frames, gt_xy, gt_frames, 0.5, gt_ignore=ign)
            np.testing.assert_array_equal(c.precisions, ref["p"])
            np.testing.assert_array_equal(c.recalls, ref["r"])
            np.testing.assert_array_equal(c.is_tp, tp)


def test_augmenting_path_needed():
    # person A at 0, B at 1; det a (best) at 0.5 is within 0.5 of both, det b only near A.
    # Greedy would give a->A and reject b; the maximum matching is a->B, b->A.
    c = precision_recall([[0.5, 0], [0, 0.1]], [0.9, 0.8], [0, 0], [[0, 0], [1, 0]], [0, 0], radius=0.5)
    np.testing.assert_array_equal(c.precisions, [1, 1])
    np.testing.assert_array_equal(c.recalls, [0.5, 1])


def test_long_augmenting_chain():
    """A path through the whole frame: persons 0..n at x = k, detection k at x = k + 0.5 reaches k and
    k + 1, accepted left to right, then one reaching only person 0: every acceptance is a TP, the last
    one through an augmenting path of length 2n + 1 (deeper than Python's recursion limit)."""
    n = 3000
    det_x = np.r_[np.arange(n) + 0.5, -0.4]
    det_xy = np.c_[det_x, np.zeros(n + 1)]
    scores = np.r_[np.linspace(1.0, 0.5, n), 0.1]
    gt_xy = np.c_[np.arange(n + 1.0), np.zeros(n + 1)]
    c = precision_recall(det_xy, scores, np.zeros(n + 1, int), gt_xy, np.zeros(n + 1, int), radius=0.5)
    assert c.is_tp.all()
    assert c.recalls[-1] == 1.0 and c.precisions[-1] == 1.0


def test_radius_is_inclusive():
    c = precision_recall([[0.0, 0.5]], [1.0], [3], [[0.0, 0.0]], [3], radius=0.5)
    assert c.is_tp.tolist() == [True]
    c = precision_recall([[0.0, 0.5]], [1.0], [3], [[0.0, 0.0]], [3], radius=0.4999)
    assert c.is_tp.tolist() == [False]


def test_frames_are_independent():
    # same position, different frames: no cross-frame matching
    c = precision_recall([[0, 0], [0, 0]], [0.9, 0.8], [1, 2], [[0, 0]], [1], radius=0.3)
    np.testing.assert_array_equal(c.precisions, [1, 0.5])
    np.testing.assert_array_equal(c.recalls, [1, 1])


# ---------------------------------------------------------------------------------------------
# the ignore mask


def test_ignore_dropped_detection_removed_from_curve():
    # counted C at (0,0), ignored I at (5,0); dets: on C (TP), on I (dropped), far away (FP)
    det_xy = [[0, 0.1], [5, 0.1], [10, 0]]
    c = precision_recall(det_xy, [0.9, 0.8, 0.7], [0, 0, 0], [[0, 0], [5, 0]], [0, 0], 0.3,
                         gt_ignore=[False, True])
    assert c.num_gt == 1 and c.num_dropped == 1
    np.testing.assert_array_equal(c.det_indices, [0, 2])
    np.testing.assert_allclose(c.precisions, [1, 0.5])
    np.testing.assert_allclose(c.recalls, [1, 1])
    np.testing.assert_allclose(c.thresholds, [0.9, 0.7])
    # without the mask the same detection is an FP and the other person is missed
    c0 = precision_recall(det_xy, [0.9, 0.8, 0.7], [0, 0, 0], [[0, 0], [5, 0]], [0, 0], 0.3)
    np.testing.assert_allclose(c0.precisions, [1, 1, 2 / 3], atol=1e-7)
    np.testing.assert_allclose(c0.recalls, [0.5, 1, 1])


def test_ignore_counted_person_matched_first():
    # det a (best) at (0.2, 0) is within 0.3 of counted C (0,0) and ignored I (0.4,0): TP for C.
    # det b at (0.25, 0), same neighbours: C is taken, so b is dropped, not an FP.
    c = precision_recall([[0.2, 0], [0.25, 0]], [0.9, 0.8], [0, 0], [[0, 0], [0.4, 0]], [0, 0], 0.3,
                         gt_ignore=np.array([False, True]))
    np.testing.assert_array_equal(c.is_tp, [True])
    np.testing.assert_allclose(c.precisions, [1])
    np.testing.assert_allclose(c.recalls, [1])
    assert c.num_dropped == 1
    # the ignored person never absorbs a detection a counted one could take through an augmenting
    # path: a near C1 and C2, b near C1 and an ignored person -> both TP
    c = precision_recall([[0.5, 0], [0, 0.1]], [0.9, 0.8], [0, 0], [[0, 0], [1, 0], [0, 0.3]], [0, 0, 0],
                         0.5, gt_ignore=[False, False, True])
    np.testing.assert_array_equal(c.is_tp, [True, True])
    np.testing.assert_allclose(c.recalls, [0.5, 1])


def test_ignore_several_duplicates_dropped_and_all_ignored():
    det_xy = [[1, 0], [1.1, 0], [0.9, 0], [4, 4]]
    c = precision_recall(det_xy, [0.4, 0.3, 0.2, 0.1], [0] * 4, [[1, 0]], [0], 0.3, gt_ignore=[True])
    assert c.num_gt == 0 and c.num_dropped == 3
    np.testing.assert_array_equal(c.det_indices, [3])
    np.testing.assert_array_equal(c.precisions, [0])
    assert np.isnan(c.recalls).all()
    assert all(math.isnan(v) for v in ap_f1_eer(c))


# ---------------------------------------------------------------------------------------------
# edge cases, AP/F1/EER, validation


def test_empty_inputs():
    z2, z = np.zeros((0, 2)), np.zeros(0)
    c = precision_recall(z2, z, np.zeros(0, int), [[0, 0], [1, 1]], [0, 1], 0.5)
    assert c.num_dets == 0 and c.num_gt == 2
    assert ap_f1_eer(c) == (0.0, 0.0, 0.0)
    r = evaluate(z2, z, [], [[0, 0]], [0])[0.5]
    assert r.ap == 0 and r.recall == 0 and math.isnan(r.precision) and r.num_dets == 0
    c = precision_recall([[0, 0], [1, 1]], [0.5, 0.6], [0, 0], z2, [], 0.5)
    np.testing.assert_array_equal(c.precisions, [0, 0])
    assert np.isnan(c.recalls).all() and c.num_gt == 0
    c = precision_recall([], [], [], [], [], 0.5)
    assert c.num_dets == 0 and c.num_gt == 0
    d = evaluate([], [], [], [], []).to_dict()
    assert d["0.3"]["ap"] is None and json.dumps(d)


def test_ap_f1_eer_small_known_values():
    # precision 1, 1, 2/3, 1/2; recall 1/3, 2/3, 2/3, 2/3 (3 persons)
    c = PRCurve(precisions=np.float32([1, 1, 2 / 3, 0.5]), recalls=np.float32([1 / 3, 2 / 3, 2 / 3, 2 / 3]),
                thresholds=np.float32([4, 3, 2, 1]), num_gt=3)
    ap, f1, eer = ap_f1_eer(c)
    assert ap == pytest.approx(1 / 3, abs=1e-7)               # only (1/3 -> 2/3) at precision 1 has width
    assert f1 == pytest.approx(0.8, abs=1e-7)                 # 2 * 1 * 2/3 / (5/3)
    assert eer == pytest.approx(2 / 3, abs=1e-7)              # |P - R| = 0 at the third entry
    # leading zeros are skipped for EER
    c = PRCurve(precisions=np.float32([0, 0, 1 / 3, 0.5]), recalls=np.float32([0, 0, 0.5, 1]),
                thresholds=np.float32([4, 3, 2, 1]), num_gt=2)
    assert ap_f1_eer(c)[2] == pytest.approx((1 / 3 + 0.5) / 2, abs=1e-7)
    c = PRCurve(precisions=np.float32([0, 0]), recalls=np.float32([0, 0]), thresholds=np.float32([1, 0]), num_gt=2)
    assert ap_f1_eer(c) == (0.0, 0.0, 0.0)


def test_ap_equals_trapezoid_like_sklearn_auc(g):
    c = precision_recall(*_inputs(g), radius=0.5)
    ref = float(np.trapezoid(c.precisions, c.recalls))      # what sklearn.metrics.auc computes
    assert ap_f1_eer(c)[0] == ref


def test_validation_errors():
    xy, s, f = np.zeros((3, 2)), np.ones(3), np.zeros(3, int)
    gxy, gf = np.zeros((2, 2)), np.zeros(2, int)
    with pytest.raises(ValueError, match="det_frames"):
        precision_recall(xy, s, np.zeros(2, int), gxy, gf, 0.5)
    with pytest.raises(ValueError, match="det_xy"):
        precision_recall(np.zeros((4, 2)), s, f, gxy, gf, 0.5)
    with pytest.raises(ValueError, match="gt_frames"):
        precision_recall(xy, s, f, gxy, np.zeros(3, int), 0.5)
    bad = xy.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"det_xy.*\[2, 1\]"):
        precision_recall(bad, s, f, gxy, gf, 0.5)
    bad = gxy.copy()
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"gt_xy.*\[1, 0\]"):
        evaluate(xy, s, f, bad, gf)
    with pytest.raises(ValueError, match=r"det_scores.*index 1"):
        precision_recall(xy, [1, np.nan, 0], f, gxy, gf, 0.5)
    with pytest.raises(ValueError, match="det_frames"):
        precision_recall(xy, s, np.zeros(3), gxy, gf, 0.5)
    with pytest.raises(ValueError, match="gt_ignore"):
        precision_recall(xy, s, f, gxy, gf, 0.5, gt_ignore=[0, 1])
    with pytest.raises(ValueError, match="gt_ignore"):
        precision_recall(xy, s, f, gxy, gf, 0.5, gt_ignore=[True])
    for r in (0, -1, float("nan"), True):
        with pytest.raises(ValueError, match="radius"):
            precision_recall(xy, s, f, gxy, gf, r)
    with pytest.raises(ValueError, match="radii"):
        evaluate(xy, s, f, gxy, gf, radii=())


def test_curve_is_immutable(g):
    c = precision_recall(*_inputs(g), radius=0.3)
    with pytest.raises(ValueError):
        c.precisions[0] = 0
    with pytest.raises(Exception):
        c.num_gt = 1
    assert isinstance(evaluate(*_inputs(g)), EvalResult)


def test_no_torch_import():
    code = "import sys, detector.eval.evaluation; sys.exit(1 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_evaluate_frames_matches_evaluate():
    from detector.eval.evaluation import evaluate
    frames = [(np.array([[1.0, 0.0], [3.0, 3.0]]), np.array([0.9, 0.2]), np.array([[1.0, 0.1]])),
              (np.zeros((0, 2)), np.zeros(0), np.array([[2.0, 0.0]]))]
    res = evaluate_frames(frames)
    gt = np.array([[np.cos(0.1), np.sin(0.1)], [2.0, 0.0]])
    ref = evaluate(np.array([[1.0, 0.0], [3.0, 3.0]]), np.array([0.9, 0.2]), np.array([0, 0]), gt,
                   np.array([0, 1]))
    assert res.to_dict() == ref.to_dict()
