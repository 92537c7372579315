"""Plot a run's curves: python -m gazelnn.plot runs/main/history.json --out loss-curve.png

The losses, and beside them validation ScanMatch where the run scored it (`train --gazepilot`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def plot(history: list[dict], out: Path, title: str) -> None:
    epochs = [h["epoch"] for h in history]
    scored = [h for h in history if "val_scanmatch" in h]
    fig, axes = plt.subplots(1, 2 if scored else 1, figsize=(11 if scored else 6, 3.6), dpi=120)
    ax = axes[0] if scored else axes
    ax.plot(epochs, [h["train"] for h in history], label="train", color="#1f77b4")
    ax.plot(epochs, [h["val"] for h in history], label="validation", color="#d62728", marker="o")
    best = min(history, key=lambda h: h["val"])
    ax.annotate(f"best {best['val']:.3f} (epoch {best['epoch']})", (best["epoch"], best["val"]),
                textcoords="offset points", xytext=(0, 12), ha="center", fontsize=8)
    ax.set_xlabel("epoch")
    ax.set_ylabel("KL-DTW loss per fixation")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    if scored:
        right = axes[1]
        values = [h["val_scanmatch"] for h in scored]
        right.plot([h["epoch"] for h in scored], values, color="#2ca02c", marker="o")
        top = max(scored, key=lambda h: h["val_scanmatch"])
        right.annotate(f"best {top['val_scanmatch']:.3f} (epoch {top['epoch']})",
                       (top["epoch"], top["val_scanmatch"]), textcoords="offset points",
                       xytext=(0, 10), ha="center", fontsize=8)
        right.set_xlabel("epoch")
        right.set_ylabel("validation ScanMatch (gazepilot eval)")
        right.set_title("the selection metric", fontsize=9)
        right.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("history", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--title", default="GazeLNN on OSIE (train 560 / val 70 images)")
    args = p.parse_args()
    plot(json.loads(args.history.read_text()), args.out, args.title)


if __name__ == "__main__":
    main()
