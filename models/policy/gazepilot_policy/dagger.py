"""DAgger: the cloned actor flies, the reactive expert labels the states it flew into, and the
actor and the critic are cloned again on everything gathered so far.

Plain cloning shows the actor only the states the (noisy) expert visits; once the actor drifts
from them it meets states no label covers, and crashes there. Here the labels follow the actor.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import bc, expert
from .envsettings import EnvSettings
from .evaluate import actor_pilot
from .network import ActiveCameraNet


@dataclass(frozen=True)
class DaggerConfig:
    iterations: int = 4
    envs: int = 64
    steps: int = 300
    epochs: int = 2
    seed: int = 300000


@dataclass
class DaggerRound:
    steps: int  # learner steps gathered in this round
    success: float  # of the episodes the learner ended in this round
    # The actor against the expert's labels on this round's states: before it learned them (how
    # far it had drifted), and after the round's cloning.
    mse_before: float
    mse_after: float


def train(
    actor: ActiveCameraNet,
    critic: ActiveCameraNet,
    config: DaggerConfig,
    gamma: float,
    bc_settings: dict,
    threads: int,
    data: list[expert.Rollouts] | None = None,
    settings: EnvSettings = EnvSettings(),
) -> list[DaggerRound]:
    """`config.iterations` rounds of flying the actor and cloning again; `data` (the expert's
    rollouts, if at hand) is kept in the aggregate."""
    if config.iterations < 0 or config.envs < 1 or config.steps < bc_settings["sequence"]:
        raise ValueError(
            f"{config}: expected iterations >= 0, envs >= 1 and steps at least the sequence "
            f"length {bc_settings['sequence']}"
        )
    data = list(data or [])
    rounds = []
    for i in range(config.iterations):
        flown = expert.collect(
            config.envs,
            config.steps,
            config.seed + i,
            threads,
            0.0,
            pilot=actor_pilot(actor, config.envs),
            settings=settings,
        )
        ended = max(int(flown.done.sum()), 1)
        before = bc.actor_mse(actor, [flown], bc_settings["sequence"])
        data.append(flown)
        actor.train()
        critic.train()
        bc.train(
            actor,
            critic,
            data,
            config.epochs,
            gamma,
            bc_settings["sequence"],
            bc_settings["batch"],
            bc_settings["lr"],
            seed=i,
            action_weights=bc_settings.get("action_weights"),
        )
        rounds.append(
            DaggerRound(
                steps=flown.steps,
                success=float(flown.success.sum()) / ended,
                mse_before=before,
                mse_after=bc.actor_mse(actor, [flown], bc_settings["sequence"]),
            )
        )
        r = rounds[-1]
        print(
            f"dagger round {i + 1}: learner reached the goal in {r.success:.0%} of its episodes; "
            f"action MSE on its states {r.mse_before:.4f} before, {r.mse_after:.4f} after cloning"
        )
    return rounds
