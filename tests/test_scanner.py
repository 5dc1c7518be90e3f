"""crowdsim.scanner.measure: the simulated SICK S300 (geometry, time skew, labels and the sensor model)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from closed_forms import ray_circle, ray_segment

from crowdsim.ground_truth import NO_OBJECT, Part
from crowdsim.raycast import polygon_edges
from crowdsim.scanner import PRESETS, Scan, ScannerSpec, SweepGeometry, measure, sweep_offsets, sweep_rays

DROW = ScannerSpec()
IDEAL = DROW.ideal()


def nearest(o, d, g: SweepGeometry, dt, max_range):
    """(distance, primitive index) of the nearest hit by brute force: walls first, then circles at o's time."""
    best, idx = math.inf, -1
    for k, (a, b) in enumerate(zip(g.seg_a, g.seg_b)):
        s = ray_segment(o, d, a, b)
        if s < best:
            best, idx = s, k
    for k, (c, v, r) in enumerate(zip(g.circ_center, g.circ_velocity, g.circ_radius)):
        s = ray_circle(o, d, c + v * dt, r)
        if s < best:
            best, idx = s, g.seg_a.shape[0] + k
    return (best, idx) if best <= max_range else (math.inf, -1)


def beam_rays(spec, g):
    """Per beam, by hand: origin and direction at the beam's time (pose + twist dt)."""
    dt = spec.beam_time_offsets()
    x, y, th = g.scanner_pose
    vx, vy, om = g.scanner_twist
    ang = th + om * dt + spec.beam_angles()
    return np.stack([x + vx * dt, y + vy * dt], 1), ang, dt


def subray_offsets(spec):
    K = spec.mixed_pixel_subrays
    return ((np.arange(K) + 0.5) / K - 0.5) * spec.beam_divergence


def room(size=10.0, center=(0.0, 0.0)):
    h = size / 2
    return polygon_edges(np.array(center) + np.array([[-h, -h], [h, -h], [h, h], [-h, h]]))


# --- geometry ---------------------------------------------------------------------------------------
def test_wall_and_leg_closed_form_ideal():
    # scanner at (1, 2) facing 30 deg; a wall across its view and a leg; no skew, no imperfections
    pose = np.array([1.0, 2.0, math.radians(30)])
    a, b = np.array([[8.0, -10.0]]), np.array([[-2.0, 14.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[2.5, 2.6]], circ_radius=[0.06], circ_object=[4],
                            circ_part=[int(Part.LEFT_LEG)], scanner_pose=pose)
    spec = IDEAL.replace(time_skew=False)
    scan = measure(spec, g, 1.5, None)
    assert scan.time == 1.5 and scan.ranges.shape == (450,)
    ang = pose[2] + spec.beam_angles()
    expected = []
    for phi in ang:
        d = np.array([math.cos(phi), math.sin(phi)])
        s = min(ray_segment(pose[:2], d, a[0], b[0]), ray_circle(pose[:2], d, [2.5, 2.6], 0.06))
        expected.append(s if s <= spec.max_range else spec.no_return)
    expected = np.array(expected)
    np.testing.assert_allclose(scan.exact_ranges, expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(scan.ranges, scan.exact_ranges)
    on_leg = scan.beam_part == Part.LEFT_LEG
    assert on_leg.sum() >= 3 and np.all(scan.beam_object[on_leg] == 4)
    assert np.all(scan.beam_object[~on_leg] == NO_OBJECT)
    assert np.all((scan.beam_part == Part.WALL) | on_leg | (scan.beam_part == Part.NOTHING))
    assert np.all(scan.ranges[scan.beam_part == Part.NOTHING] == spec.no_return)


def test_skew_moving_scanner_and_legs_closed_form():
    """Beam i leaves from pose + twist dt_i and sees each leg at centre + velocity dt_i."""
    walls = room(12.0)
    legs = np.array([[2.0, 0.3], [2.1, -0.5], [-1.0, 2.0], [0.5, -3.0], [3.5, 3.5]])
    vel = np.array([[0.0, 3.0], [-2.5, 0.0], [1.5, 1.5], [3.0, 0.0], [-1.0, -2.0]])
    g = SweepGeometry.build(seg_a=walls[0], seg_b=walls[1], circ_center=legs, circ_velocity=vel,
                            circ_radius=np.full(5, 0.06), circ_object=[0, 0, 1, 2, 3],
                            circ_part=[2, 3, 2, 3, 2], scanner_pose=[0.2, -0.1, 0.4], scanner_twist=[1.1, -0.6, 1.5])
    scan = measure(IDEAL, g, 0.0, None)
    origins, ang, dt = beam_rays(IDEAL, g)
    assert dt[0] < 0 < dt[-1]                       # beam 0 (rightmost) is measured first
    S = g.num_segments
    hits = 0
    for i in range(450):
        d = np.array([math.cos(ang[i]), math.sin(ang[i])])
        s, k = nearest(origins[i], d, g, dt[i], IDEAL.max_range)
        assert scan.exact_ranges[i] == pytest.approx(s, abs=1e-9)
        if k >= S:
            hits += 1
            assert scan.beam_object[i] == g.circ_object[k - S] and scan.beam_part[i] == g.circ_part[k - S]
        else:
            assert scan.beam_object[i] == NO_OBJECT and scan.beam_part[i] == Part.WALL
    assert hits >= 10
    np.testing.assert_array_equal(scan.ranges, scan.exact_ranges)
    # without skew the same world gives other ranges on the legs (they moved up to 3.75 cm in 12.5 ms)
    still = measure(IDEAL.replace(time_skew=False), g, 0.0, None)
    assert np.max(np.abs(still.exact_ranges - scan.exact_ranges)) > 0.01


def test_skew_convention_scanner_driving_at_a_wall():
    # driving +x at 2 m/s toward the wall x = 5: beam i is measured at dt_i from x = 2 dt_i
    a, b = np.array([[5.0, -50.0]]), np.array([[5.0, 50.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, scanner_twist=[2.0, 0.0, 0.0])
    scan = measure(IDEAL, g, 0.0, None)
    phi, dt = IDEAL.beam_angles(), IDEAL.beam_time_offsets()
    front = np.abs(phi) < 1.2
    np.testing.assert_allclose(scan.exact_ranges[front], ((5.0 - 2.0 * dt) / np.cos(phi))[front], atol=1e-12)
    i = int(np.argmax(front))                                   # symmetric beams differ by the motion
    assert scan.exact_ranges[i] - scan.exact_ranges[-1 - i] > 0.04


def test_no_return_min_and_max_range():
    empty = SweepGeometry.build()
    for spec in (DROW, IDEAL):
        s = measure(spec, empty, 0.0, np.random.default_rng(0))
        assert np.all(s.ranges == spec.no_return) and np.all(s.exact_ranges == spec.no_return)
        assert np.all(s.beam_part == Part.NOTHING) and np.all(s.beam_object == NO_OBJECT)
        assert s.ranges.dtype == np.float64 and s.beam_object.dtype == np.int64 and s.beam_part.dtype == np.int8
    far = SweepGeometry.build(seg_a=[[31.0, -100.0]], seg_b=[[31.0, 100.0]])   # beyond max_range 29.95
    s = measure(IDEAL, far, 0.0, None)
    assert np.all(s.ranges == IDEAL.no_return) and np.all(s.beam_part == Part.NOTHING)
    # a wall 0.5 m ahead is nearer than min_range 1.0: no return, but the truth still records it
    near = SweepGeometry.build(seg_a=[[0.5, -0.2]], seg_b=[[0.5, 0.2]], circ_center=[[3.0, -1.5]], circ_radius=[0.1])
    spec = IDEAL.replace(min_range=1.0)
    s = measure(spec, near, 0.0, None)
    on_wall = np.abs(np.tan(spec.beam_angles()) * 0.5) < 0.2
    assert on_wall.sum() > 10
    assert np.all(s.ranges[on_wall] == spec.no_return)
    np.testing.assert_allclose(s.exact_ranges[on_wall], 0.5 / np.cos(spec.beam_angles()[on_wall]), atol=1e-12)
    assert np.all(s.beam_part[on_wall] == Part.WALL)
    pillar = s.exact_ranges < 4
    pillar &= ~on_wall
    assert pillar.sum() > 2 and np.array_equal(s.ranges[pillar], s.exact_ranges[pillar])


# --- the sensor model --------------------------------------------------------------------------------
def box_scans(spec, n, seed=0, twist=(0.3, 0.1, 0.2)):
    """n scans from random poses inside a 10 m box: every beam returns."""
    rng = np.random.default_rng(seed)
    a, b = room(10.0)
    out = []
    for _ in range(n):
        pose = [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi)]
        out.append(measure(spec, SweepGeometry.build(seg_a=a, seg_b=b, scanner_pose=pose, scanner_twist=twist),
                           0.0, rng))
    return out


def test_quantisation_to_centimetres():
    scans = box_scans(DROW, 4)
    r = np.concatenate([s.ranges for s in scans])
    q = r / DROW.range_resolution
    np.testing.assert_allclose(q, np.round(q), rtol=0, atol=1e-9)
    ex = np.concatenate([s.exact_ranges for s in scans])
    assert np.abs(r - ex).max() < 0.005 + 6 * DROW.noise_sigma
    assert len(np.unique(np.round(q))) > 100


def test_noise_and_bias_statistics():
    spec = DROW.replace(noise_sigma=0.012, range_bias=0.03, range_resolution=0.0, mixed_pixels=False)
    scans = box_scans(spec, 40)
    err = np.concatenate([s.ranges - s.exact_ranges for s in scans])
    n = err.size
    assert n == 40 * 450
    assert abs(err.mean() - 0.03) < 5 * 0.012 / math.sqrt(n)
    assert abs(err.std(ddof=1) - 0.012) < 5 * 0.012 / math.sqrt(2 * n)
    ideal = box_scans(spec.ideal(), 3)
    assert all(np.array_equal(s.ranges, s.exact_ranges) for s in ideal)


def test_dropout_rate():
    spec = IDEAL.replace(dropout_prob=0.1)
    scans = box_scans(spec, 40)
    r = np.concatenate([s.ranges for s in scans])
    dropped = r == spec.no_return
    n, p = r.size, spec.dropout_prob
    assert abs(dropped.sum() - n * p) < 5 * math.sqrt(n * p * (1 - p))
    kept = ~dropped
    ex = np.concatenate([s.exact_ranges for s in scans])
    np.testing.assert_array_equal(r[kept], ex[kept])            # the rest untouched (ideal otherwise)


def test_deterministic_given_the_rng():
    a, b = room(10.0)
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[2.0, 0.5]], circ_velocity=[[0.5, 0.0]],
                            circ_radius=[0.06], circ_object=[1], circ_part=[2], scanner_twist=[0.3, 0.0, 0.1])
    spec = DROW.replace(dropout_prob=0.05)
    s1 = measure(spec, g, 2.0, np.random.default_rng(42))
    s2 = measure(spec, g, 2.0, np.random.default_rng(42))
    s3 = measure(spec, g, 2.0, np.random.default_rng(43))
    assert s1 == s2 and s1 is not s2
    assert s1 != s3 and not np.array_equal(s1.ranges, s3.ranges)
    np.testing.assert_array_equal(s1.exact_ranges, s3.exact_ranges)
    with pytest.raises(ValueError, match="Generator"):
        measure(spec, g, 2.0, None)


# --- mixed pixels --------------------------------------------------------------------------------
def expected_mixed(spec, g):
    """Per beam, by hand: the K sub-rays' hits; mixed where they hit several surfaces spread > threshold."""
    origins, ang, dt = beam_rays(spec, g)
    off = subray_offsets(spec)
    out, mixed, near_far = [], [], []
    for i in range(spec.num_beams):
        hits = []
        for o_k in off:
            d = np.array([math.cos(ang[i] + o_k), math.sin(ang[i] + o_k)])
            hits.append(nearest(origins[i], d, g, dt[i], spec.max_range))
        d = np.array([math.cos(ang[i]), math.sin(ang[i])])
        c, kc = nearest(origins[i], d, g, dt[i], spec.max_range)
        ts = np.array([h[0] for h in hits])
        ks = {h[1] for h in hits if h[1] >= 0}
        fin = np.isfinite(ts)
        seen = ts[fin]                                  # successive sub-rays that hit something
        gap = np.abs(np.diff(seen)).max() if seen.size > 1 else 0.0
        if math.isfinite(c) and len(ks) > 1 and gap > spec.mixed_pixel_threshold:
            out.append(ts[fin].mean())
            mixed.append(True)
            near_far.append((ts[fin].min(), ts[fin].max()))
        else:
            out.append(c if math.isfinite(c) else spec.no_return)
            mixed.append(False)
            near_far.append((c, c))
    return np.array(out), np.array(mixed), np.array(near_far)


def test_mixed_pixels_at_leg_edges_against_a_wall():
    spec = IDEAL.replace(mixed_pixels=True)
    a, b = np.array([[6.0, -20.0]]), np.array([[6.0, 20.0]])
    legs = np.array([[3.0, 0.0], [3.05, 0.35], [4.0, -1.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=legs, circ_radius=[0.06, 0.055, 0.07],
                            circ_object=[0, 0, 1], circ_part=[2, 3, 2], scanner_twist=[0.5, 0.2, 0.3],
                            circ_velocity=[[0.0, 2.0], [0.0, 0.0], [1.0, -1.0]])
    scan = measure(spec, g, 0.0, None)
    expected, mixed, near_far = expected_mixed(spec, g)
    np.testing.assert_allclose(scan.ranges, expected, rtol=0, atol=1e-9)
    assert mixed.sum() >= 4                                     # both edges of each leg in view
    # mixed pixels lie strictly between the near and the far surface; everything else is untouched
    assert np.all(scan.ranges[mixed] > near_far[mixed, 0] + 1e-6)
    assert np.all(scan.ranges[mixed] < near_far[mixed, 1] - 1e-6)
    np.testing.assert_array_equal(scan.ranges[~mixed], scan.exact_ranges[~mixed])
    # and they sit next to beams on a leg (depth edges), labelled by their centre ray
    leg_beams = np.flatnonzero(scan.beam_part != Part.WALL)
    assert all(np.min(np.abs(leg_beams - i)) <= 1 for i in np.flatnonzero(mixed))
    off = sweep_offsets(spec)
    np.testing.assert_allclose(off, subray_offsets(spec), atol=1e-15)
    assert off[spec.mixed_pixel_subrays // 2] == 0.0
    # switching mixed pixels off gives the exact ranges everywhere
    plain = measure(spec.replace(mixed_pixels=False), g, 0.0, None)
    np.testing.assert_array_equal(plain.ranges, plain.exact_ranges)
    np.testing.assert_array_equal(plain.exact_ranges, scan.exact_ranges)


def test_mixed_pixels_in_a_crowded_room_match_the_sub_ray_model():
    """A room with a box and 30 moving legs, a moving and turning scanner: every beam as the K-sub-ray
    model computed by hand (pure Python closed forms) says."""
    rng = np.random.default_rng(5)
    a, b = room(12.0)
    ba, bb = polygon_edges(np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 1.6], [1.0, 1.6]]))
    legs = []
    while len(legs) < 30:                           # no leg touching another, a wall, or the scanner
        p = rng.uniform(-5.5, 5.5, 2)
        if np.hypot(*p) > 0.5 and not (0.8 < p[0] < 2.2 and 0.8 < p[1] < 1.8) \
                and all(np.hypot(*(p - q)) > 0.15 for q in legs):
            legs.append(p)
    g = SweepGeometry.build(seg_a=np.vstack([a, ba]), seg_b=np.vstack([b, bb]), circ_center=np.array(legs),
                            circ_velocity=rng.normal(0, 1.5, (30, 2)), circ_radius=rng.uniform(0.05, 0.065, 30),
                            circ_object=np.arange(30) // 2, circ_part=2 + np.arange(30) % 2,
                            scanner_pose=[0.0, 0.0, 1.0], scanner_twist=[0.8, 0.4, -0.7])
    spec = IDEAL.replace(mixed_pixels=True)
    scan = measure(spec, g, 0.0, None)
    expected, mixed, _ = expected_mixed(spec, g)
    np.testing.assert_allclose(scan.ranges, expected, rtol=0, atol=1e-9)
    assert mixed.sum() >= 10


def test_no_mixed_pixels_against_empty_space_or_at_wall_corners():
    spec = IDEAL.replace(mixed_pixels=True)
    # a lone leg against nothing: a spot partly on nothing returns the leg (centre hits) or nothing
    g = SweepGeometry.build(circ_center=[[3.0, 0.0]], circ_radius=[0.06], circ_object=[0], circ_part=[2])
    s = measure(spec, g, 0.0, None)
    np.testing.assert_array_equal(s.ranges, s.exact_ranges)
    assert (s.ranges < 4).sum() >= 2
    # inside a room, corners are continuous depth: no mixed pixels either
    a, b = room(8.0, center=(0.5, 0.3))
    s = measure(spec, SweepGeometry.build(seg_a=a, seg_b=b, scanner_pose=[0.0, 0.0, 0.7]), 0.0, None)
    np.testing.assert_array_equal(s.ranges, s.exact_ranges)


def test_mixed_pixels_with_noise_stay_near_the_surfaces():
    a, b = np.array([[6.0, -20.0]]), np.array([[6.0, 20.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[3.0, 0.0], [2.0, 1.0]], circ_radius=[0.06, 0.06],
                            circ_object=[0, 1], circ_part=[2, 2])
    s = measure(DROW, g, 0.0, np.random.default_rng(1))
    veil = (s.ranges > s.exact_ranges + 0.2) | (s.ranges < s.exact_ranges - 0.2)
    assert 2 <= veil.sum() <= 12                    # a few veiling points at the leg edges only


# --- data types -------------------------------------------------------------------------------------
def test_scan_points_and_equality():
    a, b = room(10.0)
    g = SweepGeometry.build(seg_a=a, seg_b=b, scanner_pose=[1.0, -1.0, 0.3])
    s = measure(IDEAL, g, 0.0, None)
    p = s.points()
    assert p.shape == (450, 2)
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), s.ranges, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(p[:, 1], p[:, 0]), IDEAL.beam_angles(), atol=1e-12)
    # the points of a wall lie on it once moved to the world: x_w = 5 for the wall x = 5
    c, sn = math.cos(0.3), math.sin(0.3)
    xw = 1.0 + c * p[:, 0] - sn * p[:, 1]
    yw = -1.0 + sn * p[:, 0] + c * p[:, 1]
    on_box = np.isclose(np.abs(xw), 5.0, atol=1e-9) | np.isclose(np.abs(yw), 5.0, atol=1e-9)
    assert np.all(on_box)
    other = Scan(s.time, s.ranges.copy(), s.exact_ranges, s.beam_object, s.beam_part, s.beam_angles)
    assert other == s
    other.ranges[0] += 1
    assert other != s
    bare = Scan(s.time, s.ranges, s.exact_ranges, s.beam_object, s.beam_part)
    assert bare != s
    with pytest.raises(ValueError, match="beam_angles"):
        bare.points()
    np.testing.assert_array_equal(bare.points(IDEAL.beam_angles()), p)
    with pytest.raises(TypeError):
        hash(s)


def test_sweep_rays_are_unit_and_follow_the_twist():
    g = SweepGeometry.build(scanner_pose=[1.0, 2.0, 3.0], scanner_twist=[0.5, -0.5, 2.0])
    o, d, dt, ang = sweep_rays(DROW, g)
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 1.0, atol=1e-15)
    np.testing.assert_allclose(o, [1.0, 2.0] + np.outer(dt, [0.5, -0.5]), atol=1e-15)
    np.testing.assert_allclose(ang, 3.0 + 2.0 * dt + DROW.beam_angles(), atol=1e-15)
    o2, _, dt2, ang2 = sweep_rays(DROW.replace(time_skew=False), g)
    assert np.all(dt2 == 0) and np.all(o2 == [1.0, 2.0])


def test_presets_measure():
    a, b = room(10.0)
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[1.0, 1.0]], circ_radius=[0.1])
    for spec in PRESETS.values():
        s = measure(spec, g, 0.0, np.random.default_rng(0))
        assert s.ranges.shape == (spec.num_beams,)
        assert np.all(s.ranges < 8)                              # inside the box every beam returns
    # the panoramic preset sees the pillar and all four walls
    s = measure(PRESETS["jrdb_like"].ideal(), g, 0.0, None)
    assert set(np.unique(s.beam_part)) == {int(Part.WALL)}
    assert np.sum(s.exact_ranges < 1.5) > 5


def test_geometry_validation():
    with pytest.raises(ValueError, match="seg_b"):
        SweepGeometry.build(seg_a=np.zeros((2, 2)), seg_b=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="circ_radius"):
        SweepGeometry.build(circ_center=[[1.0, 0.0]], circ_radius=[0.0])
    with pytest.raises(ValueError, match="scanner_pose"):
        SweepGeometry.build(scanner_pose=[0.0, 0.0])
    with pytest.raises(ValueError, match="circ_center"):
        SweepGeometry.build(circ_center=[[np.nan, 0.0]], circ_radius=[0.1])
    with pytest.raises(ValueError, match="circ_part"):
        SweepGeometry(seg_a=np.zeros((0, 2)), seg_b=np.zeros((0, 2)), circ_center=np.zeros((2, 2)),
                      circ_velocity=np.zeros((2, 2)), circ_radius=np.ones(2), circ_object=np.zeros(2),
                      circ_part=np.zeros(3), scanner_pose=np.zeros(3), scanner_twist=np.zeros(3))
    g = SweepGeometry.build(circ_center=[[1, 2]], circ_radius=[1])
    assert g.circ_center.dtype == np.float64 and g.circ_object.dtype == np.int64 and g.circ_part.dtype == np.int8
    assert g.circ_object[0] == NO_OBJECT and g.circ_part[0] == Part.WALL
    with pytest.raises(ValueError, match="geometry"):
        measure(DROW, "not a geometry", 0.0, np.random.default_rng(0))


def test_spec_subrays_field():
    assert DROW.mixed_pixel_subrays == 5
    for bad in (4, 0, True, 2.0):
        with pytest.raises(ValueError, match="mixed_pixel_subrays"):
            DROW.replace(mixed_pixel_subrays=bad)
    spec = ScannerSpec.from_dict({"base": "drow", "mixed_pixel_subrays": 7})
    assert spec.mixed_pixel_subrays == 7 and len(sweep_offsets(spec)) == 7
    assert sweep_offsets(DROW.ideal()) is None
    with pytest.raises(ValueError, match="beam_divergence"):
        DROW.replace(beam_divergence=1.0)


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("omega", [0.0, 3.0, -3.0])
def test_presets_turning_match_brute_force(name, omega):
    """The scanner's broad-phase shortcut (sorted sweep angles, known origin spread) changes nothing,
    also for the panoramic preset whose sweep wraps around when the robot turns."""
    from crowdsim.raycast import cast_rays
    rng = np.random.default_rng(11)
    a, b = room(14.0)
    legs = rng.uniform(-6.5, 6.5, (60, 2))
    legs = legs[np.hypot(legs[:, 0], legs[:, 1]) > 0.4]
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=legs, circ_velocity=rng.normal(0, 1.5, legs.shape),
                            circ_radius=np.full(len(legs), 0.06), scanner_pose=[0.1, -0.2, 2.0],
                            scanner_twist=[0.5, 0.2, omega])
    spec = PRESETS[name].ideal()
    scan = measure(spec, g, 0.0, None)
    o, d, dt, _ = sweep_rays(spec, g)
    t, _ = cast_rays(o, d, dt, g.seg_a, g.seg_b, g.circ_center, g.circ_velocity, g.circ_radius, spec.max_range,
                     broad_phase=False)
    np.testing.assert_allclose(scan.exact_ranges, np.where(np.isfinite(t), t, spec.no_return), rtol=0, atol=1e-12)
