"""Pictures of a training run: the curves, and what the depth autoencoder keeps."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def curves(c, path: Path) -> None:
    """Return, success and collisions, h and the losses against env steps."""
    steps = np.array(c.steps) / 1e3
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    axes[0, 0].plot(steps, c.episode_return)
    axes[0, 0].set_title("mean episode return")
    axes[0, 1].plot(steps, c.success, label="goal reached")
    axes[0, 1].plot(steps, c.collisions, label="collision")
    axes[0, 1].set_ylim(0, 1)
    axes[0, 1].legend()
    axes[0, 1].set_title("episodes ending in")
    axes[1, 0].plot(steps, c.heatmap_reward)
    axes[1, 0].set_title("mean h per step (fixations near the image centre)")
    axes[1, 1].plot(steps, c.policy_loss, label="policy")
    axes[1, 1].plot(steps, c.value_loss, label="value")
    axes[1, 1].set_yscale("symlog", linthresh=1e-3)
    axes[1, 1].legend()
    axes[1, 1].set_title("PPO losses")
    for ax in axes[1]:
        ax.set_xlabel("PPO env steps (thousands)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def depth_samples(samples: tuple[np.ndarray, np.ndarray], path: Path) -> None:
    """Held-out depth frames (top) and the autoencoder's reconstructions (bottom)."""
    rendered, rebuilt = samples
    n = len(rendered)
    fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 3))
    for i in range(n):
        for row, image in enumerate((rendered[i], rebuilt[i])):
            axes[row, i].imshow(image, cmap="viridis", vmin=0, vmax=1)
            axes[row, i].axis("off")
    axes[0, 0].set_title("rendered", loc="left")
    axes[1, 0].set_title("reconstructed", loc="left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
