"""detector.eval.intervals: bootstrap intervals over recordings, checked against re-scoring each resample with
the full DROW protocol (detector.eval.evaluation.evaluate on the drawn recordings, duplicates as extra frames)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from detector.eval.evaluation import evaluate
from detector.eval.intervals import bootstrap_scores, paired_interval, percentile_interval, resample_counts


def recordings(seed: int, G: int = 5):
    """G recordings of a few frames each: persons, detections near some of them, false ones, don't-cares."""
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(G):
        frames = []
        for _ in range(rng.integers(2, 5)):
            gt = rng.uniform(-5, 5, (rng.integers(0, 6), 2))
            ign = rng.random(len(gt)) < 0.2
            hits = gt[rng.random(len(gt)) < 0.7]
            hits = hits + rng.normal(0, 0.2, hits.shape)            # some within 0.3 m, some within 0.5 m only
            false = rng.uniform(-5, 5, (rng.integers(0, 4), 2))
            dup = hits[: 1] + 0.05                                  # a duplicate detection
            det = np.concatenate([hits, false, dup])
            frames.append((det, rng.random(len(det)), gt, ign))
        recs.append(frames)
    return recs


def flatten(recs, order):
    """The frames of recordings ``order`` (with repeats) as evaluate's arrays, and each detection's recording."""
    dx, ds, df, gx, gf, gi, grp = [], [], [], [], [], [], []
    f = 0
    for g in order:
        for det, sc, gt, ign in recs[g]:
            dx.append(det); ds.append(sc); df.append(np.full(len(det), f)); grp.append(np.full(len(det), g))
            gx.append(gt); gf.append(np.full(len(gt), f)); gi.append(ign)
            f += 1
    cat = np.concatenate
    return (cat(dx).reshape(-1, 2), cat(ds), cat(df).astype(np.int64), cat(gx).reshape(-1, 2),
            cat(gf).astype(np.int64), cat(gi).astype(bool), cat(grp).astype(np.int64))


@pytest.mark.parametrize("seed", range(4))
def test_each_resample_scores_as_the_protocol_on_the_drawn_recordings(seed):
    recs = recordings(seed)
    G = len(recs)
    dx, ds, df, gx, gf, gi, grp = flatten(recs, range(G))
    full = evaluate(dx, ds, df, gx, gf, radii=(0.3, 0.5), gt_ignore=gi)
    counted = np.array([sum(len(gt) - ign.sum() for _, _, gt, ign in r) for r in recs])
    counts = resample_counts(G, 30, seed)
    for radius in (0.3, 0.5):
        boot = bootstrap_scores(full[radius].curve, grp, counted, counts)
        for b, w in enumerate(counts):
            order = np.repeat(np.arange(G), w)
            *arrays, ignore, _ = flatten(recs, order)
            sub = evaluate(*arrays, radii=(radius,), gt_ignore=ignore)[radius]
            want = (sub.ap, sub.peak_f1, sub.eer)
            for got, exp in zip(boot[b], want):
                assert (math.isnan(got) and math.isnan(exp)) or got == pytest.approx(exp, abs=1e-6), (b, radius)


def test_drawing_every_recording_once_gives_the_point_estimate_exactly():
    recs = recordings(7)
    G = len(recs)
    dx, ds, df, gx, gf, gi, grp = flatten(recs, range(G))
    res = evaluate(dx, ds, df, gx, gf, radii=(0.5,), gt_ignore=gi)[0.5]
    counted = np.array([sum(len(gt) - ign.sum() for _, _, gt, ign in r) for r in recs])
    b = bootstrap_scores(res.curve, grp, counted, np.ones((1, G), np.int64))[0]
    assert tuple(b) == (res.ap, res.peak_f1, res.eer)


def test_resamples_are_reproducible_and_intervals_percentiles():
    a, b, c = resample_counts(6, 200, 0), resample_counts(6, 200, 0), resample_counts(6, 200, 1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.shape == (200, 6) and np.all(a.sum(axis=1) == 6)
    s = np.arange(1001, dtype=float) / 1000
    iv = percentile_interval(0.5, s)
    assert iv.lo == pytest.approx(0.025) and iv.hi == pytest.approx(0.975) and not iv.spans_zero
    d = paired_interval(0.6, 0.5, s, s - 0.1)                    # a constant difference of 0.1
    assert d.estimate == pytest.approx(0.1) and d.lo == pytest.approx(0.1) and d.hi == pytest.approx(0.1)
    assert paired_interval(0.5, 0.5, s, s[::-1]).spans_zero     # unpaired noise: not resolved
    nan = percentile_interval(float("nan"), s)
    assert math.isnan(nan.lo) and nan.to_dict()["lo"] is None
    with pytest.raises(ValueError, match="recording"):
        resample_counts(0, 10, 0)
