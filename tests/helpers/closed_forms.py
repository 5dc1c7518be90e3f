"""Closed-form ray intersections, written independently of crowdsim.sensor.raycast: the tests' reference.

Also, written as plainly as possible and independently of the code they check: beam end points in the world
frame (polar form, not a rotation matrix), and DR-SPAAM's band attention one cutout at a time."""
from __future__ import annotations

import math

import numpy as np


def ray_circle(o, d, c, r):
    """Distance along unit d from o to the circle (c, r); inf if missed or o inside."""
    f = np.asarray(c, float) - o
    along = f @ d
    perp2 = f @ f - along * along
    if f @ f <= r * r or along <= 0 or perp2 > r * r:
        return math.inf
    return along - math.sqrt(r * r - perp2)


def ray_segment(o, d, a, b):
    """Distance along unit d from o to the segment a-b (ends included); inf if missed or parallel."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    e = b - a
    den = d[0] * e[1] - d[1] * e[0]
    if den == 0:
        return math.inf
    w = a - o
    s = (w[0] * e[1] - w[1] * e[0]) / den
    u = (w[0] * d[1] - w[1] * d[0]) / den
    return s if (s >= 0 and 0 <= u <= 1) else math.inf


def beam_points_world(ranges, angles, pose) -> np.ndarray:
    """``(N, 2)`` world points of beams of ``ranges`` at laser-frame ``angles`` seen from the scanner pose
    ``(x, y, theta)``: the beam's world bearing is ``theta + angle``, so the point is
    ``(x + r cos(theta + angle), y + r sin(theta + angle))``."""
    x, y, theta = (float(v) for v in pose)
    return np.array([[x + r * math.cos(theta + a), y + r * math.sin(theta + a)]
                     for r, a in zip(np.asarray(ranges, float), np.asarray(angles, float))]).reshape(-1, 2)


def band_attention(emb_x, emb_t, memory, window_size: int, panoramic: bool):
    """DR-SPAAM's attention over a window of neighbours, one cutout at a time, in float64.

    Cutout ``n`` attends to the templates ``j = n + o`` for the offsets ``o = -h .. h``, ``h = window_size // 2``
    (an even window attends one more, as the published code does): those inside the scan, or, ``panoramic``,
    all of them wrapped around modulo ``N``, each column once (the first offset from the left that reaches it).
    Its weights are ``a_j = softmax_j(emb_x[n] . emb_t[j])`` and its output ``sum_j a_j memory[j]``.

    Args: ``emb_x``, ``emb_t`` ``(B, N, E)``; ``memory`` ``(B, N, C, L)``.
    Returns: ``(atten (B, N, C, L), band (B, N, 2 h + 1))``, ``band[b, n, o + h]`` the weight of offset ``o``
    (0 where it leaves the scan or repeats a column).
    """
    x, t, m = (np.asarray(a, dtype=np.float64) for a in (emb_x, emb_t, memory))
    B, N, _ = x.shape
    h = window_size // 2
    atten, band = np.zeros_like(m), np.zeros((B, N, 2 * h + 1))
    for b in range(B):
        for n in range(N):
            slots, cols = [], []
            for k, o in enumerate(range(-h, h + 1)):
                j = (n + o) % N if panoramic else n + o
                if 0 <= j < N and j not in cols:
                    slots.append(k)
                    cols.append(j)
            logits = t[b, cols] @ x[b, n]
            a = np.exp(logits - logits.max())
            a /= a.sum()
            band[b, n, slots] = a
            atten[b, n] = np.tensordot(a, m[b, cols], axes=1)
    return atten, band
