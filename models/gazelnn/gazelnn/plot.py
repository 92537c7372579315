"""Plot a run's loss curves: python -m gazelnn.plot runs/main/history.json --out loss-curve.png"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot(history: list[dict], out: Path, title: str) -> None:
    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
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
