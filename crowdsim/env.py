"""The Gymnasium environment ``crowdsim/Crowd-v0``: drive a robot through a crowd on 2D laser scans."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from crowdsim.sensor.ground_truth import GroundTruth
from crowdsim.sensor.scanner import ScannerSpec, get_scanner


def make_world(scenario: Any = "hall", scanner: str | Path | ScannerSpec = "drow", seed: int = 0,
               num_pedestrians: int | None = None):
    """A fresh :class:`~crowdsim.sim.world.World` for a scenario (name, file or object) and scanner (name, file or spec)."""
    from crowdsim.scenes.presets import resolve_scenario  # the world modules import pymunk: keep `import crowdsim` light
    from crowdsim.sim.world import World

    return World(resolve_scenario(scenario, seed, num_pedestrians), scanner=get_scanner(scanner), seed=seed)


@dataclass(frozen=True)
class RewardConfig:
    """The reward of :class:`CrowdEnv`, after CrowdNav (Chen et al., "Crowd-Robot Interaction", ICRA 2019).

    Per step (one delivered scan, ``dt`` = the scanner's scan period, 0.08 s for DROW):

    - ``progress * (d_prev - d_now)``: metres of distance to the goal gained (negative when moving away);
    - plus exactly one of, checked in this order:
      ``-collision_penalty`` if the robot touched a wall or a person's torso (terminates),
      ``+goal_reward`` if the robot centre is within ``goal_tolerance`` of the goal (terminates),
      ``-discomfort_penalty * (discomfort_distance - gap) * dt`` if the gap between the robot's edge and the
      nearest torso is below ``discomfort_distance`` (CrowdNav's 0.5 factor and 0.2 m, per second).
    """

    progress: float = 0.1
    goal_reward: float = 1.0
    collision_penalty: float = 0.25
    discomfort_distance: float = 0.2
    discomfort_penalty: float = 0.5
    goal_tolerance: float = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RewardConfig: field {f.name!r} = {v!r} must be a finite number")
        for name in ("collision_penalty", "discomfort_distance", "discomfort_penalty", "goal_tolerance"):
            if getattr(self, name) < 0:
                raise ValueError(f"RewardConfig: field {name!r} = {getattr(self, name)!r} must not be negative")
        if self.goal_tolerance <= 0:
            raise ValueError(f"RewardConfig: field 'goal_tolerance' = {self.goal_tolerance!r} must be positive")

    @classmethod
    def from_value(cls, value: "RewardConfig | Mapping[str, float] | None") -> "RewardConfig":
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            known = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - known)
            if unknown:
                raise ValueError(f"RewardConfig: unknown field(s) {unknown}; known fields: {sorted(known)}")
            return cls(**dict(value))
        raise ValueError(f"reward must be a RewardConfig, a mapping or None, got {type(value).__name__}: {value!r}")

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


class CrowdEnv(gym.Env):
    """
    ## Description

    A differential-drive robot crosses a crowd of two-legged pedestrians (people, walker and wheelchair
    users) and sees it only through a simulated 2D laser scanner at shin height (a SICK S300 as in the
    DROW dataset, by default). Each step delivers one scan (0.08 s of simulated time for the S300); the
    pedestrians move with the scenario's crowd model and react to the robot.

    ## Action Space

    `Box(-1, 1, (2,), float32)`: `(v, omega)` as fractions of the robot's `max_speed` (m/s, forward
    positive) and `max_turn_rate` (rad/s, counter-clockwise positive). Values outside [-1, 1] are clipped;
    the robot further limits its acceleration. A NaN or infinite action raises `ValueError`.

    ## Observation Space

    `Dict` of float32 Boxes, all with finite bounds:

    | key        | shape  | content                                                   | bounds                       |
    |------------|--------|-----------------------------------------------------------|------------------------------|
    | `scan`     | `(N,)` | ranges in metres, beam 0 rightmost; `no_return` = nothing | `[0, scanner.no_return]`     |
    | `velocity` | `(2,)` | the robot's actuated `(v, omega)` (after its limits)      | `+-(max_speed, max_turn_rate)` |
    | `goal`     | `(2,)` | the goal in the robot frame (x forward, y left), metres   | `+-goal_bound` (see below)   |

    `N` is the scanner's number of beams (450 for DROW). Values are clipped into the bounds. Preset layouts
    change size with the seed while the spaces cannot, so the goal bound is twice the diagonal of the map
    built with seed 0 at construction, rounded up to 10 m (`env.unwrapped.goal_bound`, 50 m for `hall`).

    ## Rewards

    CrowdNav-style (see :class:`RewardConfig`, whose defaults are): `0.1` per metre of progress toward the
    goal, plus `+1.0` on reaching the goal (within 0.3 m), `-0.25` on a collision, or, when the gap between
    the robot and the nearest person is under `0.2` m, `-0.5 * (0.2 - gap) * dt`.

    ## Starting State

    The scenario places the robot and the pedestrians. The goal is the first waypoint of the scenario
    robot's route (its `goal` or `waypoints`) that lies more than 1 m from the start (in the `hall` preset
    the next corner of its patrol ring); for scenarios whose robot is parked
    (no route: `empty`, `crossing`, `doorway`) it is a random free point at least 4 m from the start.
    Every `reset` draws a world seed from `self.np_random` and builds a fresh `World` (and, for a preset
    name, a fresh layout) from it, never a copy of old physics state, so `reset(seed=s)` reproduces an
    episode bit for bit, in any process.

    ## Episode End

    1. Termination: the robot reached its goal.
    2. Termination: the robot collided with a wall or a person (`info["collision"]`).
    3. Truncation: `episode_steps` steps (500 = 40 s for DROW).

    The registration also sets `max_episode_steps=500`, so `gymnasium.make` adds a `TimeLimit` wrapper
    that truncates at the same step. Whichever limit is lower wins; to lengthen episodes pass both:
    `gymnasium.make("crowdsim/Crowd-v0", episode_steps=1000, max_episode_steps=1000)`. The
    environment's own limit also holds without the wrapper (`CrowdEnv(...)` directly, or `.unwrapped`).

    ## Information

    `info` holds `ground_truth` (the scan's exact :class:`~crowdsim.sensor.ground_truth.GroundTruth`, laser
    frame), `time` (s), `distance_to_goal` (m), `min_distance_to_person` (m, robot edge to nearest torso),
    `collision` and `goal_reached` (bools), and `reward_terms` (the reward's four parts; zeros at reset).
    The current `World` is `env.unwrapped.world` (rebuilt on every reset), the goal (world frame)
    `env.unwrapped.goal`. `reset` takes no options.

    ## Rendering

    `render_mode="rgb_array"`: a top-down uint8 `(H, W, 3)` image of the last scan (numpy raster, no display;
    see :mod:`crowdsim.io.render`): walls and pillars, legs, walking aids, torsos faintly in class colours, the
    robot with its heading, the scan points coloured by what each beam hit, and the goal.
    `metadata["render_fps"]` is the DROW scan rate (12.5 Hz).

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import crowdsim
    >>> env = gym.make("crowdsim/Crowd-v0", scenario="hall", num_pedestrians=10, render_mode="rgb_array")
    >>> obs, info = env.reset(seed=0)
    >>> obs["scan"].shape
    (450,)

    ```

    | Parameter         | Type                          | Default  | Description                                                   |
    |-------------------|-------------------------------|----------|---------------------------------------------------------------|
    | `scenario`        | str, path or `Scenario`       | `"hall"` | a scenario preset name, a TOML/JSON scenario file or an object |
    | `scanner`         | str, path or `ScannerSpec`    | `"drow"` | a scanner preset name, a scanner TOML/JSON file or an object  |
    | `num_pedestrians` | int or None                   | `None`   | override the scenario's crowd size                            |
    | `episode_steps`   | int                           | `500`    | truncate after this many steps (scans)                        |
    | `render_mode`     | None or `"rgb_array"`         | `None`   | `"rgb_array"`: `render()` returns a top-down uint8 image      |
    | `reward`          | `RewardConfig`, dict or None  | `None`   | reward weights (see Rewards)                                  |
    | `render_size`     | int                           | `640`    | longest side of the rendered image, pixels                    |

    `gymnasium.make("crowdsim:crowdsim/Crowd-v0")` imports `crowdsim` itself, so it needs no prior import.

    ## Checking

    `gymnasium.utils.env_checker.check_env` passes with warnings as errors on the environment itself:
    `check_env(gymnasium.make("crowdsim/Crowd-v0").unwrapped)` (or `check_env(CrowdEnv())`), as Gymnasium
    recommends. On `gymnasium.make`'s wrapped environment it passes too, with one warning only, Gymnasium's
    own for every wrapped environment ("is different from the unwrapped version"); nothing of this
    environment's (both tested).

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12.5}
    MIN_GOAL_DISTANCE = 4.0   # m: a drawn goal (parked-robot scenarios) is at least this far from the start

    def __init__(self, scenario: Any = "hall", scanner: str | Path | ScannerSpec = "drow",
                 num_pedestrians: int | None = None, episode_steps: int = 500, render_mode: str | None = None,
                 reward: RewardConfig | Mapping[str, float] | None = None, render_size: int = 640) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: supported modes are {self.metadata['render_modes']} or None")
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
            raise ValueError(f"episode_steps = {episode_steps!r} must be a positive integer")
        if num_pedestrians is not None and (isinstance(num_pedestrians, bool)
                                            or not isinstance(num_pedestrians, (int, np.integer))
                                            or num_pedestrians < 0):
            raise ValueError(f"num_pedestrians = {num_pedestrians!r} must be a non-negative integer or None")
        if isinstance(render_size, bool) or not isinstance(render_size, (int, np.integer)) or render_size < 16:
            raise ValueError(f"render_size = {render_size!r} must be an integer of at least 16 pixels")
        self.render_mode = render_mode
        self.episode_steps = int(episode_steps)
        self.num_pedestrians = None if num_pedestrians is None else int(num_pedestrians)
        self.reward_config = RewardConfig.from_value(reward)
        self.scanner_spec: ScannerSpec = get_scanner(scanner)
        self.render_size = int(render_size)
        self._scenario_source = scenario
        # resolve once here so that a bad name or file fails at construction, not at the first reset
        probe = self._make_world(seed=0)
        robot = probe.robot
        self.max_speed = float(robot.max_speed)
        self.max_turn_rate = float(robot.max_turn_rate)
        xmin, ymin, xmax, ymax = (float(v) for v in probe.map.bounds)
        # Preset layouts vary in size with the seed (by less than a factor of 2), while the spaces must not:
        # twice the diagonal of the seed-0 map, rounded up to 10 m, bounds any goal offset (values are clipped).
        self.goal_bound = float(10.0 * math.ceil(2.0 * math.hypot(xmax - xmin, ymax - ymin) / 10.0))
        n = self.scanner_spec.num_beams
        self.observation_space = spaces.Dict({
            "scan": spaces.Box(0.0, self.scanner_spec.no_return, (n,), np.float32),
            "velocity": spaces.Box(np.array([-self.max_speed, -self.max_turn_rate], np.float32),
                                   np.array([self.max_speed, self.max_turn_rate], np.float32), (2,), np.float32),
            "goal": spaces.Box(-self.goal_bound, self.goal_bound, (2,), np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.world = None
        self.goal: np.ndarray | None = None
        self.steps = 0
        self._last: tuple[Any, GroundTruth] | None = None
        self._prev_distance = 0.0
        self._renderer = None

    def _make_world(self, seed: int):
        return make_world(self._scenario_source, self.scanner_spec, seed=seed, num_pedestrians=self.num_pedestrians)

    # --- gym API --------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        world_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.world = self._make_world(world_seed)
        self.goal = self._pick_goal()
        self.steps = 0
        scan, gt = self.world.sense()
        self._last = (scan, gt)
        self._prev_distance = self._distance_to_goal()
        terms = dict.fromkeys(("progress", "goal", "collision", "discomfort"), 0.0)
        return self._obs(scan), self._info(gt, collision=False, goal_reached=False, terms=terms)

    def step(self, action):
        if self.world is None:
            raise gym.error.ResetNeeded("CrowdEnv.step() called before reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action {action!r} must have shape (2,) = (v, omega) in [-1, 1], got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {action!r} is not finite: expected (v, omega) in [-1, 1]")
        a = np.clip(a, -1.0, 1.0)
        command = (float(a[0]) * self.max_speed, float(a[1]) * self.max_turn_rate)
        scan, gt = self.world.step(command)
        self._last = (scan, gt)
        self.steps += 1
        cfg = self.reward_config
        d = self._distance_to_goal()
        gap = float(self.world.min_distance_to_person())
        collision = bool(self.world.robot_collided)
        goal_reached = (not collision) and d <= cfg.goal_tolerance
        terms = {"progress": cfg.progress * (self._prev_distance - d), "goal": 0.0, "collision": 0.0,
                 "discomfort": 0.0}
        if collision:
            terms["collision"] = -cfg.collision_penalty
        elif goal_reached:
            terms["goal"] = cfg.goal_reward
        elif gap < cfg.discomfort_distance:
            terms["discomfort"] = -cfg.discomfort_penalty * (cfg.discomfort_distance - gap) * self.scanner_spec.scan_period
        self._prev_distance = d
        reward = float(sum(terms.values()))
        terminated = collision or goal_reached
        truncated = (not terminated) and self.steps >= self.episode_steps
        return self._obs(scan), reward, terminated, truncated, self._info(gt, collision, goal_reached, terms, gap)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("CrowdEnv.render() called without a render_mode; use render_mode='rgb_array'")
            return None
        if self.world is None or self._last is None:
            raise gym.error.ResetNeeded("CrowdEnv.render() called before reset()")
        from crowdsim.io.render import TopDownRenderer, scene_arrays

        scan, gt = self._last
        scene = scene_arrays(self.world, scan, gt)
        if self._renderer is None or not self._renderer.same_map(scene["segments"], scene["pillars"]):
            # the wall background is drawn once per map, not per frame
            self._renderer = TopDownRenderer(scene["bounds"], scene["segments"], scene["pillars"],
                                             max_size=self.render_size)
        return self._renderer.render(legs=scene["legs"], aids=scene["aids"], torsos=scene["torsos"],
                                     torso_classes=scene["torso_classes"], robot_pose=scene["robot_pose"],
                                     robot_radius=scene["robot_radius"], goal=self.goal,
                                     scan_xy=scene["scan_xy"], scan_parts=scene["scan_parts"])

    def close(self) -> None:
        self.world = None
        self._last = None
        self._renderer = None

    # --- helpers ------------------------------------------------------------------------------------------
    def _pick_goal(self) -> np.ndarray:
        """The episode's goal: the robot route's first waypoint more than 1 m from the start, or (parked robot,
        no such waypoint) a random free point at least MIN_GOAL_DISTANCE away, drawn from ``self.np_random``."""
        robot = self.world.robot
        start = np.asarray(robot.pose[:2], dtype=np.float64)
        for w in robot.waypoints:   # a patrol route may begin where the robot stands: skip such waypoints
            w = np.asarray(w, dtype=np.float64)
            if math.hypot(*(w - start)) > max(1.0, self.reward_config.goal_tolerance):
                return w.copy()
        m = self.world.map
        xmin, ymin, xmax, ymax = m.bounds
        clearance = robot.radius + 0.2
        cand = self.np_random.uniform((xmin, ymin), (xmax, ymax), size=(256, 2))
        ok = m.contains_point(cand, clearance=clearance) & (np.hypot(*(cand - start).T) >= self.MIN_GOAL_DISTANCE)
        if not ok.any():
            ok = m.contains_point(cand, clearance=clearance)
        if not ok.any():
            raise ValueError(f"scenario {self.world.scenario.name!r}: found no free point for the robot's goal")
        return cand[int(np.flatnonzero(ok)[0])].copy()

    def _distance_to_goal(self) -> float:
        pose = np.asarray(self.world.robot.pose, dtype=np.float64)
        g = self.goal
        return float(math.hypot(g[0] - pose[0], g[1] - pose[1]))

    def _obs(self, scan) -> dict[str, np.ndarray]:
        robot = self.world.robot
        pose = np.asarray(robot.pose, dtype=np.float64)
        dx, dy = self.goal - pose[:2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        goal_rel = np.array([c * dx + s * dy, -s * dx + c * dy])
        vel = np.asarray(robot.velocity, dtype=np.float64)
        return {
            "scan": np.clip(np.asarray(scan.ranges, dtype=np.float64), 0.0, self.scanner_spec.no_return).astype(np.float32),
            "velocity": np.clip(vel, [-self.max_speed, -self.max_turn_rate],
                                [self.max_speed, self.max_turn_rate]).astype(np.float32),
            "goal": np.clip(goal_rel, -self.goal_bound, self.goal_bound).astype(np.float32),
        }

    def _info(self, gt: GroundTruth, collision: bool, goal_reached: bool, terms: dict[str, float],
              gap: float | None = None) -> dict[str, Any]:
        if gap is None:
            gap = float(self.world.min_distance_to_person())
        return {"ground_truth": gt, "time": float(self.world.time), "distance_to_goal": self._distance_to_goal(),
                "min_distance_to_person": gap, "collision": bool(collision), "goal_reached": bool(goal_reached),
                "reward_terms": dict(terms)}
