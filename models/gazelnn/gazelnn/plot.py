"""Plot a run's curves: python -m gazelnn.plot runs/main/history.json --out loss-curve.png

The losses, and beside them validation ScanMatch where the run scored it (`train --gazepilot`):
one line per set when several trained together, each set's human agreement dashed where the
history holds it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

SET_PREFIX = "val_scanmatch_"


def scored_sets(history: list[dict]) -> list[str]:
    """The sets a history scored apart (`val_scanmatch_SET` keys), in the order first seen."""
    names: list[str] = []
    for row in history:
        names += [k[len(SET_PREFIX) :] for k in row if k.startswith(SET_PREFIX)]
    return list(dict.fromkeys(names))


def plot(history: list[dict], out: Path, title: str) -> None:
    epochs = [h["epoch"] for h in history]
    scored = [h for h in history if "val_scanmatch" in h]
    fig, axes = plt.subplots(1, 2 if scored else 1, figsize=(11 if scored else 6, 3.6), dpi=120)
    ax = axes[0] if scored else axes
    ax.plot(epochs, [h["train"] for h in history], label="train", color="#1f77b4")
    ax.plot(epochs, [h["val"] for h in history], label="validation", color="#d62728", marker="o")
    best = min(history, key=lambda h: h["val"])
    ax.annotate(
        f"best {best['val']:.3f} (epoch {best['epoch']})",
        (best["epoch"], best["val"]),
        textcoords="offset points",
        xytext=(0, 12),
        ha="center",
        fontsize=8,
    )
    ax.set_xlabel("epoch")
    ax.set_ylabel("KL-DTW loss per fixation")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    if scored:
        right = axes[1]
        x = [h["epoch"] for h in scored]
        sets = scored_sets(scored)
        for i, name in enumerate(sets or [None]):
            key = f"{SET_PREFIX}{name}" if name else "val_scanmatch"
            colour = f"C{i + 2}"
            right.plot(
                x,
                [h.get(key, float("nan")) for h in scored],
                color=colour,
                marker="o",
                label=name or "model",
            )
            human = [h[f"val_human_{name}"] for h in scored if f"val_human_{name}" in h]
            if human:
                right.axhline(
                    human[-1], color=colour, linestyle="--", linewidth=1, label=f"{name} human"
                )
        select = "val_human_ratio" if "val_human_ratio" in scored[0] else "val_scanmatch"
        top = max(scored, key=lambda h: h[select])
        right.axvline(top["epoch"], color="grey", linewidth=0.8)
        right.set_title(f"selected: epoch {top['epoch']} ({select} {top[select]:.3f})", fontsize=9)
        right.set_xlabel("epoch")
        right.set_ylabel("validation ScanMatch (gazepilot eval)")
        right.grid(alpha=0.3)
        if sets:
            right.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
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
