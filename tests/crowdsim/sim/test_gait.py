"""The two-leg gait: the foot model (stance feet still, alternation, stride and cadence from speed, standing,
turning) and the shank at scanner height (on the knee-ankle line, its speed and spread, exact velocities)."""
import math

import numpy as np
import pytest

from crowdsim.sim.gait import Gait, GaitParams, leg_radius_at

DT = 0.01
BETA = GaitParams().stance_fraction


def make(v, heading=0.0, phase=0.3, half_width=0.08, standing=False, cadence=1.0, n=1):
    vel = np.tile([v * math.cos(heading), v * math.sin(heading)], (n, 1))
    return Gait(GaitParams(), np.zeros((n, 2)), vel, np.full(n, heading), np.full(n, half_width),
                np.full(n, cadence), np.full(n, phase), np.full(n, standing))


def walk(g, pelvis_fn, vel_fn, seconds, dt=DT, shanks=False):
    """Run the gait along an analytic pelvis path; returns times, feet (T,P,2,2) (the foot model's floor points;
    with ``shanks`` the circles at scanner height instead), phases (T,P) and the matching velocities."""
    n = int(round(seconds / dt))
    pick = (lambda: (g.legs, g.leg_velocity)) if shanks else (lambda: (g.feet, g.foot_velocity))  # noqa: E731
    legs, phases, vels = [pick()[0].copy()], [g.phase.copy()], [pick()[1].copy()]
    for k in range(1, n + 1):
        t = k * dt
        g.update(dt, pelvis_fn(t), vel_fn(t))
        legs.append(pick()[0].copy())
        phases.append(g.phase.copy())
        vels.append(pick()[1].copy())
    return np.arange(n + 1) * dt, np.array(legs), np.array(phases), np.array(vels)


def straight(v):
    return (lambda t: np.array([[v * t, 0.0]])), (lambda t: np.array([[v, 0.0]]))


def stance_mask(phases, leg):
    psi = (phases + 0.5 * leg) % 1.0
    return psi < BETA


def landings(phases, leg):
    """Indices of the samples where a leg has just landed (swing -> stance)."""
    st = stance_mask(phases[:, 0], leg)
    return np.flatnonzero(~st[:-1] & st[1:]) + 1


def test_stance_leg_is_still_to_the_last_bit():
    g = make(1.3)
    pf, vf = straight(1.3)
    _, legs, ph, _ = walk(g, pf, vf, 6.0)
    for leg in (0, 1):
        st = stance_mask(ph[:, 0], leg)
        # consecutive samples both in the same stance: the leg must not move at all
        same = st[1:] & st[:-1]
        d = np.abs(legs[1:, 0, leg] - legs[:-1, 0, leg]).max(axis=1)
        assert same.sum() > 200
        assert d[same].max() <= 1e-12
        # and in swing it does move
        swing = ~st[1:] & ~st[:-1]
        assert d[swing].min() > 1e-4


def test_legs_alternate_half_a_cycle_apart():
    g = make(1.2)
    pf, vf = straight(1.2)
    t, legs, ph, _ = walk(g, pf, vf, 8.0)
    l0, l1 = landings(ph, 0), landings(ph, 1)
    events = sorted([(i, 0) for i in l0] + [(i, 1) for i in l1])
    sides = [s for _, s in events]
    assert len(sides) >= 10
    assert all(a != b for a, b in zip(sides, sides[1:]))          # L R L R ...
    # landing positions alternate sides of the walking line
    assert np.all(legs[l0, 0, 0, 1] > 0) and np.all(legs[l1, 0, 1, 1] < 0)


def test_stance_swing_fractions_and_double_support():
    g = make(1.3)
    pf, vf = straight(1.3)
    _, legs, ph, _ = walk(g, pf, vf, 10.0, dt=0.002)
    moving = np.abs(np.diff(legs[:, 0], axis=0)).max(axis=2) > 0     # (T-1, 2)
    l0 = landings(ph, 0)
    still = ~moving[l0[0]:l0[-1]]                                     # whole cycles only
    frac = still.mean(axis=0)
    np.testing.assert_allclose(frac, BETA, atol=0.01)
    double = np.all(still, axis=1).mean()
    np.testing.assert_allclose(double, 2 * (BETA - 0.5), atol=0.01)  # two double-support phases of 12%


@pytest.mark.parametrize("v", [0.9, 1.1, 1.37, 1.6])
def test_stride_and_cadence_follow_speed(v):
    p = GaitParams()
    g = make(v)
    pf, vf = straight(v)
    t, legs, ph, _ = walk(g, pf, vf, 12.0, dt=0.005)
    l0 = landings(ph, 0)[1:]                       # skip the first (initialisation) landing
    stride = np.diff(legs[l0, 0, 0, 0])            # same foot, consecutive landings
    period = np.diff(t[l0])
    cadence = 2 * 60.0 / period                    # two steps per stride
    expected_cad = 114.2 * math.sqrt(v / 1.37)
    np.testing.assert_allclose(cadence, expected_cad, rtol=0.01)
    np.testing.assert_allclose(stride, v * 120.0 / expected_cad, rtol=0.01)
    # the swing leg moves at about 2.5x the body speed on average
    swing_speed = stride / ((1 - BETA) * period)
    np.testing.assert_allclose(swing_speed / v, 1 / (1 - BETA), rtol=0.03)
    assert 2.3 < np.mean(swing_speed) / v < 2.9
    if v == 1.37:
        np.testing.assert_allclose(stride, 1.44, rtol=0.01)      # SPEC: stride 1.44 m at 1.37 m/s


def test_sqrt_scaling_and_cadence_floor():
    p = GaitParams()
    c = p.cadence(np.array([0.5, 0.85, 1.0, 1.37, 2.0]))
    assert c[0] == pytest.approx(90.0)            # slow walkers: shorter steps at the SPEC's 90 steps/min
    np.testing.assert_allclose(c[2:] / c[3], np.sqrt(np.array([1.0, 1.37, 2.0]) / 1.37))
    assert np.all((c >= 90) & (c <= 140))


def test_standing_person_feet_still_side_by_side():
    g = make(0.0, heading=0.7, standing=True, half_width=0.1)
    centre = np.array([[2.0, -1.0]])
    g = Gait(GaitParams(), centre, np.zeros((1, 2)), np.array([0.7]), np.array([0.1]), np.ones(1),
             np.array([0.4]), np.array([True]))
    _, legs, _, vel = walk(g, lambda t: centre, lambda t: np.zeros((1, 2)), 3.0)
    assert np.all(legs == legs[0])                 # bitwise still
    assert np.all(vel == 0)
    d = legs[0, 0, 0] - legs[0, 0, 1]
    heading = np.array([math.cos(0.7), math.sin(0.7)])
    assert abs(d @ heading) < 1e-12                # side by side: across the heading
    assert np.linalg.norm(d) == pytest.approx(0.2, abs=1e-12)
    np.testing.assert_allclose(legs[0, 0].mean(axis=0), centre[0], atol=1e-12)


def test_walker_who_stops_ends_with_still_feet_side_by_side():
    g = make(1.2)

    def speed(t):
        return max(0.0, 1.2 * (1 - t / 1.5))

    def pos(t):  # integral of speed
        tt = min(t, 1.5)
        return np.array([[1.2 * (tt - tt * tt / 3.0), 0.0]])

    _, legs, _, _ = walk(g, pos, lambda t: np.array([[speed(t), 0.0]]), 6.0)
    end = legs[-100:, 0]
    assert np.all(end == end[-1])                  # frozen
    rest = pos(6.0)[0]
    d = end[-1, 0] - end[-1, 1]
    assert abs(d[0]) < 2 * GaitParams().restep_distance
    assert np.all(np.linalg.norm(end[-1] - rest, axis=1) < GaitParams().restep_distance + 0.08 + 1e-9)


def test_legs_follow_a_turn():
    """Walk east, turn 90 deg left over 1 s on a circular arc, walk north: the stance foot stays, the
    swing foot lands relative to the new heading."""
    v, R = 1.2, 1.2 / (math.pi / 2)   # quarter circle in 1 s

    def pos(t):
        if t < 2.0:
            return np.array([[v * t, 0.0]])
        if t < 3.0:
            a = (t - 2.0) * math.pi / 2
            return np.array([[2 * v + R * math.sin(a), R * (1 - math.cos(a))]])
        return np.array([[2 * v + R, R + v * (t - 3.0)]])

    def vel(t):
        if t < 2.0:
            return np.array([[v, 0.0]])
        if t < 3.0:
            a = (t - 2.0) * math.pi / 2
            return np.array([[v * math.cos(a), v * math.sin(a)]])
        return np.array([[0.0, v]])

    g = make(v)
    t, legs, ph, _ = walk(g, pos, vel, 7.0)
    for leg in (0, 1):
        st = stance_mask(ph[:, 0], leg)
        same = st[1:] & st[:-1]
        d = np.abs(legs[1:, 0, leg] - legs[:-1, 0, leg]).max(axis=1)
        assert d[same].max() <= 1e-12             # still during stance, through the turn too
    # after the turn (heading settled), landings sit half_width left/right of the new walking line x = 2v+R
    late = t > 4.5
    for leg, side in ((0, -1.0), (1, 1.0)):       # left of north is west (-x)
        idx = [i for i in landings(ph, leg) if late[i]]
        assert len(idx) >= 2
        np.testing.assert_allclose(legs[idx, 0, leg, 0], 2 * v + R + side * 0.08, atol=5e-3)
    assert abs(g.heading[0] - math.pi / 2) < 1e-3


def test_swing_velocity_matches_finite_difference():
    g = make(1.3)
    pf, vf = straight(1.3)
    dt = 1e-4
    _, legs, ph, vel = walk(g, pf, vf, 2.0, dt=dt)
    fd = (legs[2:] - legs[:-2]) / (2 * dt)          # central difference
    an = vel[1:-1]
    for leg in (0, 1):
        st = stance_mask(ph[:, 0], leg)
        inner = ~st[:-2] & ~st[1:-1] & ~st[2:]
        np.testing.assert_allclose(an[inner, 0, leg], fd[inner, 0, leg], atol=2e-3)
        assert np.all(an[st[1:-1], 0, leg] == 0)


def test_seated_legs_fixed_in_body_frame():
    off = np.array([[[0.36, 0.1], [0.36, -0.1]]])
    g = Gait(GaitParams(), np.zeros((1, 2)), np.array([[0.8, 0.0]]), np.zeros(1), np.full(1, 0.08),
             np.ones(1), np.zeros(1), np.zeros(1, bool), seated=np.ones(1, bool), seated_legs=off)
    _, legs, ph, _ = walk(g, lambda t: np.array([[0.8 * t, 0.0]]), lambda t: np.array([[0.8, 0.0]]), 2.0)
    np.testing.assert_allclose(legs[:, 0] - np.array([0.8, 0.0]) * np.arange(len(legs))[:, None, None] * DT,
                               np.broadcast_to(off[0], legs[:, 0].shape), atol=1e-12)


def test_leg_radius_profile():
    assert 0.0525 <= leg_radius_at(0.37) <= 0.06          # SPEC: shin diameter 10.5-12 cm at 37 cm
    assert leg_radius_at(0.7) > leg_radius_at(0.37)       # thicker at thigh height


def test_many_people_vectorised_equals_one_by_one():
    rng = np.random.default_rng(3)
    n = 6
    v = rng.uniform(0.5, 1.6, n)
    hd = rng.uniform(-np.pi, np.pi, n)
    ph = rng.uniform(0, 1, n)
    vel = np.stack([v * np.cos(hd), v * np.sin(hd)], 1)
    hw = rng.uniform(0.06, 0.1, n)
    cf = rng.uniform(0.9, 1.1, n)
    gall = Gait(GaitParams(), np.zeros((n, 2)), vel, hd, hw, cf, ph, np.zeros(n, bool))
    ones = [Gait(GaitParams(), np.zeros((1, 2)), vel[i:i + 1], hd[i:i + 1], hw[i:i + 1], cf[i:i + 1], ph[i:i + 1],
                 np.zeros(1, bool)) for i in range(n)]
    for k in range(1, 150):
        c = vel * k * 0.02
        gall.update(0.02, c, vel)
        for i, g in enumerate(ones):
            g.update(0.02, c[i:i + 1], vel[i:i + 1])
    for i, g in enumerate(ones):
        np.testing.assert_allclose(gall.feet[i], g.feet[0], atol=1e-12)
        np.testing.assert_allclose(gall.legs[i], g.legs[0], atol=1e-12)
        np.testing.assert_allclose(gall.leg_velocity[i], g.leg_velocity[0], atol=1e-12)


# --- the shank at scanner height (REALISM.md "Legs at 37 cm") ------------------------------------------
def test_shank_circle_lies_on_the_knee_ankle_line_at_scanner_height():
    g = make(1.37, phase=0.1, n=1)
    p = GaitParams()
    pf, vf = straight(1.37)
    for k in range(1, 200):
        g.update(0.01, pf(0.01 * k), vf(0.01 * k))
        ankle, knee, hip = g.joints()
        H = g.body_height[0]
        np.testing.assert_allclose(np.linalg.norm(knee - ankle, axis=-1), p.shank_ratio * H, rtol=1e-12)
        # interpolate the knee-ankle line at 37 cm: that is the circle the laser sees
        u = (g.scan_height - ankle[..., 2]) / (knee[..., 2] - ankle[..., 2])
        on_line = ankle[..., :2] + u[..., None] * (knee[..., :2] - ankle[..., :2])
        np.testing.assert_allclose(g.legs, on_line, atol=1e-12)
        assert np.all((ankle[..., 2] < g.scan_height) & (g.scan_height < knee[..., 2] + 0.03))
        # the hip sits on the walking line of its leg, the planted ankle in stance on the floor point
        np.testing.assert_allclose(hip[0, :, 1], [0.08, -0.08], atol=1e-12)


def test_stance_shank_pivots_over_the_planted_foot_and_legs_stay_close():
    v = 1.37
    g = make(v, n=1)
    pf, vf = straight(v)
    t, legs, ph, vel = walk(g, pf, vf, 8.0, dt=0.005, shanks=True)
    _, feet, _, _ = walk(make(v, n=1), pf, vf, 8.0, dt=0.005)
    late = t > 2.0
    sep = np.linalg.norm(legs[:, 0, 0] - legs[:, 0, 1], axis=-1)[late]
    fsep = np.linalg.norm(feet[:, 0, 0] - feet[:, 0, 1], axis=-1)[late]
    # REALISM.md: the two shank centres at 37 cm are at most about 0.4-0.45 m apart at 1.4 m/s, against a
    # 0.72-0.76 m step between the feet
    assert 0.38 <= sep.max() <= 0.47
    assert 0.70 <= fsep.max() <= 0.78
    for leg in (0, 1):
        psi = (ph[:, 0] + 0.5 * leg) % 1.0
        early = late & (psi > 0.05) & (psi < 0.3)           # stance before heel-off: pivoting over the ankle
        ratio = vel[early, 0, leg, 0] / v
        assert 0.25 < ratio.mean() < 0.55                   # "roughly 0.4x" body speed at 37 cm
        swing = late & (psi > BETA + 0.02) & (psi < 0.98)
        assert 1.2 < vel[swing, 0, leg, 0].mean() / v < 2.6  # faster than the body, slower than the foot


def test_standing_person_sways_a_little_on_straight_legs():
    centre = np.array([[2.0, -1.0]])
    g = Gait(GaitParams(), centre, np.zeros((1, 2)), np.array([0.7]), np.array([0.1]), np.ones(1),
             np.array([0.4]), np.array([True]))
    _, legs, _, vel = walk(g, lambda t: centre, lambda t: np.zeros((1, 2)), 10.0, shanks=True)
    feet = g.feet[0]
    off = legs[:, 0] - feet[None]                       # the shins over the still feet
    a = GaitParams().sway_amplitude
    assert 0.5 * a < np.abs(off).max() <= math.sqrt(2) * a + 0.02   # sway plus a nearly vertical shank
    assert np.abs(off.std(axis=0)).max() > 0.2 * a                    # it does move
    d = legs[:, 0, 0] - legs[:, 0, 1]
    np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)   # both shins together


def test_the_scanner_sees_the_shank_within_the_target_radius_of_the_annotated_centre():
    """Issue 9's measure: of the beams whose centre ray hits a leg of a person walking faster than 0.6 m/s,
    at least 95 % lie within 0.35 m (the training target radius) of the annotated centre (it was 71.5 % with
    circles on the foot path). Presets hall, corridor and crossing, seeds 3-5, scans 20-120."""
    from crowdsim.env import make_world
    from detector.data.labels import AgentClass, Part
    from crowdsim.sensor.scanner import ScannerSpec

    spec = ScannerSpec().ideal()                        # the centre ray's labels and exact ranges
    hits = inside = 0
    for preset in ("hall", "corridor", "crossing"):
        for seed in (3, 4, 5):
            w = make_world(preset, spec, seed)
            for k in range(121):
                scan, gt = w.step()
                if k < 20:
                    continue
                fast = (gt.classes == AgentClass.PERSON) & (np.hypot(*gt.velocities.T) > 0.6)
                leg = np.isin(scan.beam_part, (int(Part.LEFT_LEG), int(Part.RIGHT_LEG)))
                leg &= np.isin(scan.beam_object, gt.ids[fast])
                if not leg.any():
                    continue
                owner = {int(a): i for i, a in enumerate(gt.ids)}
                c = gt.centers[[owner[int(a)] for a in scan.beam_object[leg]]]
                d = np.hypot(*(scan.points()[leg] - c).T)
                hits += int(leg.sum())
                inside += int((d <= 0.35).sum())
    assert hits > 20_000
    assert inside / hits >= 0.95, inside / hits
