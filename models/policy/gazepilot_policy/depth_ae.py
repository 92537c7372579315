"""Our depth encoder: the encoder half of an autoencoder trained on rendered depth, then frozen
(the paper's pretrained DCE is not reachable here)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .network import DepthDecoder, DepthEncoder
from .progress import Progress


@dataclass
class DepthFit:
    encoder: DepthEncoder
    train_mse: float
    held_out_mse: float
    # Two rows of held-out frames: the rendered depth and its reconstruction (for a picture).
    samples: tuple[np.ndarray, np.ndarray]


def train(
    frames: np.ndarray,
    features: int,
    epochs: int,
    batch: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
) -> DepthFit:
    """`frames`: (M, 54, 96) depth as bytes. A tenth is held out to report the error."""
    if len(frames) < 20:
        raise ValueError(f"{len(frames)} depth frames: expected at least 20")
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    order = torch.randperm(len(frames), generator=generator).numpy()
    held = max(len(frames) // 10, 1)
    held_out, train_idx = order[:held], order[held:]
    encoder = DepthEncoder(features)
    decoder = DepthDecoder(encoder, features)
    params = [*encoder.parameters(), *decoder.parameters()]
    optimiser = torch.optim.Adam(params, lr=lr)

    def as_tensor(idx: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(frames[idx]).float().div_(255.0).unsqueeze(1)

    batches = max(len(train_idx) // batch, 1)
    progress = Progress("depth autoencoder", epochs * batches)
    train_mse = float("nan")
    for epoch in range(epochs):
        np.random.default_rng(seed + epoch).shuffle(train_idx)
        total = 0.0
        for i in range(batches):
            x = as_tensor(train_idx[i * batch : (i + 1) * batch])
            loss = F.mse_loss(decoder(encoder(x)), x)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item()
            progress.update(epoch * batches + i + 1, mse=loss.item())
        train_mse = total / batches
    progress.close()
    with torch.no_grad():
        x = as_tensor(held_out[:512])
        y = decoder(encoder(x))
        held_out_mse = F.mse_loss(y, x).item()
        samples = (x[:6, 0].numpy(), y[:6, 0].numpy())
    encoder.eval()
    return DepthFit(encoder, train_mse, held_out_mse, samples)
