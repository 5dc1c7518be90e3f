"""Closed-form ray intersections, written independently of crowdsim.sensor.raycast: the tests' reference."""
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
