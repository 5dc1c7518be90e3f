"""crowdsim.sensor.raycast: closed-form scenes, pymunk's segment_query_first as the oracle, broad phase vs brute force."""
from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest
from closed_forms import ray_circle, ray_segment

from crowdsim.sensor.raycast import cast_rays, cast_spots, polygon_edges

WALL_CAT, LEG_CAT, LASER_CAT = 0x1, 0x2, 0x10      # the STACK.md filter design
MAX_RANGE = 29.95
E2 = np.zeros((0, 2))
E1 = np.zeros(0)


def unit(angles):
    angles = np.asarray(angles, dtype=np.float64)
    return np.stack([np.cos(angles), np.sin(angles)], axis=-1)


def fan(n, lo, hi, origin=(0.0, 0.0)):
    ang = np.linspace(lo, hi, n)
    return np.tile(np.asarray(origin, float), (n, 1)), unit(ang), np.zeros(n), ang


def test_wall_and_circle_closed_form():
    # wall x = 5 from y = -10 to 10, circle centre (3, 0.4) radius 0.5, rays from the origin
    o, d, dt, ang = fan(451, -1.2, 1.2)
    seg_a, seg_b = np.array([[5.0, -10.0]]), np.array([[5.0, 10.0]])
    c, r = np.array([[3.0, 0.4]]), np.array([0.5])
    t, hit = cast_rays(o, d, dt, seg_a, seg_b, c, np.zeros((1, 2)), r, MAX_RANGE)
    # by hand: wall at 5 / cos(phi); circle at along - sqrt(r^2 - perp^2) with along = c.d, perp = c x d
    along = 3.0 * np.cos(ang) + 0.4 * np.sin(ang)
    perp = 0.4 * np.cos(ang) - 3.0 * np.sin(ang)
    t_circle = np.where(np.abs(perp) <= 0.5, along - np.sqrt(np.maximum(0.25 - perp**2, 0)), np.inf)
    t_wall = np.where(np.abs(5.0 * np.tan(ang)) <= 10.0, 5.0 / np.cos(ang), np.inf)
    expected = np.minimum(t_circle, t_wall)
    assert np.isfinite(t_circle).sum() > 20 and np.isfinite(t_wall).sum() > 300
    np.testing.assert_allclose(t, expected, rtol=0, atol=1e-9)
    exp_hit = np.where(t_circle < t_wall, 1, np.where(np.isfinite(t_wall), 0, -1))
    np.testing.assert_array_equal(hit, exp_hit)
    assert t.dtype == np.float64 and hit.dtype == np.int64


def test_misses_behind_parallel_and_range():
    dt = np.zeros(5)
    d = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    o = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [-25.0, 0.0], [0.0, 0.0]])
    # walls: x = -3 (behind ray 0), x = 0.5 from y = 1 to 5 (parallel to ray 2), x = 10 (35 m from ray 3),
    # x = 0 from y = 1 to 5 (colinear with ray 4: a ray along a wall's line misses it)
    seg_a = np.array([[-3.0, -1.0], [0.5, 1.0], [10.0, -1.0], [0.0, 1.0]])
    seg_b = np.array([[-3.0, 1.0], [0.5, 5.0], [10.0, 1.0], [0.0, 5.0]])
    t, hit = cast_rays(o, d, dt, seg_a, seg_b, E2, E2, E1, MAX_RANGE)
    np.testing.assert_allclose(t, [10.0, 3.0, np.inf, 22.0, np.inf], atol=1e-12)
    np.testing.assert_array_equal(hit, [2, 0, -1, 0, -1])
    t, hit = cast_rays(o[3:], d[3:], dt[3:], seg_a[2:], seg_b[2:], E2, E2, E1, MAX_RANGE)
    assert t[0] == np.inf and hit[0] == -1


def test_origin_inside_circle_is_ignored():
    # a circle around the origin (the laser inside a leg) is invisible; the wall behind it is seen
    o, d, dt, ang = fan(91, -0.5, 0.5)
    t, hit = cast_rays(o, d, dt, np.array([[4.0, -5.0]]), np.array([[4.0, 5.0]]),
                       np.array([[0.1, 0.0], [2.0, 0.0]]), np.zeros((2, 2)), np.array([0.3, 0.2]), MAX_RANGE)
    behind = np.abs(2.0 * np.sin(ang)) > 0.2
    np.testing.assert_allclose(t[behind], 4.0 / np.cos(ang[behind]), atol=1e-12)
    assert np.all(hit[behind] == 0) and np.all(hit[~behind] == 2)
    assert not np.any(hit == 1)


def test_moving_circle_is_hit_where_it_is_at_the_ray_time():
    # one circle moving +y at 2 m/s; ray j sees it at centre + v dt_j
    n = 201
    ang = np.zeros(n)
    o, d = np.zeros((n, 2)), unit(ang)
    dt = np.linspace(-0.2, 0.2, n)
    t, hit = cast_rays(o, d, dt, E2, E2, np.array([[5.0, 0.0]]), np.array([[0.0, 2.0]]), np.array([0.3]), MAX_RANGE)
    y = 2.0 * dt
    expected = np.where(np.abs(y) <= 0.3, 5.0 - np.sqrt(np.maximum(0.09 - y**2, 0)), np.inf)
    np.testing.assert_allclose(t, expected, atol=1e-12)
    assert np.all((hit == 0) == np.isfinite(expected))


def test_polygon_edges_and_box_from_inside_and_outside():
    a, b = polygon_edges(np.array([[1.0, -1.0], [3.0, -1.0], [3.0, 1.0], [1.0, 1.0]]))
    np.testing.assert_array_equal(b[-1], a[0])
    o, d, dt, ang = fan(61, -0.4, 0.4)
    t, hit = cast_rays(o, d, dt, a, b, E2, E2, E1, MAX_RANGE)
    np.testing.assert_allclose(t, 1.0 / np.cos(ang), atol=1e-12)          # the near face x = 1
    assert np.all(hit == 3)
    o2 = np.tile([2.0, 0.0], (61, 1))                                      # from inside the box
    t2, _ = cast_rays(o2, d, dt, a, b, E2, E2, E1, MAX_RANGE)
    np.testing.assert_allclose(t2, 1.0 / np.cos(ang), atol=1e-12)         # the face x = 3
    with pytest.raises(ValueError, match="vertices"):
        polygon_edges(np.zeros((1, 2)))


# --- pymunk oracle --------------------------------------------------------------------------------
def random_scene(seed, n_legs=100, n_walls=30):
    rng = np.random.default_rng(seed)
    W, H = 20.0, 12.0
    a, b = polygon_edges(np.array([[0, 0], [W, 0], [W, H], [0, H]], float))
    p = rng.uniform([1, 1], [W - 1, H - 1], (n_walls - 4, 2))
    q = p + rng.uniform(0.3, 3.0, (n_walls - 4, 1)) * unit(rng.uniform(0, 2 * np.pi, n_walls - 4))
    seg_a, seg_b = np.vstack([a, p]), np.vstack([b, q])
    centers = rng.uniform([0.3, 0.3], [W - 0.3, H - 0.3], (n_legs, 2))
    radii = rng.uniform(0.05, 0.08, n_legs)
    vel = rng.normal(0.0, 1.5, (n_legs, 2))
    while True:
        origin = np.array([W / 2, H / 2]) + rng.uniform(-3, 3, 2)
        if np.all(np.hypot(*(centers - origin).T) > radii + 0.2):
            break
    return seg_a, seg_b, centers, vel, radii, origin, rng


class Oracle:
    def __init__(self, seg_a, seg_b, centers, radii, kinematic=False):
        self.space = space = pymunk.Space()
        wall_f = pymunk.ShapeFilter(categories=WALL_CAT)
        leg_f = pymunk.ShapeFilter(categories=LEG_CAT, mask=LASER_CAT)
        self.laser = pymunk.ShapeFilter(categories=LASER_CAT, mask=WALL_CAT | LEG_CAT)
        shapes, self.bodies = [], []
        for a, b in zip(seg_a.tolist(), seg_b.tolist()):
            s = pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0)
            s.filter = wall_f
            shapes.append(s)
        for c, r in zip(centers.tolist(), radii.tolist()):
            if kinematic:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = tuple(c)
                space.add(body)
                self.bodies.append(body)
                s = pymunk.Circle(body, r)
            else:
                s = pymunk.Circle(space.static_body, r, tuple(c))
            s.filter = leg_f
            shapes.append(s)
        space.add(*shapes)
        self.index = {s: i for i, s in enumerate(shapes)}

    def query(self, o, d):
        end = (o[0] + d[0] * MAX_RANGE, o[1] + d[1] * MAX_RANGE)
        info = self.space.segment_query_first((float(o[0]), float(o[1])), end, 0.0, self.laser)
        if info is None:
            return math.inf, -1
        return info.alpha * MAX_RANGE, self.index[info.shape]

    def scan(self, origins, dirs):
        res = [self.query(o, d) for o, d in zip(origins.tolist(), dirs.tolist())]
        return np.array([r[0] for r in res]), np.array([r[1] for r in res], dtype=np.int64)

    def move(self, centers):
        for body, c in zip(self.bodies, centers.tolist()):
            body.position = tuple(c)
            self.space.reindex_shapes_for_body(body)


def test_oracle_sees_only_walls_and_legs():
    o = Oracle(np.array([[5.0, -1.0]]), np.array([[5.0, 1.0]]), np.array([[3.0, 0.0]]), np.array([0.1]))
    torso = pymunk.Circle(o.space.static_body, 0.3, (2.0, 0.0))
    torso.filter = pymunk.ShapeFilter(categories=0x4, mask=WALL_CAT | 0x4)
    o.space.add(torso)
    assert o.query((0.0, 0.0), (1.0, 0.0)) == pytest.approx((2.9, 1))


@pytest.mark.parametrize("seed", range(20))
def test_matches_pymunk_on_random_scenes(seed):
    seg_a, seg_b, centers, _, radii, origin, rng = random_scene(seed)
    theta = rng.uniform(-np.pi, np.pi)
    # a DROW-like sweep (its wrap-around at +-pi depends on theta) plus a full 360 deg fan
    ang = np.concatenate([theta + (np.arange(450) - 224.5) * math.radians(0.5),
                          np.linspace(-np.pi, np.pi, 360, endpoint=False)])
    n = ang.shape[0]
    origins, dirs = np.tile(origin, (n, 1)), unit(ang)
    t, hit = cast_rays(origins, dirs, np.zeros(n), seg_a, seg_b, centers, np.zeros_like(centers), radii, MAX_RANGE)
    t_ref, hit_ref = Oracle(seg_a, seg_b, centers, radii).scan(origins, dirs)
    np.testing.assert_array_equal(hit, hit_ref)
    assert np.array_equal(np.isfinite(t), np.isfinite(t_ref))
    m = np.isfinite(t)
    np.testing.assert_allclose(t[m], t_ref[m], rtol=0, atol=1e-9)
    assert (hit >= seg_a.shape[0]).sum() > 20           # the scene really has legs in view


@pytest.mark.parametrize("seed", range(3))
def test_time_skew_matches_per_beam_pymunk(seed):
    """Skew on: beam j sees the legs where they are at dt_j and leaves from where the scanner is then."""
    seg_a, seg_b, centers, vel, radii, origin, rng = random_scene(100 + seed, n_legs=40)
    n = 450
    dt = (np.arange(n) - (n - 1) / 2) * (0.040 * math.radians(0.5) / (2 * math.pi))
    twist = np.array([1.2, -0.7, 0.8])
    theta = rng.uniform(-np.pi, np.pi)
    origins = origin + twist[:2] * dt[:, None]
    ang = theta + twist[2] * dt + (np.arange(n) - 224.5) * math.radians(0.5)
    dirs = unit(ang)
    t, hit = cast_rays(origins, dirs, dt, seg_a, seg_b, centers, vel, radii, MAX_RANGE)
    oracle = Oracle(seg_a, seg_b, centers, radii, kinematic=True)
    t_ref, hit_ref = np.empty(n), np.empty(n, dtype=np.int64)
    for j in range(n):
        oracle.move(centers + vel * dt[j])
        t_ref[j], hit_ref[j] = oracle.query(origins[j], dirs[j])
    np.testing.assert_array_equal(hit, hit_ref)
    m = np.isfinite(t)
    assert np.array_equal(m, np.isfinite(t_ref))
    np.testing.assert_allclose(t[m], t_ref[m], rtol=0, atol=1e-9)
    # and the skew matters: a static world gives other hits on some beams
    t_static, _ = cast_rays(origins, dirs, np.zeros(n), seg_a, seg_b, centers, vel, radii, MAX_RANGE)
    assert np.sum(np.abs(np.where(m, t - t_static, 0)) > 1e-3) > 0


# --- broad phase ----------------------------------------------------------------------------------
def _same(a, b):
    (t1, h1), (t2, h2) = a, b
    np.testing.assert_array_equal(h1, h2)
    assert np.array_equal(np.isfinite(t1), np.isfinite(t2))
    m = np.isfinite(t1)
    # numpy's SIMD loops may round the same product differently by position: equal to a few ulps
    np.testing.assert_allclose(t1[m], t2[m], rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_broad_phase_equals_brute_force(seed):
    """Odd cases for the angular broad phase: shuffled rays, scattered origins, a panoramic fan, circles
    and segments touching the reference origin, segments passing behind it, fast circles."""
    seg_a, seg_b, centers, vel, radii, origin, rng = random_scene(200 + seed, n_legs=60)
    n = 720
    ang = rng.uniform(-4 * np.pi, 4 * np.pi, n) if seed % 2 else np.linspace(-np.pi, np.pi, n)
    spread = [0.0, 0.05, 0.5, 3.0][seed % 4]
    origins = origin + rng.uniform(-spread, spread, (n, 2))
    dt = rng.uniform(-0.02, 0.02, n)
    # primitives near the origin: a circle around it, a wall through it, one just beside it
    centers = np.vstack([centers, origin + [0.05, 0.0], origin + [0.4, 0.3]])
    radii = np.concatenate([radii, [0.3, 0.1]])
    vel = np.vstack([vel * 3, [[4.0, 0.0], [0.0, -6.0]]])
    seg_a = np.vstack([seg_a, origin + [-1.0, -0.01], origin + [-2.0, 0.2]])
    seg_b = np.vstack([seg_b, origin + [1.0, 0.02], origin + [2.0, 0.2]])
    args = (origins, unit(ang), dt, seg_a, seg_b, centers, vel, radii, MAX_RANGE)
    fast = cast_rays(*args)
    _same(fast, cast_rays(*args, broad_phase=False))
    _same(fast, cast_rays(*args, ray_angles=ang))
    assert np.isfinite(fast[0]).sum() > n // 2


def test_cast_spots_equals_cast_rays_on_the_sub_rays():
    seg_a, seg_b, centers, vel, radii, origin, rng = random_scene(7, n_legs=80)
    N, off = 450, np.array([-0.0048, -0.0024, 0.0, 0.0024, 0.0048])
    dt = np.linspace(-0.0125, 0.0125, N)
    origins = origin + np.array([0.8, 0.3]) * dt[:, None]
    ang = 0.3 + (np.arange(N) - 224.5) * math.radians(0.5)
    d = np.exp(1j * ang)
    t, hit = cast_spots(origins, d.view(float).reshape(N, 2), dt, seg_a, seg_b, centers, vel, radii, MAX_RANGE,
                        offsets=off)
    assert t.shape == (N, 5) and hit.shape == (N, 5)
    sub = (d[:, None] * np.exp(1j * off)).ravel()                  # how cast_spots defines the sub-rays
    t_r, h_r = cast_rays(np.repeat(origins, 5, 0), sub.view(float).reshape(-1, 2), np.repeat(dt, 5),
                         seg_a, seg_b, centers, vel, radii, MAX_RANGE)
    _same((t.ravel(), hit.ravel()), (t_r, h_r))
    # the centre sub-ray (offset exactly 0) is the beam itself
    t_c, h_c = cast_rays(origins, d.view(float).reshape(N, 2), dt, seg_a, seg_b, centers, vel, radii, MAX_RANGE)
    np.testing.assert_array_equal(t[:, 2], t_c)
    np.testing.assert_array_equal(hit[:, 2], h_c)


def test_empty_inputs_and_validation():
    o, d, dt, _ = fan(5, -0.1, 0.1)
    t, hit = cast_rays(o, d, dt, E2, E2, E2, E2, E1, MAX_RANGE)
    assert np.all(np.isinf(t)) and np.all(hit == -1)
    t, hit = cast_rays(E2, E2, E1, np.array([[1.0, 0.0]]), np.array([[1.0, 1.0]]), E2, E2, E1, MAX_RANGE)
    assert t.shape == (0,) and hit.shape == (0,)
    with pytest.raises(ValueError, match="directions"):
        cast_rays(o, d[:3], dt, E2, E2, E2, E2, E1, MAX_RANGE)
    with pytest.raises(ValueError, match="seg_b"):
        cast_rays(o, d, dt, np.zeros((2, 2)), np.zeros((3, 2)), E2, E2, E1, MAX_RANGE)
    with pytest.raises(ValueError, match="circ_radius"):
        cast_rays(o, d, dt, E2, E2, np.zeros((2, 2)), np.zeros((2, 2)), np.ones(3), MAX_RANGE)
    with pytest.raises(ValueError, match="max_range"):
        cast_rays(o, d, dt, E2, E2, E2, E2, E1, -1.0)
    with pytest.raises(ValueError, match="offsets"):
        cast_spots(o, d, dt, E2, E2, E2, E2, E1, MAX_RANGE, offsets=np.array([2.0]))


def test_exact_ties_go_to_the_lowest_index():
    # a ray through the shared corner of two walls, and two identical circles
    o, d, dt, _ = fan(1, 0.0, 0.0)
    seg_a, seg_b = np.array([[1.0, 0.0], [1.0, -1.0]]), np.array([[1.0, 1.0], [1.0, 0.0]])
    t, hit = cast_rays(o, d, dt, seg_a, seg_b, E2, E2, E1, MAX_RANGE)
    assert t[0] == 1.0 and hit[0] == 0
    c = np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0]])
    t, hit = cast_rays(o, d, dt, seg_a, seg_b, c, np.zeros((3, 2)), np.array([0.2, 0.1, 0.1]), MAX_RANGE)
    assert t[0] == pytest.approx(0.3) and hit[0] == 2
    t, hit = cast_rays(o, d, dt, seg_a, seg_b, c[1:], np.zeros((2, 2)), np.array([0.1, 0.1]), MAX_RANGE)
    assert t[0] == pytest.approx(0.4) and hit[0] == 2
