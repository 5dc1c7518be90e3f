"""The Gymnasium environment crowdsim/Crowd-v0 against a real World (short episodes, few pedestrians)."""
from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import crowdsim  # noqa: F401  (registers crowdsim/Crowd-v0)
from crowdsim.env import CrowdEnv, RewardConfig, make_world
from crowdsim.scenes.presets import resolve_scenario
from crowdsim.sensor.ground_truth import GroundTruth
from crowdsim.sensor.scanner import PRESETS

ENV_ID = "crowdsim/Crowd-v0"
SMALL = dict(num_pedestrians=3)


def _scan_digest(seed: int, steps: int, action=(0.5, 0.2)) -> str:
    env = gym.make(ENV_ID, **SMALL)
    obs, _ = env.reset(seed=seed)
    h = hashlib.sha256(obs["scan"].tobytes())
    for _ in range(steps):
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
        h.update(obs["scan"].tobytes())
    return h.hexdigest()


def test_registered_on_import_with_time_limit():
    assert ENV_ID in gym.registry
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "crowdsim.env:CrowdEnv"
    assert spec.max_episode_steps == 500
    env = gym.make(ENV_ID, **SMALL)
    assert isinstance(env.unwrapped, CrowdEnv)
    assert env.unwrapped.episode_steps == 500
    assert CrowdEnv.metadata == {"render_modes": ["rgb_array"], "render_fps": 12.5}


def test_make_import_free_form_in_a_fresh_process():
    code = ("import sys, gymnasium as gym\n"
            "assert 'crowdsim' not in sys.modules\n"
            "env = gym.make('crowdsim:crowdsim/Crowd-v0', num_pedestrians=2)\n"
            "obs, info = env.reset(seed=0)\n"
            "print(type(env.unwrapped).__name__, obs['scan'].shape[0])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["CrowdEnv", "450"]


def test_check_env_passes_without_any_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID, **SMALL).unwrapped)


def test_spaces_are_finite_float32_and_observations_inside():
    env = gym.make(ENV_ID, **SMALL).unwrapped
    spec = PRESETS["drow"]
    assert env.action_space == spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert set(env.observation_space.spaces) == {"scan", "velocity", "goal"}
    for key, box in env.observation_space.spaces.items():
        assert box.dtype == np.float32, key
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high)), key
    scan_box = env.observation_space["scan"]
    assert scan_box.shape == (spec.num_beams,)
    assert scan_box.low.min() == 0.0 and scan_box.high.max() == np.float32(spec.no_return)
    vel = env.observation_space["velocity"]
    np.testing.assert_array_equal(vel.high, np.float32([env.max_speed, env.max_turn_rate]))
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        assert obs in env.observation_space
        obs, *_ = env.step(env.action_space.sample())
    assert obs in env.observation_space


def test_action_scaled_to_robot_limits_and_goal_in_robot_frame():
    env = CrowdEnv(num_pedestrians=0, episode_steps=100)
    obs, info = env.reset(seed=0)
    robot = env.world.robot
    assert info["distance_to_goal"] > 1.0
    # the goal in the robot frame, rotated back, is the goal in the world
    x, y, th = robot.pose
    gx = x + math.cos(th) * obs["goal"][0] - math.sin(th) * obs["goal"][1]
    gy = y + math.sin(th) * obs["goal"][0] + math.cos(th) * obs["goal"][1]
    np.testing.assert_allclose([gx, gy], env.goal, atol=1e-5)
    # the acceleration limit lets the robot reach the command within 1 s; afterwards it is exact
    for _ in range(15):
        obs, _, term, trunc, _ = env.step(np.float32([0.5, -0.25]))
        assert not term and not trunc
    np.testing.assert_array_equal(robot.velocity, [0.5 * robot.max_speed, -0.25 * robot.max_turn_rate])
    np.testing.assert_array_equal(obs["velocity"], np.float32([0.5 * robot.max_speed, -0.25 * robot.max_turn_rate]))
    # out-of-range actions are clipped to the limits
    for _ in range(40):
        env.step(np.float32([3.0, 0.0]))
    assert robot.velocity[0] == robot.max_speed


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_with_the_value(bad):
    env = CrowdEnv(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not finite") as e:
        env.step(np.array([0.1, bad], dtype=np.float32))
    assert str(bad) in str(e.value) or repr(np.float32(bad)) in str(e.value)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_step_before_reset_and_bad_arguments():
    env = CrowdEnv(**SMALL)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="unknown scenario 'nowhere'"):
        CrowdEnv(scenario="nowhere")
    with pytest.raises(ValueError, match="render_mode"):
        CrowdEnv(render_mode="human")
    with pytest.raises(ValueError, match="episode_steps"):
        CrowdEnv(episode_steps=0)
    with pytest.raises(ValueError, match="unknown field"):
        CrowdEnv(reward={"goal_bonus": 3.0})
    with pytest.raises(ValueError, match="goal_tolerance"):
        RewardConfig(goal_tolerance=0.0)
    with pytest.raises(ValueError, match="scanner"):
        CrowdEnv(scanner="no_such_lidar")


def test_info_holds_the_scans_ground_truth_fresh_every_call():
    env = CrowdEnv(**SMALL)
    obs0, info0 = env.reset(seed=4)
    obs1, _, _, _, info1 = env.step(np.float32([0.3, 0.0]))
    for info in (info0, info1):
        gt = info["ground_truth"]
        assert isinstance(gt, GroundTruth)
        assert gt.beam_part.shape == (450,)
        assert gt.num_agents == 3
    assert info0["ground_truth"].time == 0.0
    assert info1["ground_truth"].time == pytest.approx(0.08) and info1["time"] == info1["ground_truth"].time
    assert obs0["scan"] is not obs1["scan"] and not np.shares_memory(obs0["scan"], obs1["scan"])
    # the observed scan is the world's scan of that step, as float32
    env2 = CrowdEnv(**SMALL)
    env2.reset(seed=4)
    assert env2._last[1] == info0["ground_truth"]            # GroundTruth == compares every array
    np.testing.assert_array_equal(obs0["scan"], np.float32(env2._last[0].ranges))


def test_reset_with_a_seed_reproduces_scans_bit_for_bit():
    a = _scan_digest(11, 25)
    assert a == _scan_digest(11, 25)
    assert a != _scan_digest(12, 25)


def test_reset_reproduces_in_another_process():
    here = _scan_digest(5, 20)
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from test_env import _scan_digest\n"
            "print(_scan_digest(5, 20))\n") % os.path.dirname(__file__)
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == here


def test_reset_rebuilds_the_world_from_a_drawn_seed():
    env = CrowdEnv(**SMALL)
    env.reset(seed=0)
    w0 = env.world
    env.step(np.float32([1.0, 0.0]))
    env.reset(seed=0)
    assert env.world is not w0 and env.world.time == 0.0
    # the world seed comes from np_random: seeding the env with s reproduces the same world seed
    seed_a = env.world.seed
    env.reset(seed=0)
    assert env.world.seed == seed_a
    env.reset()                                              # unseeded: continues np_random
    assert env.world.seed != seed_a


def test_truncation_at_episode_steps_and_time_limit_wrapper():
    env = CrowdEnv(num_pedestrians=0, episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    # the registration's TimeLimit truncates too; the lower of the two limits wins
    wrapped = gym.make(ENV_ID, num_pedestrians=0, episode_steps=1000, max_episode_steps=3)
    wrapped.reset(seed=0)
    flags = [wrapped.step(np.zeros(2, np.float32))[2:4] for _ in range(3)]
    assert flags == [(False, False)] * 2 + [(False, True)]


def _drive_to(env: CrowdEnv, obs, target_away: bool = False, max_steps: int = 500):
    """A proportional controller on the observation: toward the goal, or (target_away) straight away from it."""
    total, terms = 0.0, []
    for _ in range(max_steps):
        gx, gy = obs["goal"]
        bearing = math.atan2(gy, gx)
        if target_away:
            bearing = math.atan2(-gy, -gx)
        w = np.clip(2.0 * bearing / env.max_turn_rate, -1, 1)
        v = 1.0 if abs(bearing) < 0.3 else 0.0
        obs, r, term, trunc, info = env.step(np.float32([v, w]))
        total += r
        terms.append(info)
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
        if term or trunc:
            return total, info, term, terms
    raise AssertionError("episode did not end")


def test_goal_reached_terminates_with_bonus_and_progress_sums_up():
    env = CrowdEnv(num_pedestrians=0)
    obs, info0 = env.reset(seed=0)
    d0 = info0["distance_to_goal"]
    total, info, term, infos = _drive_to(env, obs)
    cfg = env.reward_config
    assert term and info["goal_reached"] and not info["collision"]
    assert info["reward_terms"]["goal"] == cfg.goal_reward
    assert info["distance_to_goal"] <= cfg.goal_tolerance
    progress = sum(i["reward_terms"]["progress"] for i in infos)
    assert progress == pytest.approx(cfg.progress * (d0 - info["distance_to_goal"]), rel=1e-9)
    assert total == pytest.approx(progress + cfg.goal_reward, rel=1e-9)


def test_collision_with_a_wall_terminates_with_the_penalty():
    env = CrowdEnv(num_pedestrians=0, reward={"collision_penalty": 2.0})
    obs, _ = env.reset(seed=0)
    _, info, term, _ = _drive_to(env, obs, target_away=True)
    assert term and info["collision"] and not info["goal_reached"]
    assert info["reward_terms"]["collision"] == -2.0
    assert info["reward_terms"]["goal"] == 0.0 and info["reward_terms"]["discomfort"] == 0.0


def test_discomfort_penalty_follows_the_gap_to_people():
    # a robot driving down a busy corridor at half speed passes people closer than the comfort distance
    env = CrowdEnv(scenario="corridor", num_pedestrians=12, episode_steps=150)
    cfg = env.reward_config
    obs, _ = env.reset(seed=2)
    seen = 0
    for _ in range(150):
        bearing = math.atan2(obs["goal"][1], obs["goal"][0])
        action = np.float32([0.5 if abs(bearing) < 0.3 else 0.0, np.clip(2 * bearing / env.max_turn_rate, -1, 1)])
        obs, r, term, trunc, info = env.step(action)
        gap = info["min_distance_to_person"]
        assert gap == env.world.min_distance_to_person()
        close = gap < cfg.discomfort_distance
        want = -cfg.discomfort_penalty * (cfg.discomfort_distance - gap) * 0.08 if close else 0.0
        if not info["collision"] and not info["goal_reached"]:
            assert info["reward_terms"]["discomfort"] == pytest.approx(want, abs=1e-15)
            seen += close
        if term or trunc:
            break
    assert seen > 0


def test_parked_robot_scenarios_get_a_drawn_goal():
    env = CrowdEnv(scenario="crossing", num_pedestrians=2)
    _, info = env.reset(seed=1)
    assert info["distance_to_goal"] >= CrowdEnv.MIN_GOAL_DISTANCE
    assert env.world.map.contains_point(env.goal, clearance=env.world.robot.radius)[0]
    g = env.goal.copy()
    env.reset(seed=1)
    np.testing.assert_array_equal(env.goal, g)


def test_scenario_objects_files_and_scanner_presets():
    scn = resolve_scenario("corridor", seed=3, num_pedestrians=2)
    env = CrowdEnv(scenario=scn, scanner="s300_full", episode_steps=3)
    obs, info = env.reset(seed=0)
    assert obs["scan"].shape == (541,) and info["ground_truth"].num_agents == 2
    env = CrowdEnv(scenario=scn, num_pedestrians=1)
    assert env.reset(seed=0)[1]["ground_truth"].num_agents == 1
    w = make_world("hall", "drow", seed=7, num_pedestrians=2)
    assert w.num_agents == 2 and w.scenario.name == "hall"


def test_make_vec_async_resets_and_steps():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="async", num_pedestrians=2)
    try:
        obs, infos = envs.reset(seed=[1, 2])
        assert obs["scan"].shape == (2, 450) and obs["scan"].dtype == np.float32
        assert infos["_ground_truth"].all()
        assert all(isinstance(g, GroundTruth) for g in infos["ground_truth"])
        for _ in range(3):
            obs, rew, term, trunc, infos = envs.step(np.zeros((2, 2), np.float32))
        assert rew.shape == (2,) and infos["ground_truth"].shape == (2,)
        assert [g.time for g in infos["ground_truth"]] == pytest.approx([0.24, 0.24])
        assert not np.array_equal(obs["scan"][0], obs["scan"][1])     # different seeds, different worlds
    finally:
        envs.close()
