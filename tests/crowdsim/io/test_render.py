"""Top-down numpy rendering: env rgb_array, render_scene from a World or (geometry, scan, gt), PNG output."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

from crowdsim.env import CrowdEnv, make_world
from detector.data.labels import Part
from crowdsim.io.render import (GOAL_COLOR, PART_COLORS, ROBOT_COLOR, WALL_COLOR, TopDownRenderer, laser_to_world,
                             part_colors, render_scene, save_png, scene_arrays)
from crowdsim.sensor.measurement import SweepGeometry
from closed_forms import beam_points_world


@pytest.fixture(scope="module")
def world_scan():
    w = make_world("hall", seed=1, num_pedestrians=8)
    for _ in range(12):
        scan, gt = w.step((0.3, 1.0))                  # (v, omega): the scanner turns, its frame is not the world's
    assert abs(gt.scanner_pose[2]) > 0.2
    return w, scan, gt


def _px(img, renderer, xy):
    c, r = np.rint(renderer.to_px(np.asarray(xy, dtype=np.float64))).astype(int)
    return tuple(int(v) for v in img[r, c])


def test_env_rgb_array_render():
    env = CrowdEnv(num_pedestrians=4, render_mode="rgb_array", render_size=320)
    with pytest.raises(gym.error.ResetNeeded):
        env.render()                                   # before reset
    env.reset(seed=0)
    a = env.render()
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3 and max(a.shape[:2]) == 320
    for _ in range(5):
        env.step(np.float32([1.0, 0.3]))
    b = env.render()
    assert b.shape == a.shape and not np.array_equal(a, b)     # the robot and people moved
    assert env._renderer is not None and env._renderer.background is not b   # background reused, frame fresh
    with pytest.warns(UserWarning, match="render_mode"):
        assert CrowdEnv(num_pedestrians=1).render() is None    # no render_mode


def test_render_scene_from_a_world_draws_every_layer(world_scan, tmp_path):
    w, scan, gt = world_scan
    scene = scene_arrays(w, scan, gt)
    r = TopDownRenderer(scene["bounds"], scene["segments"], scene["pillars"], px_per_m=25.0)
    img = render_scene(w, scan, gt, renderer=r)
    assert img.shape == (r.height, r.width, 3)
    # walls: the midpoint of every map segment is wall-coloured in the background
    mids = w.map.segments.mean(axis=1)
    for m in mids:
        assert _px(r.background, r, m) == WALL_COLOR
    # pillars: their centres
    for c in w.map.circles:
        assert _px(r.background, r, c[:2]) == WALL_COLOR
    # the robot body colour next to its centre (the heading line starts at the centre)
    x, y, th = w.robot.pose
    side = (x - 0.5 * w.robot.radius * np.sin(th), y + 0.5 * w.robot.radius * np.cos(th))
    assert _px(img, r, side) == ROBOT_COLOR
    # every returned beam's point is drawn in its part's colour (points are drawn last)
    pts = beam_points_world(scan.ranges, scan.beam_angles, gt.scanner_pose)     # written independently
    drawn = {int(p) for p in np.unique(scan.beam_part) if p != Part.NOTHING}
    assert {int(Part.WALL), int(Part.LEFT_LEG), int(Part.RIGHT_LEG)} <= drawn
    returned = scan.ranges != w.scanner.no_return               # dark or glancing surfaces return nothing
    assert returned.mean() > 0.5
    colours = np.array([_px(img, r, p) for p in pts[returned]])
    want = part_colors(scan.beam_part[returned])
    match = np.all(colours == want, axis=1)
    # a point can be overdrawn by a neighbouring beam's point of another part; nearly all keep their colour
    assert match.mean() > 0.95
    for p in drawn:
        assert np.any(np.all(img.reshape(-1, 3) == PART_COLORS[p], axis=1)), Part(p).name
    # PNG round trip
    out = render_scene(w, scan, gt, path=tmp_path / "scene.png", renderer=r)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "scene.png").convert("RGB")), out)


def test_laser_to_world_hand_computed_points():
    # the laser frame: x forward, y left; the pose (x, y, theta) turns it by theta, then moves it to (x, y)
    pts = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, -1.0]])
    np.testing.assert_allclose(laser_to_world(pts, (0.0, 0.0, 0.0)), pts, atol=1e-15)
    np.testing.assert_allclose(laser_to_world(pts, (1.0, 2.0, np.pi / 2)),       # facing +y: forward is +y
                               [[1.0, 3.0], [0.0, 2.0], [2.0, 4.0]], atol=1e-12)
    np.testing.assert_allclose(laser_to_world(pts, (0.0, 0.0, np.pi)), -pts, atol=1e-12)
    np.testing.assert_allclose(laser_to_world(pts, (-1.0, 0.5, -np.pi / 2)),     # facing -y: left is +x
                               [[-1.0, -0.5], [0.0, 0.5], [-2.0, -1.5]], atol=1e-12)
    s = np.sqrt(0.5)
    np.testing.assert_allclose(laser_to_world([[np.sqrt(2.0), 0.0], [0.0, 2.0]], (3.0, -1.0, np.pi / 4)),
                               [[4.0, 0.0], [3.0 - 2 * s, -1.0 + 2 * s]], atol=1e-12)
    assert laser_to_world(np.zeros((0, 2)), (1.0, 2.0, 3.0)).shape == (0, 2)
    # and a scan's points: laser_to_world(scan.points()) is the polar form r (cos, sin)(theta + angle)
    rng = np.random.default_rng(0)
    ranges, angles = rng.uniform(0.1, 30.0, 50), rng.uniform(-np.pi, np.pi, 50)
    pose = (2.5, -4.0, 2.2)
    laser = np.stack([ranges * np.cos(angles), ranges * np.sin(angles)], axis=1)
    np.testing.assert_allclose(laser_to_world(laser, pose), beam_points_world(ranges, angles, pose), atol=1e-12)


def test_render_scene_from_geometry_scan_and_gt(world_scan):
    w, scan, gt = world_scan
    geom = w.sweep_geometry()
    img = render_scene((geom, scan, gt), max_size=300)
    assert img.dtype == np.uint8 and max(img.shape[:2]) == 300
    assert np.any(np.all(img.reshape(-1, 3) == WALL_COLOR, axis=1))
    with pytest.raises(ValueError, match="tuple"):
        render_scene((geom, scan))


def test_hand_built_geometry_exact_pixels():
    # one wall from (0, 0) to (4, 0), one leg at (2, 1), the scanner at (2, 3) looking down, no scan
    g = SweepGeometry.build(seg_a=[[0.0, 0.0]], seg_b=[[4.0, 0.0]], circ_center=[[2.0, 1.0]], circ_radius=[0.1],
                            circ_object=[0], circ_part=[int(Part.LEFT_LEG)], scanner_pose=(2.0, 3.0, -np.pi / 2))
    sc = scene_arrays((g, None, None))
    assert sc["bounds"] == (0.0, 0.0, 4.0, 3.0)
    r = TopDownRenderer(sc["bounds"], sc["segments"], sc["pillars"], px_per_m=10.0, margin=0.5)
    assert (r.width, r.height) == (51, 41)
    img = r.render(legs=sc["legs"], robot_pose=sc["robot_pose"], goal=np.array([3.5, 2.5]))
    assert _px(img, r, (1.0, 0.0)) == WALL_COLOR
    assert _px(img, r, (1.0, 0.5)) != WALL_COLOR
    assert _px(img, r, (2.0, 1.0)) != _px(r.background, r, (2.0, 1.0))       # the leg
    assert _px(img, r, (2.2, 3.0)) == ROBOT_COLOR
    assert GOAL_COLOR in {tuple(int(v) for v in p) for p in img.reshape(-1, 3)}
    with pytest.raises(ValueError, match="bounds"):
        TopDownRenderer((0, 0, 0, 1), sc["segments"])


def test_save_png_rejects_bad_images_and_folders(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        save_png(tmp_path / "x.png", np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="cannot write"):
        save_png(tmp_path / "no" / "x.png", np.zeros((4, 4, 3), np.uint8))
