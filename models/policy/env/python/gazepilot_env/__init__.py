"""gazepilot's policy training environment as gymnasium environments.

The simulation runs in Rust (``gazepilot::sim::training``): the runtime's own observation
builder and action shaper, procedural rooms drawn from each episode's seed, the paper's reward.
Stepping releases the GIL and writes into arrays allocated once.

- ``GazepilotVectorEnv(num_envs, seed=0, threads=1, world="random")``: a ``gymnasium.vector.VectorEnv`` that
  resets an ended episode in the same step (``AutoresetMode.SAME_STEP``): the returned
  observation is then the next episode's first; ``info["success"]`` says whether the ended one
  arrived at its goal (an arrival sets ``terminated``), ``info["collision"]`` whether the
  vehicle hit something in this step (the flight goes on, as in ``gazepilot sim``, unless
  ``end_on_collision=True``), ``info["heatmap_reward"]`` is the reward's h term alone. The final observation itself is not
  returned. ``new_voxel`` and ``new_fixation_voxel`` pay an exploration term per voxel mapped
  for the first time in the episode (0 by default, as the paper's reward), and
  ``occupancy_memory_frames`` lets the occupancy grid remember obstacles over that many
  frames (by default the embedded sim config's, none); ``map=False`` flies without the
  volumetric map (by default the sim config's: on, the occupancy grid cut from what the camera
  has seen, the expert's exploring gaze and planner on it); ``map_ray_stride`` casts every
  n-th depth cell of each row and column into it (default the sim config's, every cell);
  ``expert_heading_offset_deg`` is how far the expert's exploring gaze may turn the body off
  its course (default the sim config's ``[policy.reactive] max_heading_offset_deg``).
  ``information_gain`` and ``unknown_near`` weigh the predecessor's information term: the gain
  in the map's known fraction (its weight there: 100) and the unseen share of the space within
  a metre of the vehicle (0 by default, the paper's reward). ``safety_filter`` passes every
  action's velocity through the runtime's braking and contact guard, as ``[policy]
  safety_filter`` shields a learned policy in flight (default the sim config's: on).
  ``camera_limits_deg`` is the
  gimbal's (pitch, yaw) range the env flies. The returned arrays are the env's own buffers, overwritten by the next call: copy
  what you keep.
- ``GazepilotEnv(seed=0)``: one environment as a ``gymnasium.Env`` (no autoreset), for
  ``gymnasium.utils.env_checker.check_env`` and for looking at single episodes.

``expert_actions()`` gives the reactive policy's actions for the current observations, for
behaviour cloning and as the baseline.

Observations are dicts: ``heatmap`` and ``depth`` (54 x 96, in [0, 1]), ``occupancy`` (2 x 64 x 64,
rows forward, columns right: 1 where occupied, then the fraction of each cell the map has seen) and ``state`` (10: the goal, which is the route's
waypoint 2 m ahead as in ``gazepilot sim``, and the velocity in the yaw-only vehicle frame,
roll, pitch, camera pitch and camera yaw). Actions are 6 values in [-1, 1]: velocity forward,
right and down, yaw rate, camera pitch, camera yaw, scaled to the policy's limits.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._native import VecEnv

__all__ = ["GazepilotEnv", "GazepilotVectorEnv", "VecEnv"]

EPISODE_STEPS = 150
# What each state value can reach: the goal within a room (m), the velocity (m/s), four angles.
STATE_BOUND = np.array([50.0] * 3 + [10.0] * 3 + [np.pi] * 4, np.float32)


def _single_spaces(native: VecEnv) -> tuple[spaces.Dict, spaces.Box]:
    rows, cols = native.image_shape
    forward, right = native.occupancy_shape
    observation = spaces.Dict(
        {
            "heatmap": spaces.Box(0.0, 1.0, (rows, cols), np.float32),
            "depth": spaces.Box(0.0, 1.0, (rows, cols), np.float32),
            "occupancy": spaces.Box(
                0.0, 1.0, (VecEnv.occupancy_channels, forward, right), np.float32
            ),
            "state": spaces.Box(-STATE_BOUND, STATE_BOUND, dtype=np.float32),
        }
    )
    action = spaces.Box(-1.0, 1.0, (VecEnv.action_dim,), np.float32)
    return observation, action


class _Buffers:
    """The arrays the native env fills, allocated once; it reads them by attribute name."""

    def __init__(self, native: VecEnv) -> None:
        n = native.num_envs
        rows, cols = native.image_shape
        forward, right = native.occupancy_shape
        self.heatmap = np.zeros((n, rows, cols), np.float32)
        self.depth = np.zeros((n, rows, cols), np.float32)
        self.occupancy = np.zeros((n, VecEnv.occupancy_channels, forward, right), np.float32)
        self.state = np.zeros((n, VecEnv.state_dim), np.float32)
        self.reward = np.zeros(n, np.float32)
        self.heatmap_reward = np.zeros(n, np.float32)
        self.terminated = np.zeros(n, np.bool_)
        self.truncated = np.zeros(n, np.bool_)
        self.success = np.zeros(n, np.bool_)
        self.collided = np.zeros(n, np.bool_)

    def observation(self) -> dict[str, np.ndarray]:
        return {
            "heatmap": self.heatmap,
            "depth": self.depth,
            "occupancy": self.occupancy,
            "state": self.state,
        }


class GazepilotVectorEnv(VectorEnv):
    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        threads: int = 1,
        episode_steps: int = EPISODE_STEPS,
        world: str = "random",
        end_on_collision: bool | None = None,
        new_voxel: float | None = None,
        new_fixation_voxel: float | None = None,
        occupancy_memory_frames: int | None = None,
        map: bool | None = None,
        map_ray_stride: int | None = None,
        expert_heading_offset_deg: float | None = None,
        information_gain: float | None = None,
        unknown_near: float | None = None,
        safety_filter: bool | None = None,
    ) -> None:
        self._settings = {
            "threads": threads,
            "episode_steps": episode_steps,
            "world": world,
            "end_on_collision": end_on_collision,
            "new_voxel": new_voxel,
            "new_fixation_voxel": new_fixation_voxel,
            "occupancy_memory_frames": occupancy_memory_frames,
            "map": map,
            "map_ray_stride": map_ray_stride,
            "expert_heading_offset_deg": expert_heading_offset_deg,
            "information_gain": information_gain,
            "unknown_near": unknown_near,
            "safety_filter": safety_filter,
        }
        self._native = VecEnv(num_envs, seed, **self._settings)
        self._buffers = _Buffers(self._native)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _single_spaces(self._native)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None:
            self._native = VecEnv(self.num_envs, seed, **self._settings)
        self._native.reset(self._buffers)
        return self._buffers.observation(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.ascontiguousarray(actions, dtype=np.float32)
        self._native.step(actions, self._buffers)
        b = self._buffers
        info = {"success": b.success, "collision": b.collided, "heatmap_reward": b.heatmap_reward}
        return b.observation(), b.reward, b.terminated, b.truncated, info

    @property
    def camera_limits_deg(self) -> tuple[float, float]:
        """(pitch, yaw): the gimbal's range the env flies, degrees either way of centre."""
        pitch, yaw = self._native.camera_limits_deg
        return float(pitch), float(yaw)

    def expert_actions(self) -> np.ndarray:
        """The reactive policy's actions for the current observations, (num_envs, 6) in [-1, 1]
        (behaviour cloning, the baseline). Call it every step to follow it: it remembers where
        it looked."""
        out = np.zeros((self.num_envs, VecEnv.action_dim), np.float32)
        self._native.expert_actions(out)
        return out


class GazepilotEnv(gym.Env):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, seed: int = 0, episode_steps: int = EPISODE_STEPS) -> None:
        self._episode_steps = episode_steps
        self._native = VecEnv(1, seed, 1, episode_steps, autoreset=False)
        self._buffers = _Buffers(self._native)
        self.observation_space, self.action_space = _single_spaces(self._native)

    def _observation(self) -> dict[str, np.ndarray]:
        return {k: v[0].copy() for k, v in self._buffers.observation().items()}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._native = VecEnv(1, seed, 1, self._episode_steps, autoreset=False)
        self._native.reset(self._buffers)
        return self._observation(), {}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        actions = np.ascontiguousarray(np.reshape(action, (1, -1)), dtype=np.float32)
        self._native.step(actions, self._buffers)
        b = self._buffers
        return (
            self._observation(),
            float(b.reward[0]),
            bool(b.terminated[0]),
            bool(b.truncated[0]),
            {
                "success": bool(b.success[0]),
                "collision": bool(b.collided[0]),
                "heatmap_reward": float(b.heatmap_reward[0]),
            },
        )
