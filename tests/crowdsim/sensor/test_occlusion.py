"""crowdsim.sensor.occlusion: the leg entry ranges against pymunk's ray queries, the occluded share on scenes
whose answer is known by construction."""
import math

import numpy as np
import pymunk

from detector.data.labels import NO_OBJECT
from crowdsim.sensor.occlusion import leg_entry_ranges, occluded_share

ANGLES = np.deg2rad(np.linspace(-30.0, 30.0, 121))
NO_RETURN = 29.96


def _pymunk_entries(legs, radii, angles, reach=40.0):
    """The oracle: pymunk's segment query from the origin along each beam against each agent's two circles."""
    out = np.full((len(legs), len(angles)), np.inf)
    for p, (pair, rr) in enumerate(zip(legs, radii)):
        space = pymunk.Space()
        for c, r in zip(pair, rr):
            space.add(pymunk.Circle(space.static_body, float(r), tuple(map(float, c))))
        for n, a in enumerate(angles):
            end = (reach * math.cos(a), reach * math.sin(a))
            hit = space.segment_query_first((0.0, 0.0), end, 0.0, pymunk.ShapeFilter())
            if hit is not None:
                out[p, n] = hit.alpha * reach
    return out


def test_leg_entry_ranges_equal_pymunk_ray_queries():
    rng = np.random.default_rng(4)
    legs = rng.uniform([1.0, -2.0], [6.0, 2.0], size=(6, 2, 2))
    radii = rng.uniform(0.04, 0.12, size=(6, 2))
    ours, oracle = leg_entry_ranges(legs, radii, ANGLES), _pymunk_entries(legs, radii, ANGLES)
    assert np.array_equal(np.isinf(ours), np.isinf(oracle))
    assert np.isfinite(ours).sum() > 20                               # the scene has hits to compare
    np.testing.assert_allclose(ours[np.isfinite(ours)], oracle[np.isfinite(oracle)], atol=1e-9)


def test_a_leg_in_front_blocks_exactly_the_beams_it_covers():
    # agent 7 stands at 4 m straight ahead; agent 9's one leg at 2 m covers the beams near 0 deg
    legs = np.array([[[4.0, -0.1], [4.0, 0.1]], [[2.0, 0.0], [9.0, 9.0]]])
    radii = np.array([[0.06, 0.06], [0.05, 0.05]])
    ids = np.array([7, 9])
    entry = leg_entry_ranges(legs, radii, ANGLES)
    bo = np.full(ANGLES.size, NO_OBJECT)
    exact = np.full(ANGLES.size, NO_RETURN)                           # no echo anywhere: geometry alone decides
    share = occluded_share(ids, legs, radii, ANGLES, bo, exact, 29.95)
    would = np.isfinite(entry[0])
    blocked = would & np.isfinite(entry[1]) & (entry[1] < entry[0])
    assert blocked.sum() > 0 and blocked.sum() < would.sum()
    assert share[0] == blocked.sum() / would.sum()
    assert share[1] == 0.0                                            # nothing stands in front of agent 9


def test_a_nearer_echo_blocks_and_a_missing_echo_does_not():
    legs = np.array([[[3.0, -0.1], [3.0, 0.1]]])
    radii = np.array([[0.06, 0.06]])
    entry = leg_entry_ranges(legs, radii, ANGLES)[0]
    would = np.flatnonzero(np.isfinite(entry))
    bo = np.full(ANGLES.size, NO_OBJECT)
    exact = np.full(ANGLES.size, NO_RETURN)
    assert occluded_share([5], legs, radii, ANGLES, bo, exact, 29.95)[0] == 0.0    # dark legs: in sight
    exact[would[:3]] = 1.0                                           # a wall echo nearer on three beams
    bo[would[3]] = 5
    exact[would[3]] = entry[would[3]]                                # the leg's own echo
    assert occluded_share([5], legs, radii, ANGLES, bo, exact, 29.95)[0] == 3 / would.size
    assert math.isnan(occluded_share([5], legs, radii, ANGLES, bo, exact, 2.0)[0])   # beyond max_range: none would
