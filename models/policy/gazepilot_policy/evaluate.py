"""The learned actor flown deterministically (its mean action) through whole episodes of the
training env, next to the reactive expert on the same seeds."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from gazepilot_env import GazepilotVectorEnv

from .baseline import fly_episodes
from .envsettings import EnvSettings
from .network import ActiveCameraNet


def actor_pilot(
    actor: ActiveCameraNet, envs: int
) -> Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]:
    """`act(observations, starts)` for `envs` environments: the actor's mean action, its GRU
    state carried from step to step and started over where an episode began."""
    actor = actor.eval()
    hidden = torch.zeros(envs, actor.config.gru)

    def act(obs: dict[str, np.ndarray], starts: np.ndarray) -> np.ndarray:
        nonlocal hidden
        # A finished episode restarts in the same step: its GRU state starts over too.
        hidden = torch.where(torch.from_numpy(starts)[:, None], torch.zeros_like(hidden), hidden)
        t = {k: torch.from_numpy(v) for k, v in obs.items()}
        with torch.no_grad():
            action, hidden = actor.step(t, hidden)
        return action.numpy()

    return act


def evaluate(
    actor: ActiveCameraNet,
    episodes: int,
    seed: int,
    threads: int = 2,
    envs: int = 10,
    settings: EnvSettings = EnvSettings(),
) -> dict[str, dict[str, float]]:
    """Success, collision rate, mean return and mean h over `episodes`, learned and expert."""
    if episodes < 1:
        raise ValueError(f"episodes {episodes}: expected at least 1")
    env = GazepilotVectorEnv(envs, seed=seed, threads=threads, **settings.kwargs())
    result = {"learned": fly_episodes(env, episodes, actor_pilot(actor, envs))}
    expert_env = GazepilotVectorEnv(envs, seed=seed, threads=threads, **settings.kwargs())
    result["expert"] = fly_episodes(
        expert_env, episodes, lambda _obs, _starts: expert_env.expert_actions()
    )
    return result
