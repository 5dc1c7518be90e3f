"""The raycaster's reduction and the scanner's mixed-pixel rule, against plain-Python references
(exact equality: these internals were rewritten for speed and must give the same bits)."""
from __future__ import annotations

import numpy as np
import pytest

from crowdsim.raycast import _reduce
from crowdsim.scanner import _mix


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


def _reference_mixed(tk, hk, centre, threshold):
    """Which beams are mixed pixels under the rule of crowdsim.scanner.measure, beam by beam (tk, hk: (K, N))."""
    K, N = tk.shape
    mixed = np.zeros(N, dtype=bool)
    for j in range(N):
        hc = hk[centre, j]
        if hc < 0 or not any(hk[k, j] >= 0 and hk[k, j] != hc for k in range(K)):
            continue
        hits = [(hk[k, j], tk[k, j]) for k in range(K) if hk[k, j] >= 0]    # misses skipped
        mixed[j] = any(a[0] != b[0] and abs(a[1] - b[1]) > threshold for a, b in zip(hits, hits[1:]))
    return mixed


@pytest.mark.parametrize("K", [3, 5, 7, 63])
@pytest.mark.parametrize("misses", [False, True])
def test_mix_matches_the_rule_beam_by_beam(K, misses):
    rng = np.random.default_rng(K + 100 * misses)
    N = 400
    # few primitives, depths on a coarse grid (ties, gaps just above and below the threshold)
    hk = rng.integers(0, 4, (K, N))
    hk[:, : N // 4] = hk[K // 2, : N // 4]                        # a quarter of the spots on one surface
    if misses:
        hk[rng.random((K, N)) < 0.25] = -1
    tk = np.where(hk >= 0, 2.0 + rng.integers(0, 8, (K, N)) * 0.025, np.inf)
    hk = np.ascontiguousarray(hk)
    tk = np.ascontiguousarray(tk)
    c = K // 2
    r0 = tk[c].copy()
    r = r0.copy()
    _mix(r, tk.T, hk.T, c, 0.05)                                 # (N, K) views of (K, N) arrays
    mixed = _reference_mixed(tk, hk, c, 0.05)
    assert mixed.sum() >= 5
    assert r[~mixed].tobytes() == r0[~mixed].tobytes()            # everything else untouched
    # the mixed range is the mean depth of the sub-rays that hit, summed as numpy sums the rows
    fin = hk[:, mixed] >= 0
    mean = np.where(fin, tk[:, mixed], 0.0).sum(axis=0) / fin.sum(axis=0)
    assert r[mixed].tobytes() == mean.tobytes()
    if K <= 8:                                                    # (there numpy adds the rows in order)
        seq = [sum((tk[k, j] if hk[k, j] >= 0 else 0.0 for k in range(1, K)), tk[0, j] if hk[0, j] >= 0 else 0.0)
               / np.count_nonzero(hk[:, j] >= 0) for j in np.flatnonzero(mixed)]
        assert r[mixed].tolist() == seq
