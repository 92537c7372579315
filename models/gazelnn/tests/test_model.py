from __future__ import annotations

import pytest
import torch

from gazelnn.model import (
    BACKBONE_UNITS,
    HIDDEN,
    MAP_H,
    MAP_SIZE,
    MAP_W,
    STEPS,
    GazeLNN,
    centre_map,
    count_macs,
)


def test_encoder_and_step_shapes() -> None:
    model = GazeLNN().eval()
    with torch.no_grad():
        feats = model.encoder(torch.zeros(1, 3, 128, 192))
        assert feats.shape == (1, 1, MAP_H, MAP_W)
        assert feats.abs().max() <= 1.0  # tanh output
        frame = model.step.frame_term(feats)
        assert frame.shape == (1, BACKBONE_UNITS)
        logits, hidden = model.step(
            feats, frame, centre_map(5), torch.zeros(5, HIDDEN), torch.ones(5, 1)
        )
        assert logits.shape == (5, MAP_SIZE) and hidden.shape == (5, HIDDEN)
        out = model(torch.zeros(1, 3, 128, 192), torch.ones(3, STEPS))
    assert out.shape == (3, STEPS, MAP_SIZE)
    assert torch.allclose(out.exp().sum(-1), torch.ones(3, STEPS), atol=1e-5)


def test_the_split_step_is_ncps_cfc_cell_on_the_whole_input() -> None:
    """Frame term once, then the previous map and hidden each step: the same hidden state as
    ncps' CfCCell on [features, previous map (peak 1), coordinates]."""
    torch.manual_seed(0)
    step = GazeLNN().step.eval()
    feats = torch.tanh(torch.randn(1, 1, MAP_H, MAP_W))
    prev, hidden, dt = torch.rand(3, MAP_H, MAP_W), torch.randn(3, HIDDEN), torch.rand(3, 1)
    with torch.no_grad():
        logits, split = step(feats, step.frame_term(feats), prev, hidden, dt)
        peak_one = prev.reshape(3, MAP_SIZE) / prev.reshape(3, MAP_SIZE).amax(1, keepdim=True)
        whole = torch.cat(
            [feats.reshape(1, MAP_SIZE).expand(3, -1), peak_one, step.coords.expand(3, -1)], dim=1
        )
        _, reference = step.cell(whole, hidden, dt)
    assert torch.allclose(split, reference, atol=1e-5)
    # The feature map also reaches the logits directly, times the gain.
    direct = step.to_map(reference) + step.saliency_gain * feats.reshape(1, MAP_SIZE)
    assert torch.allclose(logits, direct, atol=1e-5)


def test_other_input_sizes_keep_the_map_and_bad_ones_are_named() -> None:
    model = GazeLNN("efficientnet-lite0", (8, 16, 32), (192, 128)).eval()
    with torch.no_grad():
        assert model.encoder(torch.zeros(1, 3, 128, 192)).shape == (1, 1, MAP_H, MAP_W)
    with pytest.raises(ValueError, match="200, 128"):
        GazeLNN("efficientnet-lite0", (8,), (200, 128))


def test_dt_changes_the_prediction() -> None:
    """Subjects differ only by their dt sequences; the liquid time gate must see them."""
    torch.manual_seed(0)
    model = GazeLNN().eval()
    dts = torch.stack([torch.full((STEPS,), 0.2), torch.full((STEPS,), 3.0)])
    with torch.no_grad():
        out = model(torch.randn(1, 3, 128, 192), dts)
    assert not torch.allclose(out[0, 1:], out[1, 1:])


def test_centre_map_peaks_at_the_centre() -> None:
    m = centre_map(1)[0]
    row, col = divmod(int(m.argmax()), MAP_W)
    assert (row, col) in {(15, 23), (15, 24), (16, 23), (16, 24)}
    # The centre falls on a cell corner, half a cell from the four nearest cell centres.
    assert abs(float(m.max()) - float(torch.exp(torch.tensor(-0.5 / (2 * 1.5**2))))) < 1e-5


def test_mac_count_matches_the_layer_sizes() -> None:
    enc, step = count_macs(GazeLNN())
    enc_s8, _ = count_macs(GazeLNN("efficientnet-lite0", (8,)))
    mobilenet_s8, _ = count_macs(GazeLNN("mobilenet-v3-large", (8,), (384, 256)))
    # A step multiplies the previous map and hidden state by the backbone (the frame term of the
    # feature map and coordinates is the encoder's), then 4 heads 1024 -> 512 and 512 -> 1536.
    expected = (MAP_SIZE + HIDDEN) * 1024 + 4 * 1024 * HIDDEN + HIDDEN * MAP_SIZE
    assert step == expected
    # features[:7] at 384x256, the recipe 1 encoder (0.144 G), plus the frame term (4.7 M)
    assert 0.1e9 < mobilenet_s8 < 0.2e9
    assert enc_s8 < enc  # stride 16 adds the trunk's blocks 5-10


def test_counting_macs_leaves_the_weights_alone() -> None:
    model = GazeLNN()  # train mode: a forward pass here would update batch-norm statistics
    before = {k: v.clone() for k, v in model.state_dict().items()}
    count_macs(model)
    assert model.training
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key
