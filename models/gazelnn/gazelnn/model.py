"""The GazeLNN architecture, split the way it is exported: an encoder and one CfC step."""

from __future__ import annotations

import torch
from ncps.torch import CfCCell
from torch import nn
from torchvision.models import mobilenet_v3_large

INPUT_H, INPUT_W = 256, 384
MAP_H, MAP_W = 32, 48
MAP_SIZE = MAP_H * MAP_W
HIDDEN = 512
BACKBONE_UNITS = 1024
STEPS = 8
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# MobileNetV3-Large features[:7] ends at output stride 8 with 40 channels.
BACKBONE_CUT = 7
BACKBONE_CHANNELS = 40


def gaussian_map(
    rows: torch.Tensor, cols: torch.Tensor, sigma: float = 1.5
) -> torch.Tensor:
    """Gaussian heatmaps on the 32x48 grid, peak 1, centred at (row, col) in cells.

    rows, cols: any shape S; returns S + (MAP_H, MAP_W).
    """
    ys = torch.arange(MAP_H, dtype=torch.float32) + 0.5
    xs = torch.arange(MAP_W, dtype=torch.float32) + 0.5
    dy = ys.view(*([1] * rows.dim()), MAP_H, 1) - rows.unsqueeze(-1).unsqueeze(-1)
    dx = xs.view(*([1] * cols.dim()), 1, MAP_W) - cols.unsqueeze(-1).unsqueeze(-1)
    return torch.exp(-(dx * dx + dy * dy) / (2.0 * sigma * sigma))


def centre_map(batch: int) -> torch.Tensor:
    """The first 'previous fixation': a Gaussian at the image centre."""
    half = torch.full((batch,), MAP_H / 2.0), torch.full((batch,), MAP_W / 2.0)
    return gaussian_map(*half)


class Encoder(nn.Module):
    """Image [B,3,256,384] (ImageNet-normalised) -> feature map [B,1,32,48] in (-1, 1)."""

    def __init__(self) -> None:
        super().__init__()
        self.backbone = mobilenet_v3_large(weights=None).features[:BACKBONE_CUT]
        self.reduce = nn.Conv2d(BACKBONE_CHANNELS, 64, kernel_size=1)
        self.squeeze = nn.Conv2d(64, 1, kernel_size=1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = self.backbone(image)
        x = torch.tanh(self.reduce(x))
        return torch.tanh(self.squeeze(x))


class Step(nn.Module):
    """One CfC step: (features, previous map, hidden, dt) -> (logits over the map, hidden).

    The previous map is rescaled to peak 1 inside the step, so the centre Gaussian and a fed-back
    probability map arrive on the same scale.
    """

    def __init__(self) -> None:
        super().__init__()
        ys = torch.linspace(-1.0, 1.0, MAP_H).view(MAP_H, 1).expand(MAP_H, MAP_W)
        xs = torch.linspace(-1.0, 1.0, MAP_W).view(1, MAP_W).expand(MAP_H, MAP_W)
        self.register_buffer("coords", torch.stack([xs, ys]).reshape(1, 2 * MAP_SIZE))
        self.cell = CfCCell(
            4 * MAP_SIZE,
            HIDDEN,
            mode="default",
            backbone_activation="lecun_tanh",
            backbone_units=BACKBONE_UNITS,
            backbone_layers=1,
        )
        self.to_map = nn.Linear(HIDDEN, MAP_SIZE)

    def forward(
        self,
        features: torch.Tensor,
        prev_map: torch.Tensor,
        hidden: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        batch = prev_map.shape[0]
        prev = prev_map.reshape(batch, MAP_SIZE)
        prev = prev / prev.amax(dim=1, keepdim=True).clamp_min(1e-12)
        feats = features.reshape(features.shape[0], MAP_SIZE).expand(batch, MAP_SIZE)
        x = torch.cat([feats, prev, self.coords.expand(batch, -1)], dim=1)
        _, hidden = self.cell(x, hidden, dt)
        return self.to_map(hidden), hidden


class ExportStep(nn.Module):
    """The step as exported: outputs the normalised map (probabilities) instead of logits."""

    def __init__(self, step: Step) -> None:
        super().__init__()
        self.step = step

    def forward(
        self,
        features: torch.Tensor,
        prev_map: torch.Tensor,
        hidden: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits, hidden = self.step(features, prev_map, hidden, dt)
        probs = torch.softmax(logits, dim=1).reshape(-1, MAP_H, MAP_W)
        return probs, hidden


class GazeLNN(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.encoder = Encoder()
        self.step = Step()

    def forward(
        self, image: torch.Tensor, dts: torch.Tensor, with_features: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """image [1,3,H,W], dts [B, STEPS] -> log-probabilities [B, STEPS, MAP_SIZE], and with
        `with_features` also the encoder's feature map [1, 1, MAP_H, MAP_W] (a flag rather than
        a second method so that DistributedDataParallel's forward still wraps the call).

        The image is encoded once and its B scanpaths (one per subject, each with its own dt
        sequence) are unrolled together; each step's map is fed back as the next 'previous map'.
        """
        features = self.encoder(image)
        batch = dts.shape[0]
        prev = centre_map(batch).to(image.device)
        hidden = torch.zeros(batch, HIDDEN, device=image.device)
        out = []
        for t in range(STEPS):
            logits, hidden = self.step(features, prev, hidden, dts[:, t : t + 1])
            logp = torch.log_softmax(logits, dim=1)
            out.append(logp)
            prev = logp.exp().reshape(batch, MAP_H, MAP_W)
        logp_all = torch.stack(out, dim=1)
        return (logp_all, features) if with_features else logp_all


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_macs(model: GazeLNN) -> tuple[int, int]:
    """Multiply-accumulates of one encoder pass and of one step (batch 1), by forward hooks."""
    totals = {"now": 0}

    def conv_hook(mod: nn.Conv2d, _inp: tuple, out: torch.Tensor) -> None:
        k = mod.kernel_size[0] * mod.kernel_size[1] * (mod.in_channels // mod.groups)
        totals["now"] += out.numel() * k

    def linear_hook(mod: nn.Linear, _inp: tuple, out: torch.Tensor) -> None:
        totals["now"] += out.numel() * mod.in_features

    # Count in eval mode: a train-mode pass would move the batch-norm running statistics.
    was_training = model.training
    model.eval()
    handles = []
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
    with torch.no_grad():
        feats = model.encoder(torch.zeros(1, 3, INPUT_H, INPUT_W))
        enc = totals["now"]
        totals["now"] = 0
        model.step(feats, centre_map(1), torch.zeros(1, HIDDEN), torch.ones(1, 1))
        step = totals["now"]
    for h in handles:
        h.remove()
    model.train(was_training)
    return enc, step


def describe(model: GazeLNN) -> str:
    enc_macs, step_macs = count_macs(model)
    frame = enc_macs + STEPS * step_macs
    return (
        f"parameters: {count_parameters(model) / 1e6:.2f} M "
        f"(encoder {count_parameters(model.encoder) / 1e6:.2f} M, "
        f"step {count_parameters(model.step) / 1e6:.2f} M)\n"
        f"MACs per frame: {frame / 1e9:.3f} G "
        f"(encoder {enc_macs / 1e9:.3f} G + {STEPS} x step {step_macs / 1e6:.2f} M); "
        f"FLOPs = 2 x MACs = {2 * frame / 1e9:.3f} G"
    )


if __name__ == "__main__":
    print(describe(GazeLNN()))
