"""The EfficientNet-Lite0 trunk and its packaged ImageNet weights."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from gazelnn import data as D
from gazelnn.efficientnet import (
    EfficientNetLite0,
    SameConv2d,
    packaged_weights,
    pretrained,
    stride_ends,
)
from gazelnn.model import NORMALISATION, GazeLNN
from gazelnn.weights import load_backbone_weights

SAMPLES = Path(__file__).resolve().parents[3] / "assets" / "osie-samples"
STUDIO_COUCH = 831  # ImageNet class index
DOGS = range(151, 269)  # ImageNet's dog breeds


def classify(name: str) -> list[int]:
    """Top-5 ImageNet classes of a shipped OSIE image, preprocessed as EfficientNet-Lite was."""
    img = Image.open(SAMPLES / name).convert("RGB").resize((224, 224), Image.BILINEAR)
    pixels = torch.from_numpy(np.asarray(img).copy()).permute(2, 0, 1)
    x = D.normalise(pixels, *NORMALISATION["efficientnet-lite0"]).unsqueeze(0)
    with torch.no_grad():
        return pretrained().eval()(x)[0].topk(5).indices.tolist()


def test_the_packaged_weights_load_strictly_and_recognise_the_samples() -> None:
    state = torch.load(packaged_weights(), map_location="cpu")
    assert set(state) == set(EfficientNetLite0().state_dict())
    assert classify("1005.jpg")[0] == STUDIO_COUCH  # a living room
    assert all(c in DOGS for c in classify("1012.jpg")[:3])  # a dog's portrait


def test_strides_end_where_the_architecture_says() -> None:
    ends = stride_ends()
    assert ends == {2: 0, 4: 2, 8: 4, 16: 10, 32: 15}
    net = EfficientNetLite0().eval()
    with torch.no_grad():
        s8, s16, s32 = net.features(torch.zeros(1, 3, 256, 384), (8, 16, 32))
    assert s8.shape == (1, 40, 32, 48)
    assert s16.shape == (1, 112, 16, 24)
    assert s32.shape == (1, 320, 8, 12)


def test_the_encoder_trunk_keeps_only_what_it_uses_and_gets_the_weights() -> None:
    model = GazeLNN("efficientnet-lite0", (8, 16))
    assert len(model.encoder.backbone.net._blocks) == 11  # up to the last stride-16 block
    assert len(GazeLNN().encoder.backbone.net._blocks) == 16  # the default reads stride 32
    load_backbone_weights(model, None)
    state = torch.load(packaged_weights(), map_location="cpu")
    mine = model.encoder.backbone.net.state_dict()
    assert torch.equal(
        mine["_blocks.10._project_conv.weight"], state["_blocks.10._project_conv.weight"]
    )
    assert torch.equal(mine["_bn0.running_var"], state["_bn0.running_var"])


def test_frozen_statistics_survive_training_mode() -> None:
    model = GazeLNN("efficientnet-lite0", (8,))
    load_backbone_weights(model, None)
    model.encoder.frozen_statistics = True
    before = model.encoder.backbone.net._bn0.running_mean.clone()
    model.train()
    model(torch.randn(1, 3, 128, 192), torch.ones(2, 8))
    assert torch.equal(model.encoder.backbone.net._bn0.running_mean, before)
    assert model.step.training and not model.encoder.backbone.net._bn0.training


def tensorflow_same(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    """TensorFlow's 'SAME' padding computed from the input size, the definition the static pads
    must equal."""
    pads = []
    for size, k, s in zip(x.shape[:1:-1], conv.kernel_size[::-1], conv.stride[::-1]):
        total = max((math.ceil(size / s) - 1) * s + k - size, 0)
        pads += [total // 2, total - total // 2]
    return F.conv2d(F.pad(x, pads), conv.weight, None, conv.stride)


def test_static_padding_is_tensorflows_same_padding() -> None:
    torch.manual_seed(0)
    x = torch.randn(1, 4, 32, 48)
    for kernel in (3, 5):
        for stride in (1, 2):
            conv = SameConv2d(4, 4, kernel, stride, bias=False)
            assert torch.allclose(conv(x), tensorflow_same(x, conv), atol=1e-6), (kernel, stride)
