"""Speed of detector.eval.evaluation.precision_recall and detector.nets.postprocess, against naive baselines
measured in the same run.

    python -m benchmarks.perf_eval              # DROW-test-sized synthetic set + golden data
    python -m benchmarks.perf_eval --naive-frames 2428   # time the naive evaluation on every frame

* Evaluation: a synthetic set the size of the DROW test split (2,428 frames, about 70 detections
  per frame as distance NMS without a score threshold gives, 3-10 persons per frame), both radii.
  The baseline re-solves the frame's assignment (``linear_sum_assignment``) after every accepted
  detection, as the published code does; it is timed on the first ``--naive-frames`` frames only
  and extrapolated linearly in the number of detections (each step costs about the same), which
  the output says. On that subset both must give identical curves (checked).
* The golden eval set (1,017 detections, 288 frames): ours and the naive baseline in full; the
  reference implementation took 25-29 ms per radius (shared/reference/timings.md, same kind of VM).
* Post-processing on the golden predictions (450 points): ours against a straightforward
  loop-over-points NMS and a loop-over-maxima voting written for this benchmark; the reference
  took 1.18 ms (nms) and 2.65 ms (voting) per call (timings.md).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from detector.eval.evaluation import ap_f1_eer, evaluate, precision_recall
from detector.nets.postprocess import distance_nms, drow_voting, regressed_centres

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden"


def timeit(fn, repeat: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


# ---------------------------------------------------------------------------------------------
# data


def synthetic_drow_test(num_frames: int = 2428, dets_per_frame: float = 70.0, seed: int = 0):
    """Persons 3-10 per frame in the DROW field of view; detections: each person found with p 0.85
    (N(0, 0.15 m) jitter, high score), duplicates with p 0.3, the rest false positives anywhere,
    Poisson(dets_per_frame) in total per frame; 10% of scores rounded to 0.05 (exact ties)."""
    rng = np.random.default_rng(seed)
    fov = np.deg2rad(112.25)
    dxy, ds, df, gxy, gf = [], [], [], [], []
    for f in range(num_frames):
        ng = int(rng.integers(3, 11))
        r, a = rng.uniform(1, 15, ng), rng.uniform(-fov, fov, ng)
        p = np.c_[r * np.cos(a), r * np.sin(a)]
        gxy.append(p)
        gf.append(np.full(ng, f))
        hit = p[rng.random(ng) < 0.85]
        dup = p[rng.random(ng) < 0.3]
        tp = np.r_[hit, dup] + rng.normal(0, 0.15, (len(hit) + len(dup), 2))
        nfp = max(int(rng.poisson(dets_per_frame)) - len(tp), 0)
        r, a = rng.uniform(0.5, 15, nfp), rng.uniform(-fov, fov, nfp)
        fp = np.c_[r * np.cos(a), r * np.sin(a)]
        s = np.r_[rng.normal(1.5, 1, len(hit)), rng.normal(0, 1, len(dup)), rng.normal(-1, 1, nfp)]
        dxy.append(np.r_[tp, fp])
        ds.append(1 / (1 + np.exp(-s)))
        df.append(np.full(len(s), f))
    ds = np.concatenate(ds).astype(np.float32)
    tie = rng.random(ds.shape[0]) < 0.1
    ds[tie] = np.round(ds[tie] / 0.05) * 0.05
    return (np.concatenate(dxy).astype(np.float32), ds, np.concatenate(df).astype(np.int64),
            np.concatenate(gxy).astype(np.float32), np.concatenate(gf).astype(np.int64))


# ---------------------------------------------------------------------------------------------
# naive baselines (written for this benchmark)


def naive_precision_recall(det_xy, det_scores, det_frames, gt_xy, gt_frames, radius):
    """Re-solve the frame's assignment after every accepted detection (the published approach)."""
    order = np.argsort(det_scores, kind="stable")[::-1]
    gt_by_frame = {}
    for f in np.unique(gt_frames):
        gt_by_frame[f] = gt_xy[gt_frames == f].astype(np.float64)
    accepted, tp_frame = {}, {}
    tp_total = 0
    n = len(order)
    prec, rec = np.empty(n, np.float32), np.empty(n, np.float32)
    for i, d in enumerate(order):
        f = det_frames[d]
        acc = accepted.setdefault(f, [])
        acc.append(d)
        g = gt_by_frame.get(f)
        if g is not None:
            ok = cdist(g, det_xy[acc].astype(np.float64)) <= radius
            rows, cols = linear_sum_assignment(~ok)
            tp = int(ok[rows, cols].sum())
            tp_total += tp - tp_frame.get(f, 0)
            tp_frame[f] = tp
        prec[i] = tp_total / (i + 1)
        rec[i] = tp_total / len(gt_xy)
    return prec, rec, det_scores[order]


def naive_nms(scan, phi, cls, reg, min_dist=0.5):
    """Loop over every point in score order with a full distance matrix."""
    xy = regressed_centres(scan, phi, reg)
    order = np.argsort(-cls, kind="stable")
    xs = xy[order]
    dist = np.linalg.norm(xs[:, None] - xs[None], axis=2)
    keep = np.ones(len(xs), bool)
    mask = np.zeros(len(xs), np.int32)
    k = 0
    for i in range(len(xs)):
        if not keep[i]:
            continue
        near = dist[i] < min_dist
        keep[near] = False
        keep[i] = True
        k += 1
        mask[order[near]] = k
    return xs[keep], cls[order][keep].astype(np.float32), mask


def naive_voting(scan, phi, cls, reg, bin_size=0.1, sigma=0.5, x0=-15.0, y0=-5.0, nx=300, ny=200, radius=0.3):
    """Point-by-point voting and a Python loop over maxima."""
    xy = regressed_centres(scan, phi, reg)
    grid = np.zeros((nx, ny))
    votes = []
    for n in range(len(xy)):
        i, j = int((xy[n, 0] - x0) / bin_size), int((xy[n, 1] - y0) / bin_size)
        if cls[n] > 1e-5 and 0 <= i < nx and 0 <= j < ny and xy[n, 0] - x0 > -bin_size and xy[n, 1] - y0 > -bin_size:
            grid[i, j] += cls[n]
            votes.append(n)
    grid = ndimage.gaussian_filter(grid, sigma, mode="mirror", truncate=2.0)
    peaks = np.argwhere((grid == ndimage.maximum_filter(grid, 3)) & (grid > 0))
    anchors = np.c_[x0 + (peaks[:, 0] + 0.5) * bin_size, y0 + (peaks[:, 1] + 0.5) * bin_size]
    votes = np.asarray(votes)
    mask = np.zeros(len(xy), np.int32)
    for n in votes:
        d = np.linalg.norm(anchors - xy[n], axis=1)
        k = int(np.argmin(d))
        if d[k] < radius:
            mask[n] = k + 1
    dets, dcls = [], []
    for k in range(len(anchors)):
        m = mask == k + 1
        dets.append(xy[m].mean(0))
        dcls.append(cls[m].mean())
    return np.asarray(dets), np.asarray(dcls, np.float32), mask


# ---------------------------------------------------------------------------------------------


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2428)
    ap.add_argument("--dets-per-frame", type=float, default=70.0)
    ap.add_argument("--naive-frames", type=int, default=243,
                    help="frames of the synthetic set on which the naive evaluation is timed (then extrapolated)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    rows = []

    def row(item, ours, base, base_note=""):
        rows.append((item, ours, base, base_note))

    # --- synthetic DROW-test-sized set
    t = time.perf_counter()
    data = synthetic_drow_test(args.frames, args.dets_per_frame, args.seed)
    gen_s = time.perf_counter() - t
    det_xy, det_s, det_f, gt_xy, gt_f = data
    print(f"synthetic set: {args.frames} frames, {len(det_s)} detections ({len(det_s) / args.frames:.1f}/frame), "
          f"{len(gt_xy)} persons, {len(det_s) - len(np.unique(det_s))} tied scores  (generated in {gen_s:.1f} s)")

    sub_frames = min(args.naive_frames, args.frames)
    dm, gm = det_f < sub_frames, gt_f < sub_frames
    sub = (det_xy[dm], det_s[dm], det_f[dm], gt_xy[gm], gt_f[gm])
    scale = len(det_s) / max(int(dm.sum()), 1)
    for radius in (0.3, 0.5):
        ours = timeit(lambda: precision_recall(*data, radius=radius), args.repeat)
        # correctness on the subset, then the naive timing there (1 run, it is slow)
        c = precision_recall(*sub, radius=radius)
        t = time.perf_counter()
        p, r, th = naive_precision_recall(*sub, radius=radius)
        naive_sub = time.perf_counter() - t
        assert np.array_equal(p, c.precisions) and np.array_equal(r, c.recalls) and np.array_equal(th, c.thresholds), \
            "naive and incremental curves differ"
        note = "" if sub_frames == args.frames else f"extrapolated x{scale:.2f} from {sub_frames} frames ({naive_sub:.2f} s)"
        row(f"precision_recall, synthetic DROW test, r={radius}", ours, naive_sub * scale, note)
    both = timeit(lambda: evaluate(*data), args.repeat)
    row("evaluate (both radii + AP/F1/EER), synthetic DROW test", both, None)
    res = evaluate(*data)
    print("  synthetic set scores:", {k: {m: round(v[m], 4) for m in ("ap", "peak_f1", "eer")}
                                      for k, v in res.to_dict().items()})

    # --- golden eval set
    with np.load(GOLDEN / "golden_eval.npz") as z:
        gd = (z["det_xy"], z["det_scores"], z["det_frames"], z["gt_xy"], z["gt_frames"])
        gold = {k: z[k] for k in z.files}
    for tag, radius in (("r03", 0.3), ("r05", 0.5)):
        c = precision_recall(*gd, radius=radius)
        assert np.array_equal(c.precisions, gold[f"{tag}_precisions"])
        ours = timeit(lambda: precision_recall(*gd, radius=radius), args.repeat * 4)
        naive = timeit(lambda: naive_precision_recall(*gd, radius=radius), args.repeat)
        row(f"precision_recall, golden eval set, r={radius}", ours, naive, "reference: 25-29 ms")
    row("ap_f1_eer, golden eval set", timeit(lambda: ap_f1_eer(c), 50), None, "reference: 0.18 ms")

    # --- post-processing on golden predictions
    with np.load(GOLDEN / "golden_io.npz") as z:
        scan, phi = z["scans"][9], z["phi"]
        preds = {"dr_spaam_w17": (z["dr_spaam_w17_batch_pred_cls"][:, 0], z["dr_spaam_w17_batch_pred_reg"]),
                 "oracle": (z["oracle_pred_cls"][:, 0], z["oracle_pred_reg"])}
        gmask = {p: (z[f"{p}_nms_instance_mask"], z[f"{p}_group_instance_mask"]) for p in preds}
    ref = {("nms", "dr_spaam_w17"): "1.18", ("voting", "dr_spaam_w17"): "2.65",
           ("nms", "oracle"): "1.35", ("voting", "oracle"): "3.06"}
    for p, (cls, reg) in preds.items():
        assert np.array_equal(distance_nms(scan, phi, cls, reg)[2], gmask[p][0])
        assert np.array_equal(naive_nms(scan, phi, cls, reg)[2], gmask[p][0])
        assert np.array_equal(drow_voting(scan, phi, cls, reg)[2], gmask[p][1])
        assert np.array_equal(naive_voting(scan, phi, cls, reg)[2], gmask[p][1])
        row(f"distance_nms, golden {p} preds", timeit(lambda: distance_nms(scan, phi, cls, reg), 50, 5),
            timeit(lambda: naive_nms(scan, phi, cls, reg), 50, 5), f"reference: {ref['nms', p]} ms")
        row(f"drow_voting, golden {p} preds", timeit(lambda: drow_voting(scan, phi, cls, reg), 50, 5),
            timeit(lambda: naive_voting(scan, phi, cls, reg), 20, 2), f"reference: {ref['voting', p]} ms")

    w = max(len(r[0]) for r in rows)
    print(f"\n{'item':<{w}}  {'ours':>10}  {'naive':>10}  {'speed-up':>8}  note")
    for item, ours, base, note in rows:
        b = f"{base * 1e3:8.2f}ms" if base is not None else f"{'-':>10}"
        s = f"{base / ours:7.1f}x" if base is not None else f"{'-':>8}"
        print(f"{item:<{w}}  {ours * 1e3:8.2f}ms  {b}  {s}  {note}")


if __name__ == "__main__":
    main()
