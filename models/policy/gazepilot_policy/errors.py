"""How far a cloned actor is from the expert on the states it flies into itself, value by value.

    python -m gazepilot_policy.errors [--weights export/weights.pt] [--envs 16] [--steps 120]

The actor (its mean action) flies `--envs` environments for `--steps` steps (`expert.collect`
with it as the pilot, seed `--seed`, the recipe's `[env]`); the expert labels every state.
Prints each action value's mean square error against the labels and the labels' variance
(POLICY.md's table of per-value errors).
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np
import torch

from . import expert
from .envsettings import EnvSettings
from .evaluate import actor_pilot
from .network import ActiveCameraNet, from_weights

HERE = Path(__file__).resolve().parent.parent
VALUES = ["velocity forward", "velocity right", "velocity down", "yaw rate", "camera pitch",
          "camera yaw"]  # fmt: skip


def errors(
    actor: ActiveCameraNet, envs: int, steps: int, seed: int, threads: int, settings: EnvSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Each action value's mean square error of `actor` against the expert's labels on the
    actor's own states, and the labels' variance."""
    pilot = actor_pilot(actor, envs)
    flown: list[np.ndarray] = []

    def recorded(obs: dict[str, np.ndarray], starts: np.ndarray) -> np.ndarray:
        action = pilot(obs, starts)
        flown.append(action.copy())
        return action

    rollouts = expert.collect(envs, steps, seed, threads, 0.0, pilot=recorded, settings=settings)
    actions = np.stack(flown).reshape(-1, len(VALUES))
    labels = rollouts.expert.reshape(-1, len(VALUES))
    return ((actions - labels) ** 2).mean(0), labels.var(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, default=HERE / "export" / "weights.pt")
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=424242)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    weights = torch.load(args.weights, weights_only=False)
    actor, _ = from_weights(weights)
    recipe = tomllib.loads((HERE / "recipe.toml").read_text())
    settings = EnvSettings.from_table(recipe.get("env", {}))
    mse, variance = errors(actor, args.envs, args.steps, args.seed, args.threads, settings)
    for name, e, v in zip(VALUES, mse, variance, strict=True):
        print(f"{name}: mean square error {e:.4f} (labels' variance {v:.4f})")


if __name__ == "__main__":
    main()
