"""Behaviour cloning from the reactive expert: the warm start before RL.

The actor learns the expert's actions (mean squared error on the action means), the critic the
discounted returns the expert earned, both on sequences so the GRU learns to carry state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .expert import Rollouts
from .network import ActiveCameraNet
from .progress import Progress


@dataclass
class BcFit:
    actor_mse: list[float]  # per epoch, training sequences
    critic_mse: list[float]
    held_out_actor_mse: float


def sequences(rollouts: Rollouts, length: int) -> list[tuple[int, int]]:
    """(first step, env) of every whole sequence of `length` steps."""
    steps, envs = rollouts.reward.shape
    return [(t, n) for t in range(0, steps - length + 1, length) for n in range(envs)]


def batch(
    rollouts: Rollouts, returns: np.ndarray, picks: list[tuple[int, int]], length: int
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
    """Observations (B, L, ...), starts (B, L), expert actions (B, L, 6), returns (B, L)."""

    def gather(a: np.ndarray) -> np.ndarray:
        return np.stack([a[t : t + length, n] for t, n in picks])

    obs = {
        "heatmap": torch.from_numpy(gather(rollouts.heatmap)).float().div_(255.0),
        "depth": torch.from_numpy(gather(rollouts.depth)).float().div_(255.0),
        "occupancy": torch.from_numpy(gather(rollouts.occupancy)).float(),
        "state": torch.from_numpy(gather(rollouts.state)),
    }
    starts = torch.from_numpy(gather(rollouts.starts))
    # A sequence starts from a zero hidden state, as an episode does.
    starts[:, 0] = True
    return (
        obs,
        starts,
        torch.from_numpy(gather(rollouts.expert)),
        torch.from_numpy(gather(returns)),
    )


def train(
    actor: ActiveCameraNet,
    critic: ActiveCameraNet,
    rollouts: Rollouts,
    epochs: int,
    gamma: float,
    length: int = 32,
    batch_size: int = 32,
    lr: float = 5e-4,
    seed: int = 0,
) -> BcFit:
    picks = sequences(rollouts, length)
    if len(picks) < 10:
        raise ValueError(
            f"{len(picks)} sequences of {length} steps: collect more rollouts (at least 10)"
        )
    rng = np.random.default_rng(seed)
    rng.shuffle(picks)
    held = picks[: max(len(picks) // 10, 1)]
    picks = picks[len(held) :]
    returns = rollouts.returns(gamma)
    trainable = [p for p in [*actor.parameters(), *critic.parameters()] if p.requires_grad]
    optimiser = torch.optim.Adam(trainable, lr=lr)
    batches = max(len(picks) // batch_size, 1)
    progress = Progress("behaviour cloning", epochs * batches)
    fit = BcFit([], [], float("nan"))
    for epoch in range(epochs):
        rng.shuffle(picks)
        actor_total = critic_total = 0.0
        for i in range(batches):
            obs, starts, expert, ret = batch(
                rollouts, returns, picks[i * batch_size : (i + 1) * batch_size], length
            )
            zeros = torch.zeros(starts.shape[0], actor.config.gru)
            means, _ = actor.unroll(obs, zeros, starts)
            values, _ = critic.unroll(obs, zeros, starts)
            actor_loss = F.mse_loss(means, expert)
            critic_loss = F.mse_loss(values.squeeze(-1), ret)
            optimiser.zero_grad()
            (actor_loss + 0.1 * critic_loss).backward()
            torch.nn.utils.clip_grad_norm_(trainable, 1.0)
            optimiser.step()
            actor_total += actor_loss.item()
            critic_total += critic_loss.item()
            progress.update(epoch * batches + i + 1, actor=actor_loss.item())
        fit.actor_mse.append(actor_total / batches)
        fit.critic_mse.append(critic_total / batches)
    progress.close()
    with torch.no_grad():
        obs, starts, expert, _ = batch(rollouts, returns, held, length)
        means, _ = actor.unroll(obs, torch.zeros(starts.shape[0], actor.config.gru), starts)
        fit.held_out_actor_mse = F.mse_loss(means, expert).item()
    return fit
