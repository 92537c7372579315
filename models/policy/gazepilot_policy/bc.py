"""Behaviour cloning from the reactive expert: the warm start before RL.

The actor learns the expert's actions (mean squared error on the action means; with the network's
``camera_bins``, cross-entropy on the camera's angles: the expert's nearest), the critic the
discounted returns the expert earned, both on sequences so the GRU learns to carry state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .expert import Rollouts
from .network import ACTION_DIM, BODY_DIM, ActiveCameraNet, angle_bins, channels_last
from .progress import Progress


@dataclass
class BcFit:
    actor_mse: list[float]  # per epoch, training sequences (weighted by the action weights)
    critic_mse: list[float]
    held_out_actor_mse: float


def sequences(sets: list[Rollouts], length: int) -> list[tuple[int, int, int]]:
    """(set, first step, env) of every whole sequence of `length` steps in each set."""
    return [
        (k, t, n)
        for k, r in enumerate(sets)
        for t in range(0, r.reward.shape[0] - length + 1, length)
        for n in range(r.reward.shape[1])
    ]


def batch(
    sets: list[Rollouts],
    returns: list[np.ndarray] | None,
    picks: list[tuple[int, int, int]],
    length: int,
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Observations (B, L, ...), starts (B, L), expert actions (B, L, 6), returns (B, L) (None
    without `returns`)."""

    def gather(arrays: list[np.ndarray]) -> np.ndarray:
        return np.stack([arrays[k][t : t + length, n] for k, t, n in picks])

    def field(name: str) -> np.ndarray:
        return gather([getattr(r, name) for r in sets])

    obs = {
        "heatmap": torch.from_numpy(field("heatmap")).float().div_(255.0),
        "depth": torch.from_numpy(field("depth")).float().div_(255.0),
        "occupancy": torch.from_numpy(field("occupancy")).float().div_(255.0),
        "state": torch.from_numpy(field("state")),
    }
    starts = torch.from_numpy(field("starts"))
    # A sequence starts from a zero hidden state, as an episode does.
    starts[:, 0] = True
    ret = None if returns is None else torch.from_numpy(gather(returns))
    return obs, starts, torch.from_numpy(field("expert")), ret


def train(
    actor: ActiveCameraNet,
    critic: ActiveCameraNet,
    rollouts: Rollouts | list[Rollouts],
    epochs: int,
    gamma: float,
    length: int = 32,
    batch_size: int = 32,
    lr: float = 5e-4,
    seed: int = 0,
    action_weights: list[float] | None = None,
) -> BcFit:
    """Clones the labels of `rollouts` (one set, or several: DAgger's rounds) into the actor and
    the returns into the critic; a tenth of the sequences is held out. `action_weights` (one per
    action value, default all 1) weigh each value's squared error in the actor's loss."""
    weights = _action_weights(action_weights)
    sets = rollouts if isinstance(rollouts, list) else [rollouts]
    picks = sequences(sets, length)
    if len(picks) < 10:
        raise ValueError(
            f"{len(picks)} sequences of {length} steps: collect more rollouts (at least 10)"
        )
    channels_last(actor, critic)
    rng = np.random.default_rng(seed)
    rng.shuffle(picks)
    held = picks[: max(len(picks) // 10, 1)]
    picks = picks[len(held) :]
    returns = [r.returns(gamma) for r in sets]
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
                sets, returns, picks[i * batch_size : (i + 1) * batch_size], length
            )
            zeros = torch.zeros(starts.shape[0], actor.config.gru)
            hiddens, _ = actor.unroll_hidden(obs, zeros, starts)
            values, _ = critic.unroll(obs, zeros, starts)
            actor_loss = actor_loss_of(actor, hiddens, expert, weights)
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
    fit.held_out_actor_mse = actor_mse(actor, sets, length, held)
    return fit


def actor_loss_of(
    actor: ActiveCameraNet, hiddens: torch.Tensor, expert: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """The actor's loss on its GRU outputs (..., gru) against the expert's actions (..., 6): the
    weighted squared error of each value, averaged; with ``camera_bins`` the camera's two are
    the weighted cross-entropy of the expert's nearest angle instead."""
    if actor.config.camera_bins is None:
        return ((actor.output(hiddens) - expert).square() * weights).mean()
    body, pitch, yaw = actor.split_head(actor.head(hiddens))
    terms = (torch.tanh(body) - expert[..., :BODY_DIM]).square() * weights[:BODY_DIM]
    loss = terms.sum(-1).mean()
    for k, logits in ((BODY_DIM, pitch), (BODY_DIM + 1, yaw)):
        target = angle_bins(expert[..., k], logits.shape[-1])
        loss = loss + weights[k] * F.cross_entropy(
            logits.reshape(-1, logits.shape[-1]), target.reshape(-1)
        )
    return loss / ACTION_DIM


def _action_weights(weights: list[float] | None) -> torch.Tensor:
    if weights is None:
        return torch.ones(ACTION_DIM)
    if len(weights) != ACTION_DIM or not all(w >= 0 for w in weights) or sum(weights) == 0:
        raise ValueError(
            f"action_weights {weights}: expected {ACTION_DIM} values of at least 0, not all 0"
        )
    return torch.tensor(weights, dtype=torch.float32)


def actor_mse(
    actor: ActiveCameraNet,
    sets: list[Rollouts],
    length: int,
    picks: list[tuple[int, int, int]] | None = None,
) -> float:
    """The mean squared error of the actor's actions against the labels, over `picks` (default:
    every whole sequence of `sets`), each sequence from a zero hidden state."""
    picks = sequences(sets, length) if picks is None else picks
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(picks), 64):
            obs, starts, expert, _ = batch(sets, None, picks[i : i + 64], length)
            means, _ = actor.unroll(obs, torch.zeros(starts.shape[0], actor.config.gru), starts)
            total += F.mse_loss(means, expert, reduction="sum").item()
    return total / (len(picks) * length * ACTION_DIM)
