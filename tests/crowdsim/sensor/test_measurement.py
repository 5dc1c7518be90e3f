"""crowdsim.sensor.measurement: measure, the simulated SICK S300 (geometry, time skew, labels, the sensor model,
the echo model of crowdsim.sensor.echoes across each spot, reflectivity and glass), sweep_rays, sweep_offsets, Scan
and SweepGeometry. Oracles: closed-form ray casts (tests/helpers/closed_forms.py) per beam and per ray of a spot,
brute force over every wall and circle, the raycaster without its broad phase, and sample statistics over many
scans; the scanner specs themselves (ScannerSpec, get_scanner): test_scanner.py."""
from __future__ import annotations

import math

import numpy as np
import pytest
from closed_forms import ray_circle, ray_segment

from detector.data.labels import NO_OBJECT, Part
from crowdsim.sensor.raycast import polygon_edges
from crowdsim.sensor.scanner import PRESETS, ScannerSpec
from crowdsim.sensor.measurement import Scan, SweepGeometry, measure, sweep_offsets, sweep_rays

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
    K = spec.spot_rays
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
    spec = DROW.replace(noise_sigma=0.012, range_bias=0.03, range_resolution=0.0, echoes=False)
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
    with pytest.raises(TypeError, match="Generator"):
        measure(spec, g, 2.0, None)


# --- the echo model (crowdsim.sensor.echoes) ---------------------------------------------------------------
ECHO = IDEAL.replace(echoes=True, time_skew=False)      # rays across the spot, no noise, every echo detected


def spot_rays_by_hand(spec, g):
    """Per beam and ray, by closed forms: (range, primitive, cos of incidence) of the nearest hit."""
    off = subray_offsets(spec)
    x, y, th = g.scanner_pose
    out = []
    for phi in th + spec.beam_angles():
        row = []
        for o_ in off:
            d = np.array([math.cos(phi + o_), math.sin(phi + o_)])
            t, k = nearest(np.array([x, y]), d, g, 0.0, spec.max_range)
            if k < 0:
                row.append((math.inf, -1, 0.0))
                continue
            if k < g.num_segments:
                u = g.seg_b[k] - g.seg_a[k]
                cos = abs(d[0] * u[1] - d[1] * u[0]) / math.hypot(*u)
            else:
                c = g.circ_center[k - g.num_segments]
                p = np.array([x, y]) + t * d
                n = (p - c) / np.linalg.norm(p - c)
                cos = abs(float(d @ n))
            row.append((t, k, cos))
        out.append(row)
    return out


def test_spot_rays_are_slices_of_the_spot_with_the_centre_ray_in_the_middle():
    off = sweep_offsets(DROW)
    assert DROW.spot_rays == 3 and len(off) == 3 and off[1] == 0.0
    np.testing.assert_allclose(off, subray_offsets(DROW), atol=1e-18)


def test_a_small_depth_step_returns_the_power_weighted_range_between():
    # two walls facing the scanner, 5.00 m and 5.12 m away, meeting at y = 1 cm (between the rays of the
    # beam at +0.25 deg): a 12 cm step (< echo_separation)
    a = np.array([[5.0, -10.0], [5.12, 0.01]])
    b = np.array([[5.0, 0.01], [5.12, 10.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, seg_reflectivity=[0.8, 0.3])
    scan = measure(ECHO, g, 0.0, None)
    by_hand = spot_rays_by_hand(ECHO, g)
    rho = g.seg_reflectivity
    straddle = 0
    for i, rays in enumerate(by_hand):
        ks = {k for _, k, _ in rays}
        if ks != {0, 1}:
            continue
        straddle += 1
        p = np.array([rho[k] * c / t ** 2 for t, k, c in rays])
        want = float(np.sum(p * [t for t, _, _ in rays]) / p.sum())
        assert 5.0 < scan.ranges[i] < 5.13
        assert scan.ranges[i] == pytest.approx(want, abs=1e-9)
        # the label: the surface that gave most of the light
        assert scan.beam_part[i] == Part.WALL
    assert straddle >= 1
    # every other beam: the centre ray's exact range
    plain = measure(IDEAL.replace(time_skew=False), g, 0.0, None)
    one = np.array([len({k for _, k, _ in rays}) == 1 for rays in by_hand])
    np.testing.assert_array_equal(scan.ranges[one], plain.ranges[one])


def test_a_leg_in_front_of_a_wall_gives_the_leg_or_the_wall_never_between():
    # a leg 3 m in front of a wall 6 m away: the spots across its edges see both
    a, b = np.array([[6.0, -20.0]]), np.array([[6.0, 20.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[3.0, 0.0]], circ_radius=[0.06], circ_object=[7],
                            circ_part=[int(Part.LEFT_LEG)], circ_reflectivity=[0.1])
    by_hand = spot_rays_by_hand(ECHO, g)
    edge = [i for i, rays in enumerate(by_hand) if {k for _, k, _ in rays} == {0, 1}]
    assert len(edge) >= 2                                       # both edges of the leg
    scan = measure(ECHO, g, 0.0, None)
    for i in edge:                                              # every echo detected: the nearest, the leg's
        leg = [t for t, k, _ in by_hand[i] if k == 1]
        p = np.array([0.1 * c / t ** 2 for t, k, c in by_hand[i] if k == 1])
        assert scan.ranges[i] == pytest.approx(float(np.sum(p * leg) / p.sum()), abs=1e-9)
        assert scan.beam_object[i] == 7
    # with the real threshold and noise, over many scans: a leg range or a wall range, nothing between
    wall_r = 6.0 / np.cos(DROW.beam_angles())
    for seed in range(40):
        s = measure(DROW.replace(time_skew=False), g, 0.0, np.random.default_rng(seed))
        r = s.ranges[edge]
        ok = r == DROW.no_return
        ok |= (r > 2.9) & (r < 3.1)
        ok |= np.abs(r - wall_r[edge]) < 0.06
        assert ok.all(), (seed, r)
        assert set(s.beam_object[edge]) <= {7, NO_OBJECT}


def test_a_wide_gap_across_a_spot_gives_the_far_surface_when_the_near_one_is_too_dark():
    # the same leg, very dark and far enough that its one edge ray cannot be detected: the wall then
    a, b = np.array([[6.0, -20.0]]), np.array([[6.0, 20.0]])
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=[[4.0, 0.0]], circ_radius=[0.06], circ_object=[7],
                            circ_part=[int(Part.LEFT_LEG)], circ_reflectivity=[0.005], seg_reflectivity=[0.9])
    spec = DROW.replace(time_skew=False, noise_sigma=0.0, range_resolution=0.0, detection_sigma=0.0)
    by_hand = spot_rays_by_hand(spec, g)
    s = measure(spec, g, 0.0, np.random.default_rng(0))
    thr = spec.detection_threshold
    for i, rays in enumerate(by_hand):
        leg = [(t, c) for t, k, c in rays if k == 1]
        wall = [(t, c) for t, k, c in rays if k == 0]
        if not leg or not wall:
            continue
        p_leg = sum(0.005 * c / t ** 2 for t, c in leg) / 3
        p_wall = sum(0.9 * c / t ** 2 for t, c in wall) / 3
        if p_leg >= thr:
            assert s.beam_object[i] == 7
        elif p_wall >= thr:
            assert s.beam_object[i] == NO_OBJECT and abs(s.ranges[i] - 6.0 / math.cos(spec.beam_angles()[i])) < 0.01
        else:
            assert s.ranges[i] == spec.no_return


def test_echoes_off_is_the_centre_ray():
    rng = np.random.default_rng(3)
    a, b = room(12.0)
    legs = rng.uniform(-5, 5, (40, 2))
    legs = legs[np.hypot(*legs.T) > 0.5]
    g = SweepGeometry.build(seg_a=a, seg_b=b, circ_center=legs, circ_radius=np.full(len(legs), 0.06))
    s = measure(IDEAL, g, 0.0, None)
    o, d, dt, _ = sweep_rays(IDEAL, g)
    from crowdsim.sensor.raycast import cast_rays
    t, _ = cast_rays(o, d, dt, g.seg_a, g.seg_b, g.circ_center, g.circ_velocity, g.circ_radius, IDEAL.max_range)
    np.testing.assert_array_equal(s.ranges, np.where(np.isfinite(t), t, IDEAL.no_return))


# --- reflectivity and returns ---------------------------------------------------------------------------
def test_a_dark_wall_beyond_its_range_returns_nothing_and_nearer_it_does():
    from detector.data.labels import ReturnCause
    spec = DROW.replace(time_skew=False)
    rho = 0.05
    reach = spec.detection_range(rho)                          # 30 m sqrt(0.05 / 0.9) = 7.07 m
    assert reach == pytest.approx(30 * math.sqrt(rho / 0.9))
    front = np.abs(spec.beam_angles()) < math.radians(10)      # near normal incidence
    for x, returns in ((1.6 * reach, False), (0.6 * reach, True)):
        g = SweepGeometry.build(seg_a=[[x, -50.0]], seg_b=[[x, 50.0]], seg_reflectivity=[rho])
        for seed in range(5):
            s = measure(spec, g, 0.0, np.random.default_rng(seed))
            if returns:
                assert np.all(s.ranges[front] != spec.no_return)
                assert np.all(s.beam_return[front] == ReturnCause.RETURNED)
            else:
                assert np.all(s.ranges[front] == spec.no_return)
                assert np.all(s.beam_return[front] == ReturnCause.TOO_DARK)
    # a white wall at the same far distance returns (30 m for bright targets)
    g = SweepGeometry.build(seg_a=[[1.6 * reach, -50.0]], seg_b=[[1.6 * reach, 50.0]], seg_reflectivity=[0.9])
    s = measure(spec, g, 0.0, np.random.default_rng(0))
    assert np.all(s.ranges[front] != spec.no_return)


def test_at_the_detection_range_half_the_beams_return():
    spec = DROW.replace(time_skew=False, noise_sigma=0.0)
    rho = 0.15
    x = spec.detection_range(rho)
    assert 11.5 < x < 13.0                                     # the data sheet's 8 m at 15 % with a margin
    g = SweepGeometry.build(seg_a=[[x, -3.0]], seg_b=[[x, 3.0]], seg_reflectivity=[rho])
    front = np.abs(spec.beam_angles()) < 0.5 / x            # spots wholly on the wall, near normal incidence
    n, k = 0, 0
    for seed in range(200):
        s = measure(spec, g, 0.0, np.random.default_rng(seed))
        r = s.ranges[front]
        n += r.size
        k += int(np.sum(r != spec.no_return))
    assert abs(k / n - 0.5) < 0.08


def test_a_corridor_wall_goes_dark_at_a_glancing_angle_where_a_door_jamb_still_returns():
    """The incidence law behind the care scenes' layout (issue 23): along a corridor the side wall is seen at
    a glancing angle, and a spot wholly on it returns ``rho cos(incidence) / t^2`` (cos = d / t for a wall at
    lateral distance d), so it goes dark beyond ``t = (rho d / threshold)^(1/3)``, 9.3 m for a painted wall
    1.35 m away; the jamb of a door recess 15 m down the wall faces the scanner and returns. Oracle: the
    closed-form ray cast of every beam and that power against the threshold (fixed: no fluctuation)."""
    from detector.data.labels import ReturnCause
    # (echoes off: the centre ray stands for the spot, also at the jamb's edges, where a spot straddles two
    # surfaces a few cm apart)
    spec = DROW.replace(time_skew=False, detection_sigma=0.0, noise_sigma=0.0, range_resolution=0.0, echoes=False)
    rho, d = 0.60, 1.35
    # the wall y = d with a door 1 m wide at x = 14..15, recessed 0.2 m: its jamb at x = 15 faces the scanner
    segs = [((-1.0, d), (14.0, d)), ((14.0, d), (14.0, d + 0.2)), ((14.0, d + 0.2), (15.0, d + 0.2)),
            ((15.0, d + 0.2), (15.0, d)), ((15.0, d), (100.0, d))]
    a, b = np.array([s[0] for s in segs]), np.array([s[1] for s in segs])
    g = SweepGeometry.build(seg_a=a, seg_b=b, seg_reflectivity=np.full(len(segs), rho))
    s = measure(spec, g, 0.0, np.random.default_rng(0))
    assert (rho * d / spec.detection_threshold) ** (1 / 3) == pytest.approx(9.32, abs=0.01)
    jamb = dark = lit = 0
    for k, phi in enumerate(spec.beam_angles()):
        if not 0.02 < phi < 1.5:                               # the beams toward the wall
            continue
        o, u = np.zeros(2), np.array([math.cos(phi), math.sin(phi)])
        hits = [(ray_segment(o, u, sa, sb), i) for i, (sa, sb) in enumerate(zip(a, b))]
        t, i = min(hits)
        e = (b[i] - a[i]) / np.hypot(*(b[i] - a[i]))
        power = rho * abs(u[0] * e[1] - u[1] * e[0]) / t ** 2   # cos(incidence) = |u x e|
        if abs(power / spec.detection_threshold - 1) < 1e-6:
            continue                                           # (on the threshold itself: either)
        if power > spec.detection_threshold:
            assert s.ranges[k] == pytest.approx(t, abs=1e-9), (k, t)
            lit += 1
            jamb += i == 3
        else:
            why = ReturnCause.TOO_DARK if t <= spec.max_range else ReturnCause.OUT_OF_RANGE
            assert s.ranges[k] == spec.no_return and s.beam_return[k] == why, (k, t)
            dark += why == ReturnCause.TOO_DARK
            assert t > 9.3
    assert lit > 50 and dark >= 2 and jamb >= 1


def test_glass_passes_the_beam_and_is_named_when_nothing_returns():
    from detector.data.labels import ReturnCause
    spec = DROW.replace(time_skew=False)
    # a glass pane at x = 2; a wall behind it for y > 0 only, nothing behind it for y < 0
    g = SweepGeometry.build(seg_a=[[4.0, 0.0]], seg_b=[[4.0, 20.0]], glass_a=[[2.0, -20.0]], glass_b=[[2.0, 20.0]])
    s = measure(spec, g, 0.0, np.random.default_rng(0))
    phi = spec.beam_angles()
    left = (phi > math.radians(5)) & (phi < math.radians(60))
    right = (phi < math.radians(-5)) & (phi > math.radians(-80))
    np.testing.assert_allclose(s.ranges[left], 4.0 / np.cos(phi[left]), atol=0.06)    # seen through the glass
    assert np.all(s.ranges[right] == spec.no_return)
    assert np.all(s.beam_return[right] == ReturnCause.GLASS)
    behind = phi < math.radians(-100)                          # the far right: neither glass nor wall
    assert np.all(s.beam_return[behind] == ReturnCause.OUT_OF_RANGE)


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
    other = Scan(s.time, s.ranges.copy(), s.exact_ranges, s.beam_object, s.beam_part, s.beam_return, s.beam_angles)
    assert other == s
    other.ranges[0] += 1
    assert other != s
    bare = Scan(s.time, s.ranges, s.exact_ranges, s.beam_object, s.beam_part, s.beam_return)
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
    with pytest.raises(TypeError, match="geometry"):
        measure(DROW, "not a geometry", 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="seg_reflectivity"):
        SweepGeometry.build(seg_a=np.zeros((1, 2)), seg_b=np.ones((1, 2)), seg_reflectivity=[0.0])


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("omega", [0.0, 3.0, -3.0])
def test_presets_turning_match_brute_force(name, omega):
    """The scanner's broad-phase shortcut (sorted sweep angles, known origin spread) changes nothing,
    also for the panoramic preset whose sweep wraps around when the robot turns."""
    from crowdsim.sensor.raycast import cast_rays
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
