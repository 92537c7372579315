"""Rollouts of the reactive expert, kept for the depth autoencoder and for behaviour cloning.

Images are stored as bytes (1/255 steps, as the env's [0, 1] values allow) so that a few hundred
episodes fit in memory. Arrays are time-major: (steps, envs, ...).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from gazepilot_env import GazepilotVectorEnv

from .envsettings import EnvSettings
from .progress import Progress


@dataclass
class Rollouts:
    heatmap: np.ndarray  # (T, N, 54, 96) uint8
    depth: np.ndarray  # (T, N, 54, 96) uint8
    occupancy: np.ndarray  # (T, N, 64, 64) uint8
    state: np.ndarray  # (T, N, 10) float32
    expert: np.ndarray  # (T, N, 6) float32: the expert's action (the label)
    reward: np.ndarray  # (T, N) float32
    starts: np.ndarray  # (T, N) bool: an episode begins at this step
    done: np.ndarray  # (T, N) bool: an episode ended with this step
    success: np.ndarray  # (T, N) bool, where done

    @property
    def steps(self) -> int:
        return int(self.reward.size)

    def returns(self, gamma: float) -> np.ndarray:
        """Discounted returns from each step to its episode's end (0 beyond the rollout)."""
        out = np.zeros_like(self.reward)
        running = np.zeros(self.reward.shape[1], np.float32)
        for t in range(self.reward.shape[0] - 1, -1, -1):
            running = self.reward[t] + gamma * running * ~self.done[t]
            out[t] = running
        return out


def _bytes(x: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def collect(
    envs: int,
    steps: int,
    seed: int,
    threads: int,
    action_noise: float,
    world: str = "random",
    pilot: Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray] | None = None,
    settings: EnvSettings = EnvSettings(),
) -> Rollouts:
    """Flies the expert in `envs` environments for `steps` steps each. The flown action is the
    expert's plus Gaussian noise of `action_noise` (so the data shows how to recover from
    small mistakes), or with `pilot`, what `pilot(observations, starts)` flies (DAgger: the
    learner's own states); the label is always the clean expert action."""
    if envs < 1 or steps < 1:
        raise ValueError(f"envs {envs} and steps {steps}: expected at least 1 each")
    if action_noise < 0:
        raise ValueError(f"action_noise {action_noise}: expected at least 0")
    rng = np.random.default_rng(seed)
    env = GazepilotVectorEnv(envs, seed=seed, threads=threads, world=world, **settings.kwargs())
    obs, _ = env.reset()
    shape = (steps, envs)
    out = Rollouts(
        heatmap=np.zeros((*shape, *obs["heatmap"].shape[1:]), np.uint8),
        depth=np.zeros((*shape, *obs["depth"].shape[1:]), np.uint8),
        occupancy=np.zeros((*shape, *obs["occupancy"].shape[1:]), np.uint8),
        state=np.zeros((*shape, obs["state"].shape[1]), np.float32),
        expert=np.zeros((*shape, 6), np.float32),
        reward=np.zeros(shape, np.float32),
        starts=np.zeros(shape, np.bool_),
        done=np.zeros(shape, np.bool_),
        success=np.zeros(shape, np.bool_),
    )
    starts = np.ones(envs, np.bool_)
    progress = Progress("expert rollouts" if pilot is None else "learner rollouts", steps)
    for t in range(steps):
        out.heatmap[t] = _bytes(obs["heatmap"])
        out.depth[t] = _bytes(obs["depth"])
        out.occupancy[t] = _bytes(obs["occupancy"])
        out.state[t] = obs["state"]
        out.starts[t] = starts
        expert = env.expert_actions()
        out.expert[t] = expert
        if pilot is None:
            flown = np.clip(expert + rng.normal(0.0, action_noise, expert.shape), -1.0, 1.0)
        else:
            flown = np.clip(pilot(obs, starts), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(flown.astype(np.float32))
        out.reward[t] = reward
        out.done[t] = terminated | truncated
        out.success[t] = info["success"]
        starts = out.done[t].copy()
        progress.update(t + 1)
    progress.close()
    return out
