"""detector.nets.postprocess against the golden outputs of the published implementation (golden_io.npz)."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage
from golden_tolerance import XY_ATOL, XY_RTOL

from detector.nets.postprocess import (
    PostprocessConfig,
    _blur3,
    distance_nms,
    drow_voting,
    postprocess,
    regressed_centres,
)

PREDS = ["dr_spaam_w17", "dr_spaam_w11", "drow3", "oracle"]
# drow3_pred_cls: the no-return rays 9, 60, 215, 221, 445 have identical cutouts and scores, and nms
# keeps all five; the reference's order among them comes from an unstable argsort (golden README).
DROW3_TIED_RAYS = [9, 60, 215, 221, 445]


def golden_preds(golden_io, p):
    """The predictions the golden post-processing used (frame 9). For DR-SPAAM the batch outputs; the
    README states (and test_dr_spaam_batch_equals_sequential_frame9 checks) they equal frame 9 of the
    sequential run bit for bit."""
    if p.startswith("dr_spaam"):
        return golden_io[f"{p}_batch_pred_cls"], golden_io[f"{p}_batch_pred_reg"]
    return golden_io[f"{p}_pred_cls"], golden_io[f"{p}_pred_reg"]


def test_dr_spaam_batch_equals_sequential_frame9(golden_io):
    for w in ("w11", "w17"):
        assert np.array_equal(golden_io[f"dr_spaam_{w}_batch_pred_cls"], golden_io[f"dr_spaam_{w}_pred_cls"][9])
        assert np.array_equal(golden_io[f"dr_spaam_{w}_batch_pred_reg"], golden_io[f"dr_spaam_{w}_pred_reg"][9])


def _relabel_to_golden(our_xy, gold_xy, tied_rows):
    """perm[k] = our row that equals golden row k; identity is required outside ``tied_rows``."""
    perm = np.arange(len(gold_xy))
    for k in tied_rows:
        hits = np.flatnonzero(np.all(np.abs(our_xy - gold_xy[k]) <= XY_ATOL + XY_RTOL * np.abs(gold_xy[k]), axis=1))
        assert hits.size == 1, f"golden det {k} not found exactly once in ours"
        perm[k] = hits[0]
    assert sorted(perm[tied_rows]) == sorted(tied_rows), "tied detections moved outside their block"
    return perm


def _check_nms(our, gold_xy, gold_cls, gold_mask, tied_points=()):
    xy, cls, mask = our
    assert xy.dtype == np.float64 and xy.shape == gold_xy.shape
    assert cls.dtype == np.float32 and cls.shape == gold_cls.shape
    assert mask.dtype == np.int32 and mask.shape == gold_mask.shape
    tied_rows = sorted(int(gold_mask[i]) - 1 for i in tied_points)
    perm = _relabel_to_golden(xy, gold_xy, tied_rows)
    np.testing.assert_allclose(xy[perm], gold_xy, rtol=XY_RTOL, atol=XY_ATOL)
    np.testing.assert_allclose(cls[perm], gold_cls, rtol=0, atol=1e-6)
    inv = np.zeros(len(perm) + 1, np.int32)
    inv[perm + 1] = np.arange(1, len(perm) + 1)     # our id -> golden id
    np.testing.assert_array_equal(inv[mask], gold_mask)
    return perm


@pytest.mark.parametrize("p", PREDS)
def test_nms_matches_golden(golden_io, p):
    cls, reg = golden_preds(golden_io, p)
    tied = DROW3_TIED_RAYS if p == "drow3" else ()
    our = distance_nms(golden_io["scans"][9], golden_io["phi"], cls[:, 0], reg)
    perm = _check_nms(our, golden_io[f"{p}_nms_dets_xy"], golden_io[f"{p}_nms_dets_cls"], golden_io[f"{p}_nms_instance_mask"], tied)
    if p == "drow3":
        # the tie really is there and really is kept: five rows, same score
        rows = sorted(int(golden_io["drow3_nms_instance_mask"][i]) - 1 for i in tied)
        assert len(set(golden_io["drow3_nms_dets_cls"][rows])) == 1 and rows == list(range(rows[0], rows[0] + 5))
    else:
        np.testing.assert_array_equal(perm, np.arange(len(perm)))
    # (N, 1) scores, as the networks give them, are accepted too
    np.testing.assert_array_equal(distance_nms(golden_io["scans"][9], golden_io["phi"], cls, reg)[2], our[2])


@pytest.mark.parametrize("p", ["dr_spaam", "drow3"])
def test_nms_matches_golden_detector_path(golden_io, p):
    """The end-to-end Detector: float32 linspace phi and its own last predictions."""
    our = distance_nms(golden_io["scans"][9], golden_io["detector_scan_phi"], golden_io[f"detector_{p}_pred_cls_last"][:, 0],
                       golden_io[f"detector_{p}_pred_reg_last"])
    gold_xy = golden_io[f"detector_{p}_dets_xy"].astype(np.float64)
    tied = ()
    if p == "drow3":
        c = golden_io["detector_drow3_pred_cls_last"][:, 0]
        vals, cnt = np.unique(c, return_counts=True)
        tied = np.flatnonzero(np.isin(c, vals[cnt > 1]))
        assert len(tied) == 5
    _check_nms(our, gold_xy, golden_io[f"detector_{p}_dets_cls"], golden_io[f"detector_{p}_instance_mask"], tied)


@pytest.mark.parametrize("p", PREDS)
def test_voting_matches_golden(golden_io, p):
    cls, reg = golden_preds(golden_io, p)
    xy, dcls, mask = drow_voting(golden_io["scans"][9], golden_io["phi"], cls, reg)
    gold_xy, gold_cls, gold_mask = (golden_io[f"{p}_group_dets_xy"], golden_io[f"{p}_group_dets_cls"],
                                    golden_io[f"{p}_group_instance_mask"])
    assert gold_cls.shape == (len(gold_xy), 1)
    # we return (K,) scores; the published (K, 1) is dets_cls[:, None]
    assert dcls.shape == (len(gold_xy),) and dcls.dtype == np.float32
    assert xy.shape == gold_xy.shape and xy.dtype == np.float64
    np.testing.assert_array_equal(mask, gold_mask)
    np.testing.assert_allclose(xy, gold_xy, rtol=XY_RTOL, atol=XY_ATOL)
    np.testing.assert_allclose(dcls[:, None], gold_cls, rtol=0, atol=1e-6)
    # golden masks use 0 for "no detection"; ids are 1..K and every detection has members
    assert gold_mask.min() == 0 and set(np.unique(gold_mask[gold_mask > 0])) == set(range(1, len(xy) + 1))


def test_voting_via_postprocess_and_config(golden_io):
    cls, reg = golden_preds(golden_io, "oracle")
    a = postprocess(golden_io["scans"][9], golden_io["phi"], cls, reg, PostprocessConfig(method="voting"))
    np.testing.assert_array_equal(a[2], golden_io["oracle_group_instance_mask"])
    b = postprocess(golden_io["scans"][9], golden_io["phi"], cls, reg)          # default: nms 0.5
    np.testing.assert_array_equal(b[2], golden_io["oracle_nms_instance_mask"])


def test_blur_matches_gaussian_filter_and_opencv_kernel():
    rng = np.random.default_rng(0)
    grid = rng.random((17, 11))
    grid[rng.random(grid.shape) < 0.6] = 0
    np.testing.assert_allclose(_blur3(grid, 0.5),
                               ndimage.gaussian_filter(grid, 0.5, mode="mirror", truncate=2.0), rtol=0, atol=1e-15)
    # any sigma keeps 3 taps (OpenCV ksize (3, 3)), border REFLECT_101 (the edge cell is not repeated)
    s = 1.4
    w = math.exp(-1 / (2 * s * s))
    k0, k1 = w / (1 + 2 * w), 1 / (1 + 2 * w)
    imp = np.zeros((5, 5))
    imp[0, 2] = 1.0
    out = _blur3(imp, s)
    assert out[0, 2] == pytest.approx(k1 * k1, abs=1e-15)
    assert out[1, 2] == pytest.approx(k0 * k1, abs=1e-15)
    assert out[0, 1] == pytest.approx(k1 * k0, abs=1e-15)
    assert out[2, 2] == 0.0 and out[0, 0] == 0.0          # 3 taps only
    assert out.sum() == pytest.approx(k1 * (2 * k0 + k1) + k0 * (2 * k0 + k1), abs=1e-15)


def test_regressed_centres_frame_convention():
    scan = np.array([2.0, 3.0])
    phi = np.array([0.0, np.pi / 2])
    # dy is along the beam (radial), dx across it (counter-clockwise positive)
    xy = regressed_centres(scan, phi, np.array([[0.0, 0.5], [0.4, 0.0]]))
    np.testing.assert_allclose(xy[0], [2.5, 0.0], atol=1e-12)
    r, a = math.hypot(0.4, 3.0), math.pi / 2 + math.atan2(0.4, 3.0)
    np.testing.assert_allclose(xy[1], [r * math.cos(a), r * math.sin(a)], atol=1e-12)
    assert xy[1, 0] < 0      # a counter-clockwise offset at 90 deg moves the centre towards -x


def test_nms_small_known_case():
    # four points on the x axis (phi = 0), zero offsets: centres at 1.0, 1.3, 1.6, 3.0
    scan = np.array([1.0, 1.3, 1.6, 3.0])
    phi = np.zeros(4)
    reg = np.zeros((4, 2))
    cls = np.array([0.9, 0.95, 0.2, 0.1])
    xy, dcls, mask = distance_nms(scan, phi, cls, reg, min_dist=0.5)
    # 1.3 (0.95) kept, suppresses 1.0 and 1.6; 3.0 kept
    np.testing.assert_allclose(xy, [[1.3, 0.0], [3.0, 0.0]])
    np.testing.assert_allclose(dcls, [0.95, 0.1])
    np.testing.assert_array_equal(mask, [1, 1, 1, 2])
    # 0.35: 1.3 still suppresses both neighbours (0.3 away); 0.25: nothing is suppressed
    xy, dcls, mask = distance_nms(scan, phi, cls, reg, min_dist=0.35)
    np.testing.assert_allclose(xy[:, 0], [1.3, 3.0])
    xy, dcls, mask = distance_nms(scan, phi, cls, reg, min_dist=0.25)
    np.testing.assert_allclose(xy[:, 0], [1.3, 1.0, 1.6, 3.0])
    np.testing.assert_array_equal(mask, [2, 1, 3, 4])
    # the last kept detection within min_dist wins: 1.3 (score 0.1) is within 0.31 of 1.0 and 1.6, both kept
    xy, dcls, mask = distance_nms(scan, phi, np.array([0.9, 0.1, 0.8, 0.5]), reg, min_dist=0.31)
    np.testing.assert_allclose(xy[:, 0], [1.0, 1.6, 3.0])
    np.testing.assert_array_equal(mask, [1, 2, 2, 3])


def _nms_brute_force(scan, phi, cls, reg, min_dist):
    """Loop over all points in score order with a full distance matrix (test reference)."""
    xy = regressed_centres(scan, phi, reg)
    order = np.argsort(-cls, kind="stable")
    xs = xy[order]
    dist = np.sqrt(np.square(xs[:, None, 0] - xs[None, :, 0]) + np.square(xs[:, None, 1] - xs[None, :, 1]))
    keep = np.ones(len(xs), bool)
    mask = np.zeros(len(xs), np.int32)
    k = 0
    for i in range(len(xs)):
        if keep[i]:
            near = dist[i] < min_dist
            keep[near] = False
            keep[i] = True
            k += 1
            mask[order[near]] = k
    return xs[keep], cls[order][keep], mask


def test_nms_random_against_brute_force():
    rng = np.random.default_rng(11)
    for trial in range(30):
        n = int(rng.integers(1, 300))
        if trial % 2:
            # centres on a 0.25 m lattice along the x axis: many pairs exactly min_dist apart
            scan, phi, reg = rng.integers(4, 40, n) * 0.25, np.zeros(n), np.zeros((n, 2))
        else:
            scan, phi = rng.uniform(0.5, 10, n), rng.uniform(-2, 2, n)
            reg = rng.normal(0, 0.5, (n, 2))
        cls = np.round(rng.random(n), 2)                 # with ties
        md = float(rng.choice([0.25, 0.5, 1.0]))
        xy, c, m = distance_nms(scan, phi, cls, reg, min_dist=md)
        rxy, rc, rm = _nms_brute_force(scan, phi, cls, reg, md)
        np.testing.assert_array_equal(xy, rxy)
        np.testing.assert_array_equal(c, rc.astype(np.float32))
        np.testing.assert_array_equal(m, rm)
        assert m.min() >= 1


def test_voting_small_known_case():
    # two tight clusters of centres and one low-score point below min_score
    scan = np.array([2.0, 2.02, 2.04, 5.0, 5.01, 7.0])
    phi = np.zeros(6)
    reg = np.zeros((6, 2))
    cls = np.array([0.5, 0.7, 0.6, 0.9, 0.8, 1e-6])
    xy, dcls, mask = drow_voting(scan, phi, cls, reg)
    np.testing.assert_allclose(xy, [[2.02, 0.0], [5.005, 0.0]], atol=1e-12)
    np.testing.assert_allclose(dcls, [0.6, 0.85], atol=1e-7)
    np.testing.assert_array_equal(mask, [1, 1, 1, 2, 2, 0])
    # outside the grid: no votes, no detections, all-zero mask
    xy, dcls, mask = drow_voting(scan + 20.0, phi, cls, reg)
    assert xy.shape == (0, 2) and dcls.shape == (0,) and not mask.any()
    # centres just below y_min still land in bin 0 (truncating cast), as in the published code
    xy, _, mask = drow_voting(np.array([5.08]), np.array([-np.pi / 2]), np.array([0.5]), np.zeros((1, 2)))
    np.testing.assert_allclose(xy, [[0.0, -5.08]], atol=1e-12)
    assert mask.tolist() == [1]


def test_voting_maximum_without_votes_is_dropped():
    # eight equal votes on the ring of bins around an empty bin; a wide blur makes the empty centre
    # the only maximum, and a collection radius below one bin leaves it without votes
    cx, cy = 3.05, 2.05                                   # centre of bin (180, 70)
    ring = np.array([(cx + i * 0.1, cy + j * 0.1) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j])
    scan, phi = np.hypot(ring[:, 0], ring[:, 1]), np.arctan2(ring[:, 1], ring[:, 0])
    args = (scan, phi, np.full(8, 0.5), np.zeros((8, 2)))
    xy, c, m = drow_voting(*args, blur_sigma=5.0, vote_radius=0.3)
    np.testing.assert_allclose(xy, [[cx, cy]], atol=1e-9)      # all eight join the centre
    np.testing.assert_array_equal(m, np.ones(8))
    xy, c, m = drow_voting(*args, blur_sigma=5.0, vote_radius=0.05)
    assert xy.shape == (0, 2) and c.shape == (0,) and not m.any() and np.isfinite(xy).all()


def test_empty_scan():
    for f in (distance_nms, drow_voting):
        xy, c, m = f(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 2)))
        assert xy.shape == (0, 2) and c.shape == (0,) and m.shape == (0,)


def test_bad_inputs():
    scan, phi, cls, reg = np.ones(5), np.zeros(5), np.full(5, 0.5), np.zeros((5, 2))
    with pytest.raises(ValueError, match="phi"):
        distance_nms(scan, np.zeros(4), cls, reg)
    with pytest.raises(ValueError, match="pred_reg"):
        drow_voting(scan, phi, cls, np.zeros((5, 3)))
    bad = cls.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"pred_cls.*index 3"):
        distance_nms(scan, phi, bad, reg)
    with pytest.raises(ValueError, match="min_dist"):
        distance_nms(scan, phi, cls, reg, min_dist=0)
    with pytest.raises(ValueError, match="x_range"):
        drow_voting(scan, phi, cls, reg, x_range=(-15, 15.05))


def test_config_validation():
    assert PostprocessConfig().method == "nms"
    with pytest.raises(ValueError, match="method"):
        PostprocessConfig(method="mean-shift")
    with pytest.raises(ValueError, match="vote_radius"):
        PostprocessConfig(method="voting", vote_radius=-1)
    with pytest.raises(ValueError, match="blur_sigma"):
        PostprocessConfig(blur_sigma=float("nan"))
    with pytest.raises(ValueError, match="y_range"):
        PostprocessConfig(y_range=(5, -5))
    with pytest.raises(ValueError, match="x_range"):
        PostprocessConfig(x_range=(-15, 15.03))
    c = PostprocessConfig(x_range=[-10, 10])
    assert c.x_range == (-10.0, 10.0)
    with pytest.raises(Exception):
        c.method = "voting"   # frozen
    with pytest.raises(ValueError, match="config"):
        postprocess(np.ones(2), np.zeros(2), np.ones(2), np.zeros((2, 2)), config={"method": "nms"})


def test_no_torch_import():
    code = ("import sys, detector.nets.postprocess; "
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
