"""The robot: walls stop it, limits, controllers, scanner mount and odometry."""
import math

import numpy as np
import pytest

from crowdsim.sim.robot import OdometryNoise, compose, noisy_increment, relative
from crowdsim.sim.scenario import MapSpec, PedestrianSpec, RobotSpec, Scenario
from crowdsim.sim.world import World

ROOM = MapSpec(boundary=((-1.0, -3.0), (3.0, -3.0), (3.0, 3.0), (-1.0, 3.0)))


def world(robot=RobotSpec(), peds=(), **kw):
    return World(Scenario(name="t", map=ROOM, pedestrians=peds, robot=robot), **kw)


@pytest.mark.parametrize("vmax", [1.0, 3.0])
def test_full_speed_into_a_wall_stops_at_the_wall(vmax):
    w = world(RobotSpec(start=(0.0, 0.0, 0.0), max_speed=vmax, max_accel=20.0))
    xs, hit = [], []
    for _ in range(60):                     # 4.8 s at full speed toward x = 3
        w.advance((vmax, 0.0))
        xs.append(w.robot.pose[0])
        hit.append(w.robot_collided)
    xs = np.array(xs)
    limit = 3.0 - w.robot.radius
    # the first contact overshoots by less than one physics step of travel, then settles to the 2 mm slop
    assert xs.max() <= limit + 0.6 * vmax * w.physics_dt
    assert abs(xs[-1] - limit) < 0.003
    assert np.all(xs < 3.0)
    assert hit[-1] and not hit[0]
    assert w.map.contains_point(w.robot.pose[None, :2])[0]
    np.testing.assert_allclose(w.robot.velocity, [vmax, 0.0])   # still commanded, but blocked
    assert abs(w.robot.twist[0]) < 0.05


def test_speed_turn_and_acceleration_limits():
    w = world(RobotSpec(max_speed=0.8, max_turn_rate=1.0, max_accel=0.5, max_angular_accel=2.0))
    w.advance((5.0, -5.0))
    dt = w.physics_dt
    n = round(w.scanner.scan_period / dt)
    np.testing.assert_allclose(w.robot.velocity, [0.5 * dt * n, -2.0 * dt * n], atol=1e-12)
    for _ in range(40):
        w.advance((5.0, -5.0))
    np.testing.assert_allclose(w.robot.velocity, [0.8, -1.0])
    # the body turns at the commanded rate
    th0 = w.robot.pose[2]
    w.advance((0.0, -1.0))
    assert (w.robot.pose[2] - th0 + np.pi) % (2 * np.pi) - np.pi == pytest.approx(-1.0 * w.scanner.scan_period,
                                                                                  abs=1e-9)


def test_step_rejects_bad_commands():
    w = world()
    with pytest.raises(ValueError, match="command"):
        w.advance((float("nan"), 0.0))
    with pytest.raises(ValueError, match="command"):
        w.advance("fast")


def test_waypoint_controller_reaches_the_goal_and_parks():
    w = world(RobotSpec(start=(0.0, -2.0, math.pi), controller="waypoints", waypoints=((2.0, -2.0), (2.0, 2.0)),
                        loop=False))
    assert np.allclose(w.robot.goal, [2.0, -2.0])
    for _ in range(400):
        w.advance()
    assert w.robot.goal is None
    assert np.hypot(*(w.robot.pose[:2] - [2.0, 2.0])) < 0.35
    assert np.allclose(w.robot.velocity, 0.0, atol=1e-9)


def test_parked_robot_stays():
    w = world(RobotSpec(start=(1.0, 1.0, 0.3)))
    for _ in range(20):
        w.advance()
    np.testing.assert_allclose(w.robot.pose, [1.0, 1.0, 0.3], atol=1e-12)


def test_scanner_mount_and_twist():
    w = world(RobotSpec(start=(0.0, 0.0, 0.5), scanner_offset=(0.25, 0.05, 0.1), max_accel=20,
                        max_angular_accel=20))
    np.testing.assert_allclose(w.robot.scanner_pose, [0.25 * math.cos(0.5) - 0.05 * math.sin(0.5),
                                                      0.25 * math.sin(0.5) + 0.05 * math.cos(0.5), 0.6], atol=1e-12)
    for _ in range(3):
        w.advance((0.5, 0.8))
    p0, tw = w.robot.scanner_pose, w.robot.scanner_twist
    w.advance((0.5, 0.8))
    p1 = w.robot.scanner_pose
    fd = (p1 - p0) / w.scanner.scan_period
    np.testing.assert_allclose(tw, fd, rtol=0.05, atol=1e-3)


def test_odometry_without_noise_is_the_true_pose():
    w = world(RobotSpec(start=(0.0, 0.0, 0.0)))
    for k in range(60):
        w.advance((0.6, 0.5 * math.sin(k / 10)))
        assert np.array_equal(w.robot.odometry, w.robot.pose)
    _, gt = w.sense()
    assert np.array_equal(gt.odom_pose, gt.scanner_pose)


def test_odometry_noise_statistics():
    """Drift grows as documented: along-track sigma_per_metre * sqrt(D), heading sigma_per_radian * sqrt(A)."""
    noise = OdometryNoise(sigma_per_metre=0.05, sigma_per_radian=0.03)
    rng = np.random.default_rng(0)
    runs, steps = 4000, 50
    # straight 4 m
    est = np.zeros((runs, 3))
    inc = np.tile([4.0 / steps, 0.0, 0.0], (runs, 1))
    for _ in range(steps):
        est = compose(est, noisy_increment(inc, noise, rng))
    err = est[:, 0] - 4.0
    assert abs(err.mean()) < 3 * 0.05 * 2 / math.sqrt(runs)
    assert np.std(err) == pytest.approx(0.05 * math.sqrt(4.0), rel=0.05)
    np.testing.assert_array_equal(est[:, 1:], 0.0)      # no heading noise from driving when not asked
    # turning on the spot, 2 pi
    est = np.zeros((runs, 3))
    inc = np.tile([0.0, 0.0, 2 * math.pi / steps], (runs, 1))
    for _ in range(steps):
        est = compose(est, noisy_increment(inc, noise, rng))
    herr = (est[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.std(herr) == pytest.approx(0.03 * math.sqrt(2 * math.pi), rel=0.05)
    np.testing.assert_array_equal(est[:, :2], 0.0)


def test_odometry_noise_in_the_world_is_seeded():
    noise = OdometryNoise(sigma_per_metre=0.05, sigma_per_radian=0.05)
    runs = []
    for seed in (5, 5, 6):
        w = world(RobotSpec(start=(0.0, -2.0, 0.0)), seed=seed, odometry_noise=noise)
        for _ in range(30):
            w.advance((0.8, 0.3))
        runs.append((w.robot.odometry.copy(), w.robot.pose.copy()))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert not np.array_equal(runs[0][0], runs[2][0])
    assert np.array_equal(runs[0][1], runs[2][1])                  # noise never changes the true motion
    assert 1e-4 < np.linalg.norm(runs[0][0][:2] - runs[0][1][:2]) < 0.5


def test_relative_and_compose_are_inverse():
    rng = np.random.default_rng(1)
    a = rng.uniform(-3, 3, (20, 3))
    b = rng.uniform(-3, 3, (20, 3))
    np.testing.assert_allclose(compose(a, relative(a, b))[:, :2], b[:, :2], atol=1e-12)
    d = (compose(a, relative(a, b))[:, 2] - b[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_robot_pushing_into_a_person_is_a_collision_and_they_do_not_overlap():
    # a person standing against the far wall: they back off from the robot, then have nowhere to go
    peds = (PedestrianSpec(start=(2.3, 0.0), standing=True, heading=0.0),)
    w = world(RobotSpec(start=(0.0, 0.0, 0.0)), peds=peds)
    assert w.min_distance_to_person() == pytest.approx(2.3 - 0.25 - 0.3, abs=1e-12)
    collided = False
    for _ in range(80):
        w.advance((0.6, 0.0))
        collided |= w.robot_collided
        assert w.min_distance_to_person() > -0.03
        assert w.positions[0, 0] < 3.0 - 0.25 + 0.03        # not pushed through the wall
    assert collided
