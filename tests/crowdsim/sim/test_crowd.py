"""Social force model (against a per-pair reference), maps and path planning."""
import math

import numpy as np
import pytest

from crowdsim.sim.crowd import (Navigator, SocialForceParams, driving_accelerations, interaction_accelerations,
                            social_accelerations, target_velocities)
from crowdsim.sim.maps import Map, points_to_segments_distance, rectangle

P0 = SocialForceParams()
NOSEG = np.zeros((0, 2))
NOPIL = np.zeros((0, 3))


def V(b, p=P0):
    return p.v0 * math.exp(-b / p.sigma)


def b_of(r, v_other, p=P0):
    """Helbing-Molnar elliptical distance for relative position r = x_a - x_b, other's velocity v_b."""
    q = np.asarray(v_other) * p.step_time
    s = np.linalg.norm(q)
    a = np.linalg.norm(r)
    c = np.linalg.norm(np.asarray(r) - q)
    return 0.5 * math.sqrt(max((a + c) ** 2 - s ** 2, 1e-12))


def reference(p, pos, vel, target, speed, walking, excess, group, seg_a, seg_b, pillars, rpos=None, rvel=None,
              rexc=0.0):
    """A plain per-pedestrian, per-pair implementation with numerical gradients."""
    P = len(pos)
    out = np.zeros((P, 2))
    cos_half = math.cos(math.radians(p.fov_deg) / 2)
    h = 1e-6
    for i in range(P):
        to = target[i] - pos[i]
        d = np.linalg.norm(to)
        e = to / d
        vd = speed[i] if walking[i] else min(p.standing_speed, d / p.tau)
        f = (vd * e - vel[i]) / p.tau
        others = []
        if walking[i]:
            others += [(pos[j], vel[j], excess[i] + excess[j], 1.0) for j in range(P) if j != i]
        if rpos is not None:
            others.append((np.asarray(rpos), np.asarray(rvel), excess[i] + rexc, p.robot_weight))
        for k, (xo, vo, ex, scale) in enumerate(others):
            r = pos[i] - xo

            def pot(rr):
                n = np.linalg.norm(rr)
                return V(b_of(rr / n * max(n - ex, 0.05), vo, p), p)
            grad = np.array([(pot(r + [h, 0]) - pot(r - [h, 0])) / (2 * h),
                             (pot(r + [0, h]) - pot(r - [0, h])) / (2 * h)])
            in_view = e @ (-r) >= cos_half * np.linalg.norm(r)
            is_robot = rpos is not None and k == len(others) - 1
            w = 1.0 if in_view or (is_robot and not walking[i]) else p.outside_weight
            f += -grad * w * scale
        for a, b in zip(seg_a, seg_b):
            dd, near = points_to_segments_distance(pos[i:i + 1], a[None], b[None])
            n = (pos[i] - near[0, 0]) / dd[0, 0]
            f += p.u0 / p.r * math.exp(-max(dd[0, 0] - excess[i], 0) / p.r) * n
        for x, y, rad in pillars:
            r = pos[i] - [x, y]
            dd = np.linalg.norm(r)
            f += p.u0 / p.r * math.exp(-max(dd - rad - excess[i], 0) / p.r) * r / dd
        if group[i] >= 0 and walking[i]:
            mem = [j for j in range(P) if group[j] == group[i] and walking[j]]
            if len(mem) > 1:
                c = pos[mem].mean(axis=0)
                g = c - pos[i]
                dg = np.linalg.norm(g)
                f += p.group_strength * max(dg - p.group_radius, 0) * g / dg
        out[i] = f
    return out


def test_vectorised_social_force_equals_reference():
    rng = np.random.default_rng(0)
    P = 12
    pos = rng.uniform(0, 6, (P, 2))
    vel = rng.normal(0, 0.8, (P, 2))
    target = rng.uniform(0, 6, (P, 2))
    speed = rng.uniform(0.8, 1.6, P)
    walking = rng.random(P) < 0.75
    excess = np.where(rng.random(P) < 0.2, 0.2, 0.0)
    group = np.array([0, 0, 1, 1, 1, -1, -1, -1, -1, 2, -1, -1])
    m = Map.build(boundary=rectangle(-1, -1, 7, 7), segments=[[2, 2, 3, 4]], circles=[[4, 1, 0.3]])
    rpos, rvel = np.array([3.0, 3.0]), np.array([0.5, -0.2])
    got = social_accelerations(P0, pos, vel, target, speed, walking, excess, group, m.seg_a, m.seg_b, m.circles,
                               rpos, rvel, 0.05)
    want = reference(P0, pos, vel, target, speed, walking, excess, group, m.seg_a, m.seg_b, m.circles, rpos,
                     rvel, 0.05)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)


def test_driving_term_from_rest_is_v0_over_tau():
    pos = np.array([[0.0, 0.0]])
    acc, e = driving_accelerations(P0, pos, np.zeros((1, 2)), np.array([[3.0, 4.0]]), np.array([1.5]),
                                   np.array([True]))
    np.testing.assert_allclose(e, [[0.6, 0.8]], atol=1e-15)
    np.testing.assert_allclose(acc, [[0.6 * 1.5 / 0.5, 0.8 * 1.5 / 0.5]], atol=1e-14)


def test_field_of_view_halves_repulsion_from_behind():
    # a static other (circular potential) 1 m ahead vs 1 m behind
    args = dict(speed=np.array([1.0, 1.0]), walking=np.array([True, False]), size_excess=np.zeros(2),
                group=np.full(2, -1), seg_a=NOSEG, seg_b=NOSEG, pillars=NOPIL)
    e = np.array([[1.0, 0.0], [1.0, 0.0]])
    ahead = interaction_accelerations(P0, np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros((2, 2)), e,
                                      args["walking"], args["size_excess"], args["group"], NOSEG, NOSEG, NOPIL)
    behind = interaction_accelerations(P0, np.array([[0.0, 0.0], [-1.0, 0.0]]), np.zeros((2, 2)), e,
                                       args["walking"], args["size_excess"], args["group"], NOSEG, NOSEG, NOPIL)
    assert ahead[0, 0] < 0 and behind[0, 0] > 0
    assert behind[0, 0] == pytest.approx(-0.5 * ahead[0, 0], rel=1e-12)
    # circular potential: |f| = V0/sigma exp(-|r|/sigma)
    assert -ahead[0, 0] == pytest.approx(P0.v0 / P0.sigma * math.exp(-1.0 / P0.sigma), rel=1e-9)
    # the standing one (index 1) does not feel the walker
    np.testing.assert_array_equal(ahead[1], [0.0, 0.0])


def test_wall_force_magnitude_and_direction():
    seg_a, seg_b = np.array([[-5.0, 0.0]]), np.array([[5.0, 0.0]])
    pos = np.array([[1.0, 0.4], [6.0, 0.0]])   # above the wall; beyond its end (nearest point = end)
    f = interaction_accelerations(P0, pos, np.zeros((2, 2)), np.array([[1.0, 0], [1.0, 0]]), np.array([True] * 2),
                                  np.zeros(2), np.full(2, -1), seg_a, seg_b, NOPIL)
    # the two people also repel each other; remove that with a far-apart copy
    f0 = interaction_accelerations(P0, pos[:1], np.zeros((1, 2)), np.array([[1.0, 0]]), np.array([True]),
                                   np.zeros(1), np.full(1, -1), seg_a, seg_b, NOPIL)
    np.testing.assert_allclose(f0[0], [0.0, P0.u0 / P0.r * math.exp(-0.4 / P0.r)], atol=1e-12)
    f1 = interaction_accelerations(P0, pos[1:], np.zeros((1, 2)), np.array([[1.0, 0]]), np.array([True]),
                                   np.zeros(1), np.full(1, -1), seg_a, seg_b, NOPIL)
    np.testing.assert_allclose(f1[0], [P0.u0 / P0.r * math.exp(-1.0 / P0.r), 0.0], atol=1e-12)
    assert f.shape == (2, 2)


def test_standing_people_feel_walls_and_robot_not_people():
    pos = np.array([[0.0, 0.3], [0.5, 0.3]])
    walking = np.array([False, True])
    e = np.array([[1.0, 0.0], [1.0, 0.0]])
    seg = (np.array([[-5.0, 0.0]]), np.array([[5.0, 0.0]]))
    f = interaction_accelerations(P0, pos, np.zeros((2, 2)), e, walking, np.zeros(2), np.full(2, -1), *seg, NOPIL)
    wall = P0.u0 / P0.r * math.exp(-0.3 / P0.r)
    np.testing.assert_allclose(f[0], [0.0, wall], atol=1e-12)             # wall only
    assert f[1, 0] > 0                                                    # the walker is pushed by the stander
    fr = interaction_accelerations(P0, pos[:1], np.zeros((1, 2)), e[:1], walking[:1], np.zeros(1), np.full(1, -1),
                                   NOSEG, NOSEG, NOPIL, np.array([-1.0, 0.3]), np.zeros(2))
    assert fr[0, 0] == pytest.approx(P0.robot_weight * P0.v0 / P0.sigma * math.exp(-1.0 / P0.sigma), rel=1e-9)


def test_elliptical_potential_stronger_in_front_of_a_mover():
    """Someone 1 m in front of a walker feels more than someone 1 m behind (the ellipse stretches ahead)."""
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    vel = np.array([[1.3, 0.0], [0.0, 0.0], [0.0, 0.0]])
    walking = np.array([False, True, True])   # the mover does not react; the others do
    e = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])   # both facing the mover
    f = interaction_accelerations(P0, pos, vel, e, walking, np.zeros(3), np.full(3, -1), NOSEG, NOSEG, NOPIL)
    assert f[1, 0] > 0 and f[2, 0] < 0
    assert abs(f[1, 0]) > abs(f[2, 0])
    b_front = b_of(np.array([1.0, 0.0]), vel[0])
    b_back = b_of(np.array([-1.0, 0.0]), vel[0])
    assert b_front < b_back   # the walker's step shortens the effective distance ahead of it


def test_group_cohesion_pulls_toward_centroid():
    pos = np.array([[0.0, 0.0], [3.0, 0.0]])
    e = np.array([[0.0, 1.0], [0.0, 1.0]])
    f = interaction_accelerations(P0, pos, np.zeros((2, 2)), e, np.array([True, True]), np.zeros(2),
                                  np.array([0, 0]), NOSEG, NOSEG, NOPIL)
    g = interaction_accelerations(P0, pos, np.zeros((2, 2)), e, np.array([True, True]), np.zeros(2),
                                  np.array([-1, -1]), NOSEG, NOSEG, NOPIL)
    np.testing.assert_allclose(f - g, [[P0.group_strength * (1.5 - P0.group_radius), 0],
                                       [-P0.group_strength * (1.5 - P0.group_radius), 0]], atol=1e-12)


def test_speed_limit():
    v = target_velocities(P0, np.array([[1.0, 0.0], [0.0, 0.1]]), np.array([[100.0, 0.0], [0.0, 100.0]]),
                          np.array([1.0, 1.0]), np.array([True, False]), 0.02)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), [1.3, 1.3 * P0.standing_speed])


def test_params_validation():
    with pytest.raises(ValueError, match="social.sigma"):
        SocialForceParams(sigma=-1.0)
    with pytest.raises(ValueError, match="social.tau"):
        SocialForceParams(tau=float("nan"))


# --- maps ----------------------------------------------------------------------------------------------
def test_map_queries():
    m = Map.build(boundary=rectangle(0, 0, 10, 6), polygons=[rectangle(4, 2, 6, 4)], circles=[[2, 3, 0.5]],
                  segments=[[8, 0, 8, 4]])
    pts = np.array([[1, 1], [5, 3], [2, 3], [2, 3.7], [-1, 1], [9, 5]], dtype=float)
    np.testing.assert_array_equal(m.contains_point(pts), [True, False, False, True, False, True])
    d = m.distance_to_walls(pts)
    np.testing.assert_allclose(d[[0, 1, 2, 3]], [1.0, 1.0, -0.5, 0.2], atol=1e-12)
    assert m.contains_point(np.array([[1, 1]]), clearance=1.0)[0]
    assert not m.contains_point(np.array([[1, 1]]), clearance=1.0 + 1e-9)[0]
    los = m.line_of_sight(np.array([[1, 1], [7, 1], [1, 5]]), np.array([[3, 1], [9, 1], [9, 5]]))
    np.testing.assert_array_equal(los, [True, False, True])
    # edges of the polygon and boundary became walls: 1 + 4 + 4
    assert m.segments.shape == (9, 2, 2)
    assert m.bounds == (0.0, 0.0, 10.0, 6.0)


def test_navigator_finds_a_path_through_a_door():
    # two rooms split at x=0 by a wall with a 1.4 m door at y in [1.3, 2.7]
    m = Map.build(boundary=rectangle(-5, 0, 5, 6), segments=[[0, 0, 0, 1.3], [0, 2.7, 0, 6]])
    nav = Navigator(m)
    start, goal = np.array([-3.0, 5.0]), np.array([3.0, 5.0])
    assert not m.line_of_sight(start[None], goal[None])[0]
    path = nav.plan(start, goal)
    np.testing.assert_array_equal(path[-1], goal)
    pts = np.array([start] + path)
    assert np.all(m.line_of_sight(pts[:-1], pts[1:]))        # every leg of the path is free
    through = [p for p in path if abs(p[0]) < 1.0]
    assert through and all(1.3 < p[1] < 2.7 for p in through)
    assert len(path) <= 4                                      # string-pulled, not a staircase of cells
