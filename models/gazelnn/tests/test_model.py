from __future__ import annotations

import torch

from gazelnn.model import HIDDEN, MAP_H, MAP_SIZE, MAP_W, STEPS, GazeLNN, centre_map, count_macs


def test_encoder_and_step_shapes() -> None:
    model = GazeLNN().eval()
    with torch.no_grad():
        feats = model.encoder(torch.zeros(1, 3, 256, 384))
        assert feats.shape == (1, 1, MAP_H, MAP_W)
        assert feats.abs().max() <= 1.0  # tanh output
        logits, hidden = model.step(feats, centre_map(5), torch.zeros(5, HIDDEN), torch.ones(5, 1))
        assert logits.shape == (5, MAP_SIZE) and hidden.shape == (5, HIDDEN)
        out = model(torch.zeros(1, 3, 256, 384), torch.ones(3, STEPS))
    assert out.shape == (3, STEPS, MAP_SIZE)
    assert torch.allclose(out.exp().sum(-1), torch.ones(3, STEPS), atol=1e-5)


def test_dt_changes_the_prediction() -> None:
    """Subjects differ only by their dt sequences; the liquid time gate must see them."""
    torch.manual_seed(0)
    model = GazeLNN().eval()
    dts = torch.stack([torch.full((STEPS,), 0.2), torch.full((STEPS,), 3.0)])
    with torch.no_grad():
        out = model(torch.randn(1, 3, 256, 384), dts)
    assert not torch.allclose(out[0, 1:], out[1, 1:])


def test_centre_map_peaks_at_the_centre() -> None:
    m = centre_map(1)[0]
    row, col = divmod(int(m.argmax()), MAP_W)
    assert (row, col) in {(15, 23), (15, 24), (16, 23), (16, 24)}
    # The centre falls on a cell corner, half a cell from the four nearest cell centres.
    assert abs(float(m.max()) - float(torch.exp(torch.tensor(-0.5 / (2 * 1.5**2))))) < 1e-5


def test_mac_count_matches_the_layer_sizes() -> None:
    enc, step = count_macs(GazeLNN())
    # The step is dominated by its linear layers: (4*1536 + 512) -> 1024, 4 heads 1024 -> 512,
    # 512 -> 1536.
    expected = (4 * MAP_SIZE + HIDDEN) * 1024 + 4 * 1024 * HIDDEN + HIDDEN * MAP_SIZE
    assert step == expected
    assert 0.1e9 < enc < 0.2e9


def test_counting_macs_leaves_the_weights_alone() -> None:
    model = GazeLNN()  # train mode: a forward pass here would update batch-norm statistics
    before = {k: v.clone() for k, v in model.state_dict().items()}
    count_macs(model)
    assert model.training
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key
