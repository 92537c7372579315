"""RL with skrl's recurrent PPO (``PPO_RNN``) on the warm-started actor and critic.

skrl is the learner because its models are plain torch modules we write ourselves: the paper's
multi-encoder GRU network plugs in as it is, and ``PPO_RNN`` trains it on sequences with the
hidden states it stored during the rollout. rsl-rl's recurrent actor-critic takes flat vectors
into its own MLP and RNN; Sample Factory pins numpy < 2 and gymnasium < 1.

The loop around the agent is ours (it is skrl's trainer loop, plus a wall-time budget, episode
statistics and checkpoints that resume). Under torchrun it runs on every process with its own
environments (``distributed``: import that module, and call its ``setup()``, before this one).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
import torch
from gazepilot_env import GazepilotVectorEnv
from gymnasium import spaces
from gymnasium.vector import VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from skrl.agents.torch.ppo import PPO_CFG, PPO_RNN
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.utils.spaces.torch import unflatten_tensorized_space

from .distributed import Rank, any_rank
from .envsettings import EnvSettings
from .network import ActiveCameraNet, channels_last
from .progress import Progress


@dataclass(frozen=True)
class PpoConfig:
    """The predecessor's settings (rollout 32, recurrence 32, 4 epochs x 4 minibatches, lr 1e-4,
    gamma 0.98, lambda 0.95, clip 0.2); `envs` x `rollout` is the batch (2048 there)."""

    envs: int = 64
    threads: int = 2
    rollout: int = 32
    sequence_length: int = 32
    epochs: int = 4
    minibatches: int = 4
    lr: float = 1e-4
    gamma: float = 0.98
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy: float = 0.0
    initial_log_std: float = -1.6
    # One trunk (encoders, MLP, GRU) for the actor and the critic, the critic a value head on the
    # actor's GRU (the predecessor's shared actor-critic): a minibatch runs the trunk once
    # instead of twice. The value head starts from the warm-started critic's.
    shared_trunk: bool = False


class _Recurrent:
    """What the actor and the critic share: observations unflattened, the GRU stepped or
    unrolled over skrl's sequences (resetting where an episode ended)."""

    net: ActiveCameraNet
    observation_space: gymnasium.Space
    sequence_length: int
    num_envs: int
    training: bool

    def get_specification(self) -> dict[str, Any]:
        return {
            "rnn": {
                "sequence_length": self.sequence_length,
                "sizes": [(1, self.num_envs, self.net.config.gru)],
            }
        }

    def reduce_parameters(self) -> None:
        """Averages the gradients across torchrun's processes: skrl's own flattens them with
        `view`, which channel-last convolution gradients (`channels_last`) refuse."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        torch.distributed.all_reduce(flat, op=torch.distributed.ReduceOp.SUM)
        flat /= torch.distributed.get_world_size()
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].reshape(g.shape))
            offset += g.numel()

    def run(self, inputs: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        hiddens, h = self.trunk(inputs)
        return self.net.output(hiddens), h

    def trunk(self, inputs: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """The GRU's output at every step (batch, gru) and its state after the last."""
        obs = unflatten_tensorized_space(self.observation_space, inputs["observations"])
        hidden = inputs["rnn"][0]
        if not self.training:
            h = self.net.gru(self.net.features_of(obs), hidden[0])
            return h, h.unsqueeze(0)
        length = self.sequence_length
        seq = {k: v.reshape(-1, length, *v.shape[1:]) for k, v in obs.items()}
        # The stored state before each step; the sequence starts from its first.
        h0 = hidden.reshape(1, -1, length, hidden.shape[-1])[0, :, 0, :]
        ended = inputs["terminated"].reshape(-1, length) | inputs["truncated"].reshape(-1, length)
        starts = torch.zeros_like(ended)
        starts[:, 1:] = ended[:, :-1]
        hiddens, h = self.net.unroll_hidden(seq, h0, starts)
        return hiddens.reshape(-1, hiddens.shape[-1]), h.unsqueeze(0)


class Actor(_Recurrent, GaussianMixin, Model):
    def __init__(self, net, observation_space, action_space, num_envs, sequence_length, log_std):
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device="cpu"
        )
        GaussianMixin.__init__(self, clip_actions=True, clip_log_std=True, role="policy")
        self.net, self.num_envs, self.sequence_length = net, num_envs, sequence_length
        self.log_std = torch.nn.Parameter(torch.full((net.out_dim,), log_std))

    def compute(self, inputs, role=""):
        out, h = self.run(inputs)
        return out, {"log_std": self.log_std, "rnn": [h]}


class Critic(_Recurrent, DeterministicMixin, Model):
    def __init__(self, net, observation_space, action_space, num_envs, sequence_length):
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device="cpu"
        )
        DeterministicMixin.__init__(self, clip_actions=False, role="value")
        self.net, self.num_envs, self.sequence_length = net, num_envs, sequence_length

    def compute(self, inputs, role=""):
        out, h = self.run(inputs)
        return out, {"rnn": [h]}


class SharedActorCritic(_Recurrent, GaussianMixin, DeterministicMixin, Model):
    """The actor's network with a value head on its GRU: skrl's shared model (``policy`` and
    ``value`` the same object). skrl asks for the action and then for the value of the same
    observations, in the rollout and in every minibatch; the trunk's output of the first is kept
    for the second, so the trunk runs, and is backpropagated, once."""

    def __init__(
        self, net, value_head, observation_space, action_space, num_envs, sequence_length, log_std
    ):
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device="cpu"
        )
        GaussianMixin.__init__(self, clip_actions=True, clip_log_std=True, role="policy")
        DeterministicMixin.__init__(self, clip_actions=False, role="value")
        self.net, self.num_envs, self.sequence_length = net, num_envs, sequence_length
        self.value_head = value_head
        self.log_std = torch.nn.Parameter(torch.full((net.out_dim,), log_std))
        self._kept: tuple[Any, Any, torch.Tensor, torch.Tensor] | None = None

    def act(self, inputs, *, role=""):
        if role == "policy":
            return GaussianMixin.act(self, inputs, role=role)
        return DeterministicMixin.act(self, inputs, role=role)

    def compute(self, inputs, role=""):
        kept = self._kept
        self._kept = None
        if role == "value" and kept is not None:
            observations, rnn, hiddens, h = kept
            if observations is inputs["observations"] and rnn is inputs["rnn"][0]:
                return self.value_head(hiddens), {"rnn": [h]}
        hiddens, h = self.trunk(inputs)
        if role == "value":
            return self.value_head(hiddens), {"rnn": [h]}
        self._kept = (inputs["observations"], inputs["rnn"][0], hiddens, h)
        return self.net.output(hiddens), {"log_std": self.log_std, "rnn": [h]}


# Episode figures are means over the last this many episodes: the envs start together, so the
# episodes that end within one update come in waves (early crashes, then the time-outs).
EPISODE_WINDOW = 200


@dataclass
class Curves:
    """Per update: env steps so far, and the mean return, success and collision rates and mean h
    of the last EPISODE_WINDOW episodes; episodes ended so far; the agent's losses."""

    steps: list[int] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    episode_return: list[float] = field(default_factory=list)
    success: list[float] = field(default_factory=list)
    collisions: list[float] = field(default_factory=list)
    heatmap_reward: list[float] = field(default_factory=list)
    policy_loss: list[float] = field(default_factory=list)
    value_loss: list[float] = field(default_factory=list)


class DepthCodes(VectorWrapper):
    """Hands out the frozen depth encoder's features (``depth_code``) in place of each depth
    image, computed once as the env steps: the rollout's actor and critic and every epoch of an
    update then read 64 numbers instead of encoding a 54x96 image again (measured, a fifth of
    an update's time). The encoder is frozen, so the code is what the networks computed.
    (Not gymnasium's VectorObservationWrapper, which refuses same-step autoreset for the final
    observations in `info`: this env returns none.)"""

    def __init__(self, env: VectorEnv, net: ActiveCameraNet) -> None:
        super().__init__(env)
        self.net = net
        single = dict(env.single_observation_space.spaces)
        del single["depth"]
        width = net.config.depth_features
        single["depth_code"] = spaces.Box(-np.inf, np.inf, (width,), np.float32)
        self.single_observation_space = spaces.Dict(single)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        # skrl's wrapper resets with its one global key as the seed, which would rebuild every
        # process's environments on the same seeds, and not on make_agent's.
        kwargs.pop("seed", None)
        observations, info = self.env.reset(**kwargs)
        return self.coded(observations), info

    def step(self, actions: np.ndarray) -> tuple[Any, ...]:
        observations, *rest = self.env.step(actions)
        return self.coded(observations), *rest

    def coded(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        code = self.net.encode_depth(torch.from_numpy(observations["depth"]))
        coded = {k: v for k, v in observations.items() if k != "depth"}
        coded["depth_code"] = code.numpy()
        return coded


def make_agent(
    actor_net: ActiveCameraNet,
    critic_net: ActiveCameraNet,
    config: PpoConfig,
    seed: int,
    settings: EnvSettings = EnvSettings(),
    rank: Rank = Rank(),
) -> tuple[PPO_RNN, Any]:
    """The agent and its `config.envs` environments (under torchrun, this process's: each rank
    flies its own seeds; skrl broadcasts rank 0's weights)."""
    if actor_net.config.camera_bins is not None:
        # The policy here is a Gaussian over the 6 values; the picked angles have no gradient.
        raise ValueError(
            f"PPO trains a Gaussian over the 6 action values; this actor picks its camera angles "
            f"from camera_bins {actor_net.config.camera_bins}: PPO needs the regression head "
            f"(no [network] camera_bins), or --ppo-minutes 0"
        )
    channels_last(actor_net, critic_net)
    native = GazepilotVectorEnv(
        config.envs, seed=seed + 1_000_003 * rank.rank, threads=config.threads, **settings.kwargs()
    )
    env = wrap_env(DepthCodes(native, actor_net), wrapper="gymnasium")
    obs_space, act_space = env.observation_space, env.action_space
    if config.shared_trunk:
        actor = critic = SharedActorCritic(
            actor_net,
            critic_net.head,
            obs_space,
            act_space,
            config.envs,
            config.sequence_length,
            config.initial_log_std,
        )
    else:
        actor = Actor(
            actor_net,
            obs_space,
            act_space,
            config.envs,
            config.sequence_length,
            config.initial_log_std,
        )
        critic = Critic(critic_net, obs_space, act_space, config.envs, config.sequence_length)
    cfg = PPO_CFG(
        rollouts=config.rollout,
        learning_epochs=config.epochs,
        mini_batches=config.minibatches,
        discount_factor=config.gamma,
        gae_lambda=config.gae_lambda,
        learning_rate=config.lr,
        ratio_clip=config.clip,
        entropy_loss_scale=config.entropy,
        value_loss_scale=1.0,
        grad_norm_clip=1.0,
        time_limit_bootstrap=True,
    )
    cfg.experiment.write_interval = 0
    cfg.experiment.checkpoint_interval = 0
    memory = RandomMemory(memory_size=config.rollout, num_envs=config.envs, device="cpu")
    agent = PPO_RNN(
        models={"policy": actor, "value": critic},
        memory=memory,
        observation_space=obs_space,
        action_space=act_space,
        device="cpu",
        cfg=cfg,
    )
    agent.init()
    return agent, env


def train(
    agent: PPO_RNN,
    env: Any,
    config: PpoConfig,
    minutes: float,
    max_steps: int,
    curves: Curves,
    on_update: Any = None,
    rank: Rank = Rank(),
) -> Curves:
    """Runs PPO until `minutes` of wall time or `max_steps` env steps (whichever first),
    stopping only at the end of an update. `on_update(curves)` runs after each (checkpoints).
    Under torchrun, steps count every process's environments, the episode figures are this
    process's, and all processes stop after the same update."""
    budget = minutes * 60.0
    started = time.perf_counter()
    done_before = curves.steps[-1] if curves.steps else 0
    wall_before = curves.wall_s[-1] if curves.wall_s else 0.0
    returns = np.zeros(config.envs)
    ended: collections.deque[tuple[float, bool, bool, float]] = collections.deque(
        maxlen=EPISODE_WINDOW
    )
    episodes = curves.episodes[-1] if curves.episodes else 0
    h_sum = np.zeros(config.envs)
    n_steps = np.zeros(config.envs)
    crashed = np.zeros(config.envs, np.bool_)
    observations, _ = env.reset()
    agent.enable_training_mode(True)
    progress = Progress("ppo", max_steps) if rank.main else None
    envs_in_all = config.envs * rank.world
    timestep = 0
    while True:
        with torch.no_grad():
            actions, _ = agent.act(observations, None, timestep=timestep, timesteps=max_steps)
            next_obs, rewards, terminated, truncated, infos = env.step(actions)
            agent.record_transition(
                observations=observations,
                states=None,
                actions=actions,
                rewards=rewards,
                next_observations=next_obs,
                next_states=None,
                terminated=terminated,
                truncated=truncated,
                infos=infos,
                timestep=timestep,
                timesteps=max_steps,
            )
        agent.post_interaction(timestep=timestep, timesteps=max_steps)
        observations = next_obs
        timestep += 1
        r = rewards.numpy().ravel()
        term, trunc = terminated.numpy().ravel(), truncated.numpy().ravel()
        returns += r
        h_sum += infos["heatmap_reward"]
        n_steps += 1
        crashed |= infos["collision"]
        for i in np.flatnonzero(term | trunc):
            episodes += 1
            success = bool(infos["success"][i])
            ended.append((returns[i], success, bool(crashed[i]), h_sum[i] / n_steps[i]))
            returns[i] = h_sum[i] = n_steps[i] = 0.0
            crashed[i] = False
        if timestep % config.rollout == 0:
            steps = done_before + timestep * envs_in_all
            curves.steps.append(steps)
            curves.wall_s.append(wall_before + time.perf_counter() - started)
            curves.episodes.append(episodes)
            rows = np.array(ended) if ended else np.full((1, 4), np.nan)
            curves.episode_return.append(float(np.mean(rows[:, 0])))
            curves.success.append(float(np.mean(rows[:, 1])))
            curves.collisions.append(float(np.mean(rows[:, 2])))
            curves.heatmap_reward.append(float(np.mean(rows[:, 3])))
            data = agent.tracking_data
            curves.policy_loss.append(float(np.mean(data.get("Loss / Policy loss", [np.nan]))))
            curves.value_loss.append(float(np.mean(data.get("Loss / Value loss", [np.nan]))))
            data.clear()
            if progress is not None:
                progress.update(
                    min(timestep * envs_in_all, max_steps),
                    success=curves.success[-1],
                    ret=curves.episode_return[-1],
                )
            if on_update is not None:
                on_update(curves)
            spent = time.perf_counter() - started > budget
            if any_rank(spent or timestep * envs_in_all >= max_steps, rank):
                break
    if progress is not None:
        progress.close()
    agent.enable_training_mode(False)
    return curves
