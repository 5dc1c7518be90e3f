"""The raycaster's reduction and the echo model's spot resolution, against plain-Python references
(exact equality: these internals were rewritten for speed and must give the same bits)."""
from __future__ import annotations

import numpy as np
import pytest

from crowdsim.sensor.raycast import _reduce


def _reference_reduce(n_rays, ok, dist, ray, prim, max_range):
    t = [np.inf] * n_rays
    h = [-1] * n_rays
    for o, s, r, p in zip(ok, dist, ray, prim):       # positions in order: the first of equal distances wins
        if o and s < t[r]:
            t[r], h[r] = s, p
    for r in range(n_rays):
        if t[r] > max_range:
            t[r], h[r] = np.inf, -1
    return np.array(t), np.array(h, dtype=np.int64)


@pytest.mark.parametrize("seed", range(6))
def test_reduce_matches_a_loop_with_ties_misses_and_range(seed):
    rng = np.random.default_rng(seed)
    n_rays, n = 50, 300
    ray = rng.integers(0, n_rays - 5, n)                # the last rays have no candidates at all
    prim = np.sort(rng.integers(0, 25, n))             # primitive-major, as the raycaster orders pairs
    dist = rng.choice(np.array([0.0, 0.5, 1.0, 2.0, 3.0, 9.5, 10.5, np.nan]), n)   # many exact ties
    ok = (rng.random(n) < 0.6) & ~np.isnan(dist)
    t_ref, h_ref = _reference_reduce(n_rays, ok, dist, ray, prim, 10.0)
    t = np.full(n_rays, np.inf)
    h = np.full(n_rays, -1, dtype=np.int64)
    _reduce(t, h, ok, dist.copy(), ray, prim, 10.0)
    assert t.tobytes() == t_ref.tobytes() and np.array_equal(h, h_ref)
    assert (h == -1).sum() >= 1 and (h >= 0).sum() >= 10          # both outcomes occur


def _reference_echoes(t, hit, power, separation, threshold):
    """The echo rule of crowdsim.sensor.echoes, spot by spot in plain Python: (range, label) per spot."""
    n, K = t.shape
    rng, label = np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
    for j in range(n):
        rays = sorted(range(K), key=lambda k: t[j, k])              # stable: equal ranges keep ray order
        rays = [k for k in rays if hit[j, k] >= 0]
        echoes, cur = [], []
        for k in rays:                                              # runs within `separation` of each other
            if cur and t[j, k] - t[j, cur[-1]] > separation:
                echoes.append(cur)
                cur = []
            cur.append(k)
        if cur:
            echoes.append(cur)
        for e in echoes:
            # summed as numpy's reduceat sums a short run: the first, plus the sum of the rest in order
            p, m = power[j, e[0]], power[j, e[0]] * t[j, e[0]]
            rest_p, rest_m = 0.0, 0.0
            for k in e[1:]:
                rest_p += power[j, k]
                rest_m += power[j, k] * t[j, k]
            if len(e) > 1:
                p, m = p + rest_p, m + rest_m
            if p > 0 and p >= threshold[j]:
                rng[j] = m / p
                top = max(power[j, k] for k in e)
                label[j] = hit[j, next(k for k in e if power[j, k] == top)]   # the nearest of the strongest
                break
    return rng, label


@pytest.mark.parametrize("K", [3, 5, 7])
@pytest.mark.parametrize("misses", [False, True])
def test_resolve_spots_matches_the_rule_spot_by_spot(K, misses):
    from crowdsim.sensor.echoes import ANY_LIGHT, resolve_spots
    rng = np.random.default_rng(K + 100 * misses)
    n = 400
    # few primitives, ranges on a coarse grid (ties, gaps just above and below the separation)
    hit = rng.integers(0, 4, (n, K))
    if misses:
        hit[rng.random((n, K)) < 0.25] = -1
    t = np.where(hit >= 0, 2.0 + rng.integers(0, 12, (n, K)) * 0.1, np.inf)
    power = np.where(hit >= 0, rng.choice([0.5, 1.0, 2.0], (n, K)) / t ** 2, 0.0)
    threshold = rng.choice([ANY_LIGHT, 0.05, 0.2, 0.6], n)
    got_r, got_l, det = resolve_spots(t, hit, power, 0.3, threshold)
    want_r, want_l = _reference_echoes(t, hit, power, 0.3, threshold)
    assert got_r.tobytes() == want_r.tobytes()
    np.testing.assert_array_equal(got_l, want_l)
    np.testing.assert_array_equal(det, np.isfinite(want_r))
    assert 20 < det.sum() < n                                       # both outcomes occur
    between = det & ~np.isin(got_r, t)       # ranges between two rays' ranges
    assert between.sum() >= 5
