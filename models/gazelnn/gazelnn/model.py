"""The GazeLNN architecture, split the way it is exported: an encoder and one CfC step."""

from __future__ import annotations

from typing import ClassVar

import torch
import torch.nn.functional as F
from ncps.torch import CfCCell
from torch import nn
from torchvision.models import mobilenet_v3_large

from .efficientnet import EfficientNetLite0, block_specs, stride_ends

# The encoder's input by default: 192x128 with strides 8, 16 and 32 read out scored a lower
# validation saliency KL than 288x192 and 384x256 and runs a frame within today's budget (MODEL.md).
INPUT_H, INPUT_W = 128, 192
MAP_H, MAP_W = 32, 48
MAP_SIZE = MAP_H * MAP_W
HIDDEN = 512
BACKBONE_UNITS = 1024
STEPS = 8
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# (mean, std) of [0, 1] pixels that each backbone's ImageNet weights expect: EfficientNet-Lite
# was trained in TensorFlow on (x - 127.5) / 128 ([-1, 1]), torchvision's on ImageNet statistics.
NORMALISATION = {
    "efficientnet-lite0": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
    "mobilenet-v3-large": (IMAGENET_MEAN, IMAGENET_STD),
}
READOUT_CHANNELS = 32
# The encoder's tanh map times this is read as saliency logits: by the saliency loss, and as the
# initial gain of the map's direct path into the step's logits.
SALIENCY_TEMPERATURE = 5.0
DEFAULT_BACKBONE = "efficientnet-lite0"
DEFAULT_STRIDES = (8, 16, 32)
DEFAULT_INPUT = (INPUT_W, INPUT_H)  # (width, height) of the encoder's input


def gaussian_map(rows: torch.Tensor, cols: torch.Tensor, sigma: float = 1.5) -> torch.Tensor:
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
    """Image [B,3,H,W] (input_size = (W, H), by default 192x128, normalised as NORMALISATION
    says) -> feature map [B,1,32,48] in (-1, 1).

    A pretrained trunk gives features at output strides `strides`; a readout brings each to
    READOUT_CHANNELS by a 1x1 convolution, upsamples it to the 32x48 map, sums them and squeezes
    the sum to one channel, as saliency readouts on ImageNet features do (DeepGaze).
    `trunk` and `readout` are separate so that training with a frozen trunk can cache its output.
    """

    def __init__(
        self,
        backbone: str = DEFAULT_BACKBONE,
        strides: tuple[int, ...] = DEFAULT_STRIDES,
        input_size: tuple[int, int] = DEFAULT_INPUT,
    ) -> None:
        super().__init__()
        if any(v <= 0 or v % 32 for v in input_size):
            raise ValueError(f"input size {input_size}: expected positive multiples of 32")
        self.backbone_name, self.strides = backbone, tuple(strides)
        self.input_size = tuple(input_size)
        self.backbone = make_trunk(backbone, self.strides)
        self.mean, self.std = NORMALISATION[backbone]
        self.lateral = nn.ModuleList(
            nn.Conv2d(c, READOUT_CHANNELS, kernel_size=1) for c in self.backbone.channels
        )
        self.squeeze = nn.Conv2d(READOUT_CHANNELS, 1, kernel_size=1)
        # Set when ImageNet weights are loaded: their batch-norm statistics stay as trained,
        # since a batch of one image would give poor ones.
        self.frozen_statistics = False

    def train(self, mode: bool = True) -> Encoder:
        super().train(mode)
        if self.frozen_statistics:
            for m in self.backbone.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def trunk(self, image: torch.Tensor) -> list[torch.Tensor]:
        return self.backbone(image)

    def readout(self, feats: list[torch.Tensor]) -> torch.Tensor:
        total = 0
        for lateral, x in zip(self.lateral, feats):
            x = lateral(x)
            if x.shape[-2:] != (MAP_H, MAP_W):
                x = F.interpolate(x, size=(MAP_H, MAP_W), mode="bilinear", align_corners=False)
            total = total + x
        return torch.tanh(self.squeeze(torch.relu(total)))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.readout(self.trunk(image))


class EfficientNetTrunk(nn.Module):
    """EfficientNet-Lite0 up to the deepest wanted stride; returns one tensor per stride."""

    def __init__(self, strides: tuple[int, ...]) -> None:
        super().__init__()
        self.net = EfficientNetLite0()
        self.strides = strides
        ends = stride_ends()
        self.channels = [block_specs()[ends[s]][1] for s in strides]
        # Drop what the map never uses: later blocks, the head and the classifier.
        self.net._blocks = self.net._blocks[: max(ends[s] for s in strides) + 1]
        del self.net._conv_head, self.net._bn1, self.net._fc

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        return self.net.features(image, self.strides)

    def load_imagenet(self, state: dict[str, torch.Tensor]) -> None:
        """Load the classifier's state dict; every parameter the trunk keeps must be in it."""
        mine = self.net.state_dict()
        missing = [k for k in mine if k not in state]
        if missing:
            raise ValueError(f"not an EfficientNet-Lite0 state dict: lacks {missing[:3]}")
        self.net.load_state_dict({k: state[k] for k in mine})


class MobileNetTrunk(nn.Module):
    """torchvision MobileNetV3-Large features; stride 8 ends at features[6] (40 ch), 16 at [12]
    (112 ch), 32 at [15] (160 ch)."""

    ENDS: ClassVar[dict[int, tuple[int, int]]] = {8: (6, 40), 16: (12, 112), 32: (15, 160)}

    def __init__(self, strides: tuple[int, ...]) -> None:
        super().__init__()
        self.strides = strides
        self.channels = [self.ENDS[s][1] for s in strides]
        last = max(self.ENDS[s][0] for s in strides)
        self.features = mobilenet_v3_large(weights=None).features[: last + 1]

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        wanted = {self.ENDS[s][0]: s for s in self.strides}
        out, x = {}, image
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in wanted:
                out[wanted[i]] = x
        return [out[s] for s in self.strides]


TRUNKS = {"efficientnet-lite0": EfficientNetTrunk, "mobilenet-v3-large": MobileNetTrunk}


def make_trunk(backbone: str, strides: tuple[int, ...]) -> nn.Module:
    if backbone not in TRUNKS:
        raise ValueError(f"backbone {backbone!r}: expected one of {sorted(TRUNKS)}")
    bad = [s for s in strides if s not in (8, 16, 32)]
    if bad or not strides or strides[0] != 8:
        raise ValueError(f"strides {strides}: expected 8, optionally followed by 16 and 32")
    return TRUNKS[backbone](tuple(strides))


class Step(nn.Module):
    """One CfC step: (features, frame term, previous map, hidden, dt) -> (logits, hidden).

    The cell's input is [feature map, previous map, CoordConv x, y]; the feature map and the
    coordinates do not change within a frame, so their product with the backbone weights, plus
    the bias, is the *frame term*, computed once a frame by `frame_term` (and exported with the
    encoder). Each step then multiplies only the previous map and the hidden state: half the
    weights the step streams. The math is ncps' CfCCell (default mode), checked against it in
    the tests.

    The previous map is rescaled to peak 1 inside the step, so the centre Gaussian and a fed-back
    probability map arrive on the same scale. The feature map also reaches the logits directly,
    times a learned gain: the 512-unit hidden state then carries where and in which order to look
    (centre bias, inhibition, the time gate), not a copy of the 1536-cell saliency map.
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
        self.saliency_gain = nn.Parameter(torch.tensor(SALIENCY_TEMPERATURE))

    def _backbone_weights(self) -> tuple[torch.Tensor, ...]:
        """The backbone's weights for [features | previous map | coords | hidden], each as
        [inputs, BACKBONE_UNITS] so that `x @ w` applies it (and the export keeps its name)."""
        widths = [MAP_SIZE, MAP_SIZE, 2 * MAP_SIZE, HIDDEN]
        return self.cell.backbone[0].weight.t().split(widths, dim=0)

    def frame_term(
        self,
        features: torch.Tensor,
        w_feat: torch.Tensor | None = None,
        w_coord: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """features [F,1,H,W] -> [F, BACKBONE_UNITS]: the frame-constant part of the backbone.
        The export passes copies of the weight columns, so that each graph holds only its own."""
        if w_feat is None or w_coord is None:
            w_feat, _, w_coord, _ = self._backbone_weights()
        feats = features.reshape(features.shape[0], MAP_SIZE)
        return feats @ w_feat + self.coords @ w_coord + self.cell.backbone[0].bias

    def forward(
        self,
        features: torch.Tensor,
        frame: torch.Tensor,
        prev_map: torch.Tensor,
        hidden: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        _, w_prev, _, w_hidden = self._backbone_weights()
        return self.recur(w_prev, w_hidden, features, frame, prev_map, hidden, dt)

    def recur(
        self,
        w_prev: torch.Tensor,
        w_hidden: torch.Tensor,
        features: torch.Tensor,
        frame: torch.Tensor,
        prev_map: torch.Tensor,
        hidden: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        batch = prev_map.shape[0]
        prev = prev_map.reshape(batch, MAP_SIZE)
        prev = prev / prev.amax(dim=1, keepdim=True).clamp_min(1e-12)
        x = self.cell.backbone[1](frame + prev @ w_prev + hidden @ w_hidden)
        cell = self.cell
        ff1, ff2 = torch.tanh(cell.ff1(x)), torch.tanh(cell.ff2(x))
        gate = torch.sigmoid(cell.time_a(x) * dt + cell.time_b(x))
        hidden = ff1 * (1.0 - gate) + gate * ff2
        feats = features.reshape(features.shape[0], MAP_SIZE)
        return self.to_map(hidden) + self.saliency_gain * feats, hidden


class ExportEncoder(nn.Module):
    """The encoder as exported: image -> (feature map, the step's frame term). It holds the
    backbone's feature and coordinate columns as `w_features`, `w_coords`."""

    def __init__(self, model: GazeLNN) -> None:
        super().__init__()
        self.encoder, self.step = model.encoder, model.step
        w_feat, _, w_coord, _ = (w.detach().clone() for w in model.step._backbone_weights())
        self.register_buffer("w_features", w_feat)
        self.register_buffer("w_coords", w_coord)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.encoder(image)
        return features, self.step.frame_term(features, self.w_features, self.w_coords)


class ExportStep(nn.Module):
    """The step as exported: outputs the normalised map (probabilities) instead of logits. It
    holds the backbone's previous-map and hidden columns as `w_prev`, `w_hidden`."""

    def __init__(self, step: Step) -> None:
        super().__init__()
        self.step = step
        _, w_prev, _, w_hidden = (w.detach().clone() for w in step._backbone_weights())
        self.register_buffer("w_prev", w_prev)
        self.register_buffer("w_hidden", w_hidden)

    def forward(
        self,
        features: torch.Tensor,
        frame: torch.Tensor,
        prev_map: torch.Tensor,
        hidden: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits, hidden = self.step.recur(
            self.w_prev, self.w_hidden, features, frame, prev_map, hidden, dt
        )
        probs = torch.softmax(logits, dim=1).reshape(-1, MAP_H, MAP_W)
        return probs, hidden


class GazeLNN(nn.Module):
    def __init__(
        self,
        backbone: str = DEFAULT_BACKBONE,
        strides: tuple[int, ...] = DEFAULT_STRIDES,
        input_size: tuple[int, int] = DEFAULT_INPUT,
    ) -> None:
        super().__init__()
        self.encoder = Encoder(backbone, strides, input_size)
        self.step = Step()

    def forward(
        self,
        image: torch.Tensor | list[torch.Tensor],
        dts: torch.Tensor,
        with_features: bool = False,
        from_trunk: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """image [1,3,H,W], dts [B, STEPS] -> log-probabilities [B, STEPS, MAP_SIZE], and with
        `with_features` also the encoder's feature map [1, 1, MAP_H, MAP_W]. With `from_trunk`,
        `image` is the trunk's output (a cached, frozen backbone). Flags rather than more methods,
        so that DistributedDataParallel's forward still wraps the call.

        The image is encoded once and its B scanpaths (one per subject, each with its own dt
        sequence) are unrolled together; each step's map is fed back as the next 'previous map'.
        """
        features = self.encoder.readout(image) if from_trunk else self.encoder(image)
        frame = self.step.frame_term(features)
        batch, device = dts.shape[0], dts.device
        prev = centre_map(batch).to(device)
        hidden = torch.zeros(batch, HIDDEN, device=device)
        out = []
        for t in range(STEPS):
            logits, hidden = self.step(features, frame, prev, hidden, dts[:, t : t + 1])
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
        width, height = model.encoder.input_size
        feats = model.encoder(torch.zeros(1, 3, height, width))
        frame = model.step.frame_term(feats)
        # The backbone's columns are applied by F.linear, which the hooks do not see: the frame
        # term (feature map and coordinates) once a frame, the previous map and hidden each step.
        enc = totals["now"] + 3 * MAP_SIZE * BACKBONE_UNITS
        totals["now"] = 0
        model.step(feats, frame, centre_map(1), torch.zeros(1, HIDDEN), torch.ones(1, 1))
        step = totals["now"] + (MAP_SIZE + HIDDEN) * BACKBONE_UNITS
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
