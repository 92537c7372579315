"""The paper's policy network, sized for a companion computer's CPU.

    heatmap (1x54x96)   -> IMPALA-style ResNet ---------\\
    depth (1x54x96)     -> our depth encoder (frozen) ---+-> MLP 256-128-64 (ELU) -> GRU 64 -> head
    occupancy (1x64x64) -> conv encoder ----------------/
    state (10)          ---------------------------------/

The actor's head gives the 6 action means in [-1, 1] (tanh; with ``camera_bins`` the camera's two
are the likeliest of a grid of angles); the critic is the same network with a 1-value head. The
depth encoder is the encoder half of an autoencoder trained on rendered depth (``depth_ae``) and
then frozen, standing in for the paper's pretrained DCE.
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass

import torch
from torch import nn

IMAGE = (54, 96)
# The occupancy grid's two layers (occupied, explored) of 64x64 cells.
GRID = (2, 64, 64)
STATE_DIM = 10
ACTION_DIM = 6
# The action values before the camera's two: velocity forward, right, down and the yaw rate.
BODY_DIM = 4


@dataclass(frozen=True)
class NetworkConfig:
    heatmap_channels: tuple[int, ...] = (8, 16, 16)
    heatmap_features: int = 64
    depth_features: int = 64
    occupancy_features: int = 64
    mlp: tuple[int, ...] = (256, 128, 64)
    gru: int = 64
    # The camera's head. None: the two angles regressed (tanh). (pitch, yaw): that many evenly
    # spaced angles over each axis's range, one picked per axis (the most likely): the
    # exploring expert aims at such a grid, often at either end of the yaw range, and a
    # regression of its aims averages the two ends into the middle.
    camera_bins: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        bins = self.camera_bins
        if bins is not None and (len(bins) != 2 or min(bins) < 2):
            raise ValueError(
                f"camera_bins {bins}: expected two numbers of angles (pitch, yaw), each at least 2"
            )

    @staticmethod
    def from_table(table: dict) -> NetworkConfig:
        """A recipe's ``[network]`` table (or a weights file's ``network``): camera_bins only."""
        unknown = sorted(set(table) - {"camera_bins"})
        if unknown:
            raise ValueError(f"[network] {unknown}: unknown keys; expected camera_bins")
        bins = table.get("camera_bins")
        return NetworkConfig(camera_bins=None if bins is None else tuple(bins))

    def table(self) -> dict:
        """The ``from_table`` table of this config."""
        return {} if self.camera_bins is None else {"camera_bins": list(self.camera_bins)}


class _Residual(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class HeatmapEncoder(nn.Module):
    """IMPALA's ResNet (conv, max-pool, residual block per stage) after a 3x average pool: the
    heatmap is a blurred blob whose place matters, not its fine texture."""

    def __init__(self, channels: tuple[int, ...], features: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.AvgPool2d(3)]
        previous = 1
        for c in channels:
            layers += [
                nn.Conv2d(previous, c, 3, padding=1),
                nn.MaxPool2d(3, stride=2, padding=1),
                _Residual(c),
            ]
            previous = c
        layers += [nn.ReLU(), nn.Flatten()]
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 1, *IMAGE)).shape[1]
        self.out = nn.Sequential(nn.Linear(flat, features), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.conv(x))


def _strided(channels: tuple[int, ...], inputs: int = 1) -> list[nn.Module]:
    layers: list[nn.Module] = []
    previous = inputs
    for c in channels:
        layers += [nn.Conv2d(previous, c, 3, stride=2, padding=1), nn.ELU()]
        previous = c
    return layers


class DepthEncoder(nn.Module):
    """Four stride-2 convolutions and a linear layer: 54x96 depth to 64 features."""

    CHANNELS = (8, 16, 32, 32)

    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(*_strided(self.CHANNELS), nn.Flatten())
        with torch.no_grad():
            self.flat_shape = self.conv[:-1](torch.zeros(1, 1, *IMAGE)).shape[1:]
        self.out = nn.Linear(int(torch.tensor(self.flat_shape).prod()), features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.conv(x))


class DepthDecoder(nn.Module):
    """The autoencoder's other half, used only to train the encoder."""

    def __init__(self, encoder: DepthEncoder, features: int) -> None:
        super().__init__()
        self.shape = tuple(encoder.flat_shape)
        self.inp = nn.Linear(features, int(torch.tensor(self.shape).prod()))
        c = DepthEncoder.CHANNELS
        self.up = nn.Sequential(
            nn.ELU(),
            nn.ConvTranspose2d(c[3], c[2], 4, stride=2, padding=1),
            nn.ELU(),
            nn.ConvTranspose2d(c[2], c[1], 4, stride=2, padding=1),
            nn.ELU(),
            nn.ConvTranspose2d(c[1], c[0], 4, stride=2, padding=1),
            nn.ELU(),
            nn.ConvTranspose2d(c[0], 1, 4, stride=2, padding=1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.up(self.inp(z).view(-1, *self.shape))
        # The transposed convolutions overshoot 54x96 by a few pixels; crop back.
        return torch.sigmoid(x[..., : IMAGE[0], : IMAGE[1]])


class OccupancyEncoder(nn.Module):
    """The ego-centric grid (occupied and explored layers, 64x64) through three stride-2
    convolutions."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(*_strided((8, 16, 16), inputs=GRID[0]), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, *GRID)).shape[1]
        self.out = nn.Sequential(nn.Linear(flat, features), nn.ELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.conv(x))


class ActiveCameraNet(nn.Module):
    """One step: observations and the GRU's hidden state in, head output and new state out.

    Inputs are batches: heatmap and depth (B, 54, 96), occupancy (B, 2, 64, 64), state (B, 10),
    hidden (B, gru). The depth encoder is shared with (and frozen from) the trained autoencoder.
    """

    def __init__(self, config: NetworkConfig, out_dim: int, depth: DepthEncoder) -> None:
        super().__init__()
        self.config = config
        self.out_dim = out_dim
        self.heatmap = HeatmapEncoder(config.heatmap_channels, config.heatmap_features)
        self.depth = depth
        self.occupancy = OccupancyEncoder(config.occupancy_features)
        widths = (
            config.heatmap_features + config.depth_features + config.occupancy_features + STATE_DIM,
            *config.mlp,
        )
        mlp: list[nn.Module] = []
        for a, b in itertools.pairwise(widths):
            mlp += [nn.Linear(a, b), nn.ELU()]
        self.mlp = nn.Sequential(*mlp)
        self.gru = nn.GRUCell(widths[-1], config.gru)
        self.head = nn.Linear(config.gru, head_width(config, out_dim))

    def encode_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """The frozen depth encoder's features of depth images (B, 54, 96)."""
        with torch.no_grad():
            return self.depth(depth.unsqueeze(1))

    def features(
        self,
        heatmap: torch.Tensor,
        depth_code: torch.Tensor,
        occupancy: torch.Tensor,
        state: torch.Tensor,
    ) -> torch.Tensor:
        """The MLP's output from the observations, depth already encoded (``encode_depth``)."""
        return self.mlp(
            torch.cat(
                [
                    self.heatmap(heatmap.unsqueeze(1)),
                    depth_code,
                    self.occupancy(occupancy),
                    state,
                ],
                dim=1,
            )
        )

    def depth_code(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """``depth_code`` where the observations carry it (``ppo.DepthCodes``), else encoded."""
        if "depth_code" in observations:
            return observations["depth_code"]
        return self.encode_depth(observations["depth"])

    def output(self, hidden: torch.Tensor) -> torch.Tensor:
        """The actor's 6 action values in [-1, 1] (the camera's: the most likely angles with
        ``camera_bins``), the critic's value."""
        out = self.head(hidden)
        if self.out_dim != ACTION_DIM:
            return out
        if self.config.camera_bins is None:
            return torch.tanh(out)
        body, pitch, yaw = self.split_head(out)
        return torch.cat([torch.tanh(body), likeliest_angle(pitch), likeliest_angle(yaw)], -1)

    def split_head(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """An actor's head output with ``camera_bins``: the body's 4 values before tanh, the
        camera pitch's and yaw's logits."""
        pitch, yaw = self.config.camera_bins or (1, 1)
        return torch.split(out, [BODY_DIM, pitch, yaw], dim=-1)

    def forward(
        self,
        heatmap: torch.Tensor,
        depth: torch.Tensor,
        occupancy: torch.Tensor,
        state: torch.Tensor,
        hidden: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        observations = {"heatmap": heatmap, "depth": depth, "occupancy": occupancy, "state": state}
        return self.step(observations, hidden)

    def features_of(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """``features`` of observations with ``depth`` or its ``depth_code``."""
        o = observations
        return self.features(o["heatmap"], self.depth_code(o), o["occupancy"], o["state"])

    def step(
        self, observations: dict[str, torch.Tensor], hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of a batch of observations with ``depth`` or its ``depth_code``."""
        hidden = self.gru(self.features_of(observations), hidden)
        return self.output(hidden), hidden

    def unroll(
        self,
        observations: dict[str, torch.Tensor],
        hidden: torch.Tensor,
        starts: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sequences: observations (B, L, ...), with ``depth`` or its ``depth_code``, hidden
        (B, gru) before the first step, starts (B, L) true where an episode begins (the hidden
        state is zeroed there). Returns the outputs (B, L, out) and the hidden state after the
        last step."""
        hiddens, hidden = self.unroll_hidden(observations, hidden, starts)
        return self.output(hiddens), hidden

    def unroll_hidden(
        self,
        observations: dict[str, torch.Tensor],
        hidden: torch.Tensor,
        starts: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``unroll`` up to the GRU: its output at every step (B, L, gru) and after the last."""
        b, length = starts.shape
        flat = {k: v.reshape(b * length, *v.shape[2:]) for k, v in observations.items()}
        # The encoders and the MLP see every step at once; only the GRU runs step by step.
        x = self.features_of(flat).view(b, length, -1)
        outputs = []
        for t in range(length):
            hidden = torch.where(starts[:, t : t + 1], torch.zeros_like(hidden), hidden)
            hidden = self.gru(x[:, t], hidden)
            outputs.append(hidden)
        return torch.stack(outputs, dim=1), hidden


def head_width(config: NetworkConfig, out_dim: int) -> int:
    """The head's outputs: the critic's value, the actor's 6 values or, with ``camera_bins``,
    the body's 4 and a logit per camera angle."""
    if out_dim != ACTION_DIM or config.camera_bins is None:
        return out_dim
    return BODY_DIM + sum(config.camera_bins)


def likeliest_angle(logits: torch.Tensor) -> torch.Tensor:
    """The angle in [-1, 1] of the most likely of n evenly spaced ones (..., n) -> (..., 1)."""
    n = logits.shape[-1]
    return logits.argmax(-1, keepdim=True).to(logits.dtype) * (2.0 / (n - 1)) - 1.0


def angle_bins(angles: torch.Tensor, n: int) -> torch.Tensor:
    """The nearest of n evenly spaced angles over [-1, 1] to each of `angles`, as its index."""
    return ((angles.clamp(-1.0, 1.0) + 1.0) * ((n - 1) / 2.0)).round().long()


def reheaded(actor_state: dict, config: NetworkConfig) -> dict:
    """An actor's weights with the head `config` asks for: the trunk's and the body's rows kept,
    a camera head of another kind started afresh (a regression head's weights warm-starting
    a model with ``camera_bins``, or the other way)."""
    width = head_width(config, ACTION_DIM)
    if actor_state["head.weight"].shape[0] == width:
        return actor_state
    fresh = nn.Linear(actor_state["head.weight"].shape[1], width)
    state = dict(actor_state)
    for name, tensor in (("weight", fresh.weight), ("bias", fresh.bias)):
        tensor = tensor.detach().clone()
        tensor[:BODY_DIM] = actor_state[f"head.{name}"][:BODY_DIM]
        state[f"head.{name}"] = tensor
    return state


def channels_last(*nets: nn.Module) -> None:
    """Trains `nets` with channel-last convolutions: a minibatch's forward and backward passes
    took two thirds of their channel-first time on the 2-core host (the maps have 1 to 32
    channels). The export returns to the plain layout."""
    for net in nets:
        net.to(memory_format=torch.channels_last)


def from_weights(weights: dict) -> tuple[ActiveCameraNet, ActiveCameraNet]:
    """The actor and the critic of a weights file (``train``'s, the export's ``weights.pt``);
    files from before ``network`` was recorded hold the default network."""
    config = NetworkConfig.from_table(weights.get("network", {}))
    depth = DepthEncoder(config.depth_features)
    depth.load_state_dict(weights["depth"])
    actor, critic = build(config, depth)
    actor.load_state_dict(weights["actor"])
    critic.load_state_dict(weights["critic"])
    return actor, critic


def build(config: NetworkConfig, depth: DepthEncoder) -> tuple[ActiveCameraNet, ActiveCameraNet]:
    """The actor and the critic, each with a frozen copy of the trained depth encoder."""
    for p in depth.parameters():
        p.requires_grad_(False)
    return (
        ActiveCameraNet(config, ACTION_DIM, depth),
        ActiveCameraNet(config, 1, copy.deepcopy(depth)),
    )
