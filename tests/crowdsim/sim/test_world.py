"""The World: ground truth frames, beam labels, a person in front, aids, determinism and safety."""
import math

import numpy as np
import pytest

from detector.data.labels import NO_OBJECT, AgentClass, Part
from crowdsim.sensor.scanner import PRESETS
from crowdsim.scenes.presets import SCENARIO_PRESETS, make_scenario
from crowdsim.sim.scenario import MapSpec, PedestrianSpec, RobotSpec, Scenario
from crowdsim.sim.world import WHEEL_AXLE_X, WHEEL_Y, World

IDEAL = PRESETS["drow"].ideal()
STATIC = IDEAL.replace(time_skew=False)
OPEN = MapSpec(bounds=(-10.0, -10.0, 10.0, 10.0))


def rot(t):
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


def one_person(x, y, heading=0.0, cls=AgentClass.PERSON, robot=RobotSpec(start=(0.0, 0.0, 0.0)), scanner=STATIC,
               **kw):
    ped = PedestrianSpec(start=(x, y), standing=True, heading=heading, agent_class=cls, **kw)
    return World(Scenario(name="one", map=OPEN, pedestrians=(ped,), robot=robot), scanner=scanner)


def test_ground_truth_frames_and_beam_hits():
    w = World(make_scenario("hall", seed=2), seed=2)
    for _ in range(15):
        scan, gt = w.step()
    assert scan.time == gt.time == w.time == pytest.approx(15 * 0.08)
    pose = gt.scanner_pose
    np.testing.assert_allclose(pose, w.robot.scanner_pose, atol=0)
    R = rot(pose[2])
    # laser frame -> world reproduces centers_world; legs, velocities and headings likewise
    np.testing.assert_allclose(gt.centers @ R.T + pose[:2], gt.centers_world, atol=1e-12)
    np.testing.assert_allclose(gt.legs @ R.T + pose[:2], w.gait.legs, atol=1e-12)
    np.testing.assert_allclose(gt.velocities @ R.T, w.velocities, atol=1e-12)
    np.testing.assert_allclose(np.cos(gt.headings + pose[2]), np.cos(w.gait.heading), atol=1e-12)
    # persons are centred between their legs
    person = gt.classes == AgentClass.PERSON
    np.testing.assert_allclose(gt.centers[person], gt.legs[person].mean(axis=1), atol=1e-12)
    # beam_hits counts beam_object
    returned = gt.beam_return == 0
    for i, aid in enumerate(gt.ids):
        assert gt.beam_hits[i] == np.count_nonzero((gt.beam_object == aid) & returned)
    assert gt.beam_hits.sum() == np.count_nonzero((gt.beam_object != NO_OBJECT) & returned) > 0
    np.testing.assert_array_equal(returned, scan.ranges != w.scanner.no_return)
    np.testing.assert_array_equal(gt.beam_object, scan.beam_object)
    np.testing.assert_array_equal(gt.beam_part, scan.beam_part)
    # every beam labelled with an agent hit one of its legs or its aid
    hit = gt.beam_object != NO_OBJECT
    assert set(np.unique(gt.beam_part[hit])) <= {int(Part.LEFT_LEG), int(Part.RIGHT_LEG), int(Part.AID)}
    assert gt.ids.dtype == np.int64 and gt.classes.dtype == np.int8 and gt.beam_hits.dtype == np.int32


def test_person_straight_ahead_appears_at_phi_zero_with_the_right_range():
    # robot at the origin facing +x, laser 0.2 m ahead of the base: the person stands 3 m in front of the laser
    w = one_person(3.2, 0.0, heading=0.0)
    scan, gt = w.sense()
    r, phi = gt.polar()[0]
    # a standing person sways a little about where they stand (gait.py: postural sway, a few cm)
    assert r == pytest.approx(3.0, abs=0.03)
    assert phi == pytest.approx(0.0, abs=0.01)
    # the legs stand side by side across the beam: exact ranges follow from the ray-circle intersection
    hit = np.flatnonzero(scan.beam_object == 0)
    assert len(hit) >= 4
    ang = IDEAL.beam_angles()[hit]
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    part = scan.beam_part[hit]
    leg = np.where(part == int(Part.LEFT_LEG), 0, 1)
    c = gt.legs[0][leg]
    rad = gt.leg_radii[0][leg]
    b = np.einsum("nk,nk->n", d, c)
    expect = b - np.sqrt(b * b - np.einsum("nk,nk->n", c, c) + rad * rad)
    np.testing.assert_allclose(scan.exact_ranges[hit], expect, atol=1e-9)
    assert np.all(gt.legs[0][:, 0] == pytest.approx(3.0, abs=0.05))      # side by side at x = 3
    assert set(part) == {int(Part.LEFT_LEG), int(Part.RIGHT_LEG)}
    assert np.all(ang[part == int(Part.LEFT_LEG)] > 0)                   # the left leg is on the left
    assert abs(ang.mean()) < IDEAL.angle_increment * 2                   # symmetric about phi = 0


def test_robot_rotation_moves_the_person_in_the_laser_frame():
    w = one_person(0.2 + 3.0 * math.cos(0.5), 3.0 * math.sin(0.5), robot=RobotSpec(start=(0.0, 0.0, 0.0)))
    _, gt = w.sense()
    r, phi = gt.polar()[0]
    np.testing.assert_allclose([r, phi], [3.0, 0.5], atol=0.03)          # CCW positive, to the left
    # exactly: the world centre seen from the laser's pose
    x, y, th = gt.scanner_pose
    dx, dy = gt.centers_world[0] - (x, y)
    np.testing.assert_allclose([r, phi], [math.hypot(dx, dy), math.atan2(dy, dx) - th], atol=1e-12)


def test_walker_and_wheelchair_geometry():
    for cls in (AgentClass.WALKER, AgentClass.WHEELCHAIR):
        w = one_person(3.2, 0.0, heading=math.pi / 2, cls=cls)
        g = w.sweep_geometry()
        aid = g.circ_part == int(Part.AID)
        assert np.all(g.circ_object[aid] == 0)
        legs = (g.circ_part == int(Part.LEFT_LEG)) | (g.circ_part == int(Part.RIGHT_LEG))
        assert legs.sum() == 2
        _, gt = w.sense()
        np.testing.assert_allclose(gt.centers_world[0], [3.2, 0.0], atol=1e-12)   # footprint centre
        local = (g.circ_center[aid] - [3.2, 0.0]) @ rot(math.pi / 2)          # body frame (x forward)
        if cls == AgentClass.WALKER:
            assert aid.sum() == 4
            np.testing.assert_allclose(np.ptp(local[:, 0]), 0.65, atol=1e-9)
            np.testing.assert_allclose(np.ptp(local[:, 1]), 0.60, atol=1e-9)
            assert np.all(g.circ_radius[aid] == pytest.approx(0.015))
            # the user's legs are behind the front tubes, between the rear ones
            leg_local = (g.circ_center[legs] - [3.2, 0.0]) @ rot(math.pi / 2)
            assert np.all(leg_local[:, 0] < local[:, 0].max()) and np.all(np.abs(leg_local[:, 1]) < 0.3)
        else:
            wheel = np.abs(np.abs(local[:, 1]) - WHEEL_Y) < 1e-9
            assert wheel.sum() > 40
            for side in (1, -1):
                strip = local[wheel & (np.sign(local[:, 1]) == side)]
                length = np.ptp(strip[:, 0]) + 2 * 0.015
                np.testing.assert_allclose(length, 2 * math.sqrt(0.3 ** 2 - 0.07 ** 2) + 0.03, atol=1e-9)
                assert np.max(np.diff(np.sort(strip[:, 0]))) <= 0.02 + 1e-12     # no gaps in the strip
            # the laser sees the strip facing it as a flat line: the wheel plane is at x = 3.2 - 0.3 in the world
            scan, gt = w.sense()
            near = (scan.beam_object == 0) & (scan.beam_part == int(Part.AID))
            ang = IDEAL.beam_angles()[near]
            xs = scan.exact_ranges[near] * np.cos(ang) + 0.2
            ys = scan.exact_ranges[near] * np.sin(ang)
            half = math.sqrt(0.3 ** 2 - 0.07 ** 2)
            on_strip = np.abs(ys - WHEEL_AXLE_X) < half - 0.02   # the axle is behind the centre: world -y here
            assert on_strip.sum() >= 5
            # flat to the scallop depth of overlapping beads (r - sqrt(r^2 - (s/2)^2) = 3.8 mm)
            assert np.all(np.abs(xs[on_strip] - (3.2 - WHEEL_Y - 0.015)) < 0.004)


def test_time_advances_one_scan_period_per_step():
    w = World(make_scenario("empty", seed=0))
    for k in range(1, 6):
        scan, gt = w.step()
        assert w.time == pytest.approx(k * PRESETS["drow"].scan_period, abs=1e-15)
        assert scan.time == w.time
    # sense does not advance
    t = w.time
    w.sense()
    assert w.time == t


def test_determinism_same_seed_bitwise():
    def run(seed):
        w = World(make_scenario("crossing", seed=3), seed=seed)
        out = []
        for k in range(40):
            out.append(w.step(None if k % 2 else (0.3, 0.2)))
        return out

    a, b, c = run(7), run(7), run(8)
    for (sa, ga), (sb, gb) in zip(a, b):
        assert sa == sb and ga == gb
    assert any(not (sa == sc) for (sa, _), (sc, _) in zip(a, c))


def test_sensing_does_not_change_the_crowd():
    w1 = World(make_scenario("hall", seed=1), seed=1)
    w2 = World(make_scenario("hall", seed=1), seed=1)
    for _ in range(20):
        w1.step()
        w2.advance()
    assert np.array_equal(w1.positions, w2.positions) and np.array_equal(w1.gait.legs, w2.gait.legs)


def test_agent_snapshot_and_geometry_shapes():
    w = World(make_scenario("aisle", seed=0, num_pedestrians=20), seed=0)
    w.advance()
    s = w.agent_snapshot()
    P = w.num_agents
    assert s.ids.shape == (P,) and s.torso_centers.shape == (P, 2) and s.legs.shape == (P, 2, 2)
    assert s.leg_radii.shape == (P, 2) and s.torso_radius.shape == (P,)
    assert len(s.aid_centers) == len(s.aid_radii) == len(s.aid_owner)
    assert set(s.aid_owner.tolist()) == set(np.flatnonzero(s.classes != AgentClass.PERSON).tolist())
    g = w.sweep_geometry()
    K = len(w.map.circles)
    assert g.circ_center.shape[0] == K + 2 * P + len(s.aid_radii)
    np.testing.assert_array_equal(g.circ_object[K:K + 2 * P], np.repeat(np.arange(P), 2))
    # leg radii at 0.37 m: 0.05-0.08 m (bare shins 0.0525-0.06, plus trousers)
    assert np.all((s.leg_radii > 0.049) & (s.leg_radii < 0.085))


def test_min_distance_to_person():
    w = one_person(2.0, 1.0)
    assert w.min_distance_to_person() == pytest.approx(math.hypot(2.0, 1.0) - 0.25 - 0.3, abs=1e-12)


def test_bad_world_arguments():
    s = make_scenario("empty")
    with pytest.raises(ValueError, match="physics_dt"):
        World(s, physics_dt=0.5)
    with pytest.raises(ValueError, match="scenario"):
        World("hall")


@pytest.mark.parametrize("name", SCENARIO_PRESETS)
def test_safety_over_5000_physics_substeps(name):
    """5,000 physics sub-steps (1,250 scan steps of 4 x 20 ms): torsos never penetrate walls or each other by
    more than 6 cm, and the robot never crosses a wall. Checked after every scan step (vectorised distances).

    6 cm: chipmunk detects a contact after the position update, so two people closing head-on at up to
    2 x 1.3 x 1.34 m/s overlap by up to that speed x 20 ms before the solver separates them (typically < 1 cm).
    """
    w = World(make_scenario(name, seed=11), seed=11)
    P = w.num_agents
    iu = np.triu_indices(P, 1)
    worst_wall, worst_pair, worst_robot = np.inf, np.inf, np.inf
    moved = np.zeros(P)
    start = w.positions
    for _ in range(1250):
        w.advance()
        pos = w.positions
        worst_wall = min(worst_wall, float((w.map.distance_to_walls(pos) - w.radius).min()))
        assert w.map.contains_point(pos).all()
        if P > 1:
            d = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
            worst_pair = min(worst_pair, float((d - w.radius[:, None] - w.radius[None, :])[iu].min()))
        worst_robot = min(worst_robot, float(w.map.distance_to_walls(w.robot.pose[None, :2])[0] - w.robot.radius))
        assert w.map.contains_point(w.robot.pose[None, :2])[0]
        moved = np.maximum(moved, np.hypot(*(pos - start).T))
    assert worst_wall > -0.06, worst_wall
    assert worst_pair > -0.06, worst_pair
    assert worst_robot > -0.03, worst_robot
    # the crowd actually moved: every walking person covered ground
    walkers = np.array([not p.standing for p in w.scenario.pedestrians])
    assert np.all(moved[walkers] > 2.0)


def test_leg_reflectivity_can_be_set_and_the_laser_follows():
    from crowdsim.sensor.scanner import ScannerSpec
    w = one_person(3.2, 0.0, heading=0.0, scanner=ScannerSpec(noise_sigma=0.0))   # with the reflectivity limit
    scan, gt = w.sense()
    assert gt.beam_hits[0] >= 3                       # the person 3 m ahead is seen
    with pytest.raises(ValueError, match="leg_reflectivity"):
        w.leg_reflectivity = np.zeros((1, 2))
    w.leg_reflectivity = np.full((1, 2), 1e-4)        # far darker than any cloth: too dark at 3 m
    np.testing.assert_array_equal(w.leg_reflectivity, np.full((1, 2), 1e-4))
    scan, gt = w.sense()
    assert gt.beam_hits[0] == 0
