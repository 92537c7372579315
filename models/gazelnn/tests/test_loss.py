from __future__ import annotations

import torch

from gazelnn.data import target_maps
from gazelnn.loss import kl_cost_matrix, kl_dtw_loss, soft_dtw, step_consensus_kl_loss


def _maps(cells: list[tuple[float, float]]) -> torch.Tensor:
    return target_maps(torch.tensor([cells], dtype=torch.float32), sigma=1.5)


def test_identical_sequences_cost_nearly_nothing() -> None:
    cells = [(5.0, 5.0), (20.0, 30.0), (10.0, 40.0), (25.0, 8.0)] * 2
    gt = _maps(cells)
    loss = kl_dtw_loss(gt.log(), gt, torch.ones(1, 8, dtype=torch.bool))
    assert abs(float(loss)) < 1e-2


def test_shifted_sequences_cost_more_the_further_they_move() -> None:
    cells = [(5.0 + i, 5.0 + 4 * i) for i in range(8)]
    gt = _maps(cells)
    mask = torch.ones(1, 8, dtype=torch.bool)
    near = _maps([(r + 1.0, c + 1.0) for r, c in cells]).log()
    far = _maps([(r + 6.0, c + 6.0) for r, c in cells]).log()
    l_near, l_far = kl_dtw_loss(near, gt, mask), kl_dtw_loss(far, gt, mask)
    assert 0.05 < float(l_near) < float(l_far)


def test_padding_is_ignored() -> None:
    cells = [(5.0 + 2 * i, 5.0 + 3 * i) for i in range(8)]
    gt = _maps(cells)
    pred = _maps([(r + 2.0, c) for r, c in cells]).log()
    mask = torch.tensor([[True] * 5 + [False] * 3])
    garbage = gt.clone()
    garbage[:, 5:] = _maps([(30.0, 1.0)] * 8)[:, 5:]
    assert torch.allclose(kl_dtw_loss(pred, gt, mask), kl_dtw_loss(pred, garbage, mask))


def test_soft_dtw_approaches_hard_dtw() -> None:
    cost = torch.tensor([[[1.0, 5.0, 9.0], [4.0, 1.0, 7.0], [8.0, 6.0, 1.0]]])
    value = soft_dtw(cost, torch.tensor([3]), gamma=1e-3)
    assert abs(float(value) - 3.0) < 1e-2  # the diagonal path


def test_kl_costs_are_nonnegative_and_zero_on_equal_maps() -> None:
    gt = _maps([(3.0, 3.0), (20.0, 40.0)])
    cost = kl_cost_matrix(gt, gt.log())
    assert float(cost.min()) > -1e-5
    assert float(cost[0, 0, 0]) < 1e-4 and float(cost[0, 0, 1]) > 1.0


def test_loss_has_gradients() -> None:
    gt = _maps([(5.0, 5.0)] * 8)
    logits = torch.zeros(1, 8, gt.shape[-1], requires_grad=True)
    loss = kl_dtw_loss(torch.log_softmax(logits, -1), gt, torch.ones(1, 8, dtype=torch.bool))
    loss.backward()
    assert logits.grad is not None and float(logits.grad.abs().sum()) > 0


def test_step_consensus_is_smallest_at_the_subjects_mean_and_ignores_padding() -> None:
    a = _maps([(5.0 + i, 5.0 + 4 * i) for i in range(8)])
    b = _maps([(25.0 - i, 40.0 - 4 * i) for i in range(8)])
    gt = torch.cat([a, b])  # two subjects of one image
    mask = torch.ones(2, 8, dtype=torch.bool)
    mean = ((a + b) / 2).log().expand(2, -1, -1)
    at_a = a.log().expand(2, -1, -1)
    assert float(step_consensus_kl_loss(mean, gt, mask)) < 1e-4
    assert float(step_consensus_kl_loss(at_a, gt, mask)) > 0.5
    # Subject b's last three steps are padding: filling them with garbage changes nothing.
    mask[1, 5:] = False
    garbage = gt.clone()
    garbage[1, 5:] = _maps([(30.0, 1.0)] * 8)[0, 5:]
    assert torch.allclose(
        step_consensus_kl_loss(at_a, gt, mask), step_consensus_kl_loss(at_a, garbage, mask)
    )


def test_pooled_saliency_is_smallest_when_the_encoder_map_matches_the_fixations() -> None:
    from gazelnn.loss import SALIENCY_TEMPERATURE, pooled_saliency_kl_loss

    gt = torch.cat([_maps([(8.0, 10.0)] * 8), _maps([(20.0, 36.0)] * 8)])
    mask = torch.ones(2, 8, dtype=torch.bool)
    pooled = gt.mean(dim=(0, 1)).reshape(1, 1, 32, 48)
    # The features whose softmax(T * f) is the pooled map (beyond tanh's range; no matter here).
    matching = pooled.log() / SALIENCY_TEMPERATURE
    matching = matching - matching.max()
    flat = torch.zeros(1, 1, 32, 48)
    elsewhere = torch.full((1, 1, 32, 48), -1.0)
    elsewhere[..., 30, 2] = 0.0
    losses = [float(pooled_saliency_kl_loss(f, gt, mask)) for f in (matching, flat, elsewhere)]
    assert losses[0] < 1e-4 < losses[1] < losses[2]
