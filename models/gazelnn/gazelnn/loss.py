"""KL-DTW (tSPM-Net): soft-DTW over KL divergences between fixation maps, padding masked out."""

from __future__ import annotations

import torch

from .model import SALIENCY_TEMPERATURE


def kl_cost_matrix(gt_prob: torch.Tensor, pred_logp: torch.Tensor) -> torch.Tensor:
    """D[b, i, j] = KL(gt_i || pred_j).

    gt_prob [B, N, M] (rows sum to 1), pred_logp [B, T, M] (log-probabilities) -> [B, N, T].
    """
    eps = 1e-8
    gt_entropy = (gt_prob * torch.log(gt_prob + eps)).sum(-1)  # [B, N]
    cross = torch.einsum("bnm,btm->bnt", gt_prob, pred_logp)  # sum_m gt * log pred
    return gt_entropy.unsqueeze(-1) - cross


def soft_dtw(cost: torch.Tensor, lengths: torch.Tensor, gamma: float) -> torch.Tensor:
    """Soft-DTW value of each [N, T] cost matrix, aligning the first lengths[b] rows with all T.

    A DTW cell only depends on the cells above and to its left, so reading R[len, T] ignores the
    padded rows below `len` exactly.
    """
    batch, n, t = cost.shape
    inf = torch.full((batch,), float("inf"), dtype=cost.dtype, device=cost.device)
    prev_row = [torch.zeros_like(inf)] + [inf] * t  # R[0, :]
    picked = torch.zeros_like(inf)
    for i in range(1, n + 1):
        row = [inf]
        for j in range(1, t + 1):
            options = torch.stack([prev_row[j - 1], prev_row[j], row[j - 1]], dim=-1)
            softmin = -gamma * torch.logsumexp(-options / gamma, dim=-1)
            row.append(cost[:, i - 1, j - 1] + softmin)
        picked = torch.where(lengths == i, row[t], picked)
        prev_row = row
    return picked


def kl_dtw_loss(
    pred_logp: torch.Tensor,
    gt_prob: torch.Tensor,
    mask: torch.Tensor,
    gamma: float = 0.1,
) -> torch.Tensor:
    """Mean over the batch of soft-DTW(KL) divided by the ground-truth length.

    pred_logp [B, T, M], gt_prob [B, N, M], mask [B, N] (True on real fixations, a prefix).
    """
    lengths = mask.sum(dim=1)
    cost = kl_cost_matrix(gt_prob, pred_logp)
    return (soft_dtw(cost, lengths, gamma) / lengths.clamp_min(1)).mean()


def step_consensus_kl_loss(
    pred_logp: torch.Tensor, gt_prob: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """Mean over real fixations of KL(consensus_t || pred_t), consensus_t being the mean of the
    subjects' step-t maps: the maps a decoder that takes each step's argmax wants (the batch
    holds one image's subjects, as in training).

    pred_logp [B, T, M], gt_prob [B, T, M], mask [B, T] (True on real fixations).
    """
    weights = mask.to(gt_prob.dtype).unsqueeze(-1)  # [B, T, 1]
    counts = weights.sum(dim=0)  # [T, 1]
    consensus = (gt_prob * weights).sum(dim=0) / counts.clamp_min(1)  # [T, M]
    eps = 1e-8
    kl = (consensus * (torch.log(consensus + eps) - pred_logp)).sum(-1)  # [B, T]
    return (kl * mask).sum() / mask.sum().clamp_min(1)


def pooled_saliency_kl_loss(
    features: torch.Tensor, gt_prob: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """KL(all real fixations' maps, pooled || softmax(T * features)): asks the encoder's
    one-channel map to be a saliency map of the image by itself.

    features [1, 1, H, W] in (-1, 1), gt_prob [B, N, M], mask [B, N].
    """
    weights = mask.to(gt_prob.dtype).unsqueeze(-1)
    pooled = (gt_prob * weights).sum(dim=(0, 1)) / weights.sum().clamp_min(1)  # [M]
    logp = torch.log_softmax(SALIENCY_TEMPERATURE * features.reshape(-1), dim=0)
    eps = 1e-8
    return (pooled * (torch.log(pooled + eps) - logp)).sum()
