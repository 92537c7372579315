"""How far can GazeLNN's decoder go with perfect maps? A leave-one-out human ceiling.

GazeLNN predicts one map per step and gazepilot takes each map's argmax with inhibition of
return. This script replaces the network by the other subjects' fixations on the same image and
decodes them the same way, so its score bounds what better training of this model family can
reach with this decoder:

- `per-step`: map t is a sum of Gaussians at the other subjects' t-th fixations (what a
  perfectly trained step would predict under the KL loss to averaged targets);
- `pooled`: every step sees all the other subjects' fixations (a perfect saliency map, no order).

It writes the scanpath pairs in the schema of `gazepilot metrics` (which scores them, so both use
one ScanMatch):

    python -m gazelnn.ceiling --data ../../../shared/datasets/osie --split val --mode per-step \\
        | ../../target/release/gazepilot metrics - | python -m gazelnn.ceiling --summarise

`--chart PNG` runs the ceilings, the train-split prior and `gazepilot eval` for the model and the
baselines itself, and draws their mean ScanMatch as bars (MODEL.md's picture).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from .data import MIN_FIXATIONS, to_cell
from .model import MAP_H, MAP_W, STEPS
from .model import gaussian_map as target_gaussians


def gaussian_map(cells: list[tuple[float, float]]) -> np.ndarray:
    """Sum of the training targets' Gaussians at (row, col) positions in map cells."""
    points = torch.tensor(cells, dtype=torch.float32).reshape(-1, 2)
    out = torch.zeros(MAP_H, MAP_W)
    for chunk in torch.split(points, 2048):  # bounds the [N, MAP_H, MAP_W] intermediate
        out += target_gaussians(chunk[:, 0], chunk[:, 1]).sum(dim=0)
    return out.numpy()


def argmax_inhibited(values: np.ndarray, earlier: list[tuple[int, int]], radius: float) -> int:
    """gazepilot's decoder: the largest cell farther than `radius` cells from every earlier
    fixation (first on ties); the plain argmax when every cell is inhibited."""
    flat = values.reshape(-1)
    if radius > 0 and earlier:
        rows, cols = np.divmod(np.arange(flat.size), MAP_W)
        free = np.ones(flat.size, dtype=bool)
        for r, c in earlier:
            free &= (rows - r) ** 2 + (cols - c) ** 2 >= radius**2
        if free.any():
            return int(np.flatnonzero(free)[np.argmax(flat[free])])
    return int(np.argmax(flat))


def decode(maps: list[np.ndarray], radius: float) -> list[tuple[int, int]]:
    chosen: list[tuple[int, int]] = []
    for m in maps:
        chosen.append(divmod(argmax_inhibited(m, chosen, radius), MAP_W))
    return chosen


def step_maps(scanpaths: list[list[tuple[float, float]]], per_step: bool) -> list[np.ndarray]:
    """The 8 maps decoded from a set of scanpaths (in cells): map t from their t-th fixations,
    or (pooled, or where none has a t-th) from all of them."""
    pooled = gaussian_map([c for path in scanpaths for c in path])
    maps = []
    for t in range(STEPS):
        at_t = [path[t] for path in scanpaths if len(path) > t]
        maps.append(gaussian_map(at_t) if per_step and at_t else pooled)
    return maps


def kept_scanpaths(entry: dict) -> list[list]:
    return [s["fixations"] for s in entry["subjects"] if len(s["fixations"]) >= MIN_FIXATIONS]


def ceiling_pairs(
    data: dict, images: set[str], mode: str, radius: float, prior_images: set[str] | None = None
) -> dict:
    """Each kept subject's first 8 fixations (0-based px) against a decoded scanpath: from the
    other kept subjects of the same image (`per-step`, `pooled`), or, for `prior-per-step` and
    `prior-pooled`, from every kept subject of `prior_images` (one image-blind scanpath: the
    dataset's centre bias and its order)."""
    width, height = float(data["image_width"]), float(data["image_height"])
    cell_w, cell_h = width / MAP_W, height / MAP_H
    per_step = mode.endswith("per-step")

    def cells(path: list) -> list[tuple[float, float]]:
        return [to_cell(f[0], f[1], width, height) for f in path[:STEPS]]

    def to_pixels(chosen: list[tuple[int, int]]) -> list[list[float]]:
        return [[(c + 0.5) * cell_w, (r + 0.5) * cell_h, 0.0] for r, c in chosen]

    prior = None
    if mode.startswith("prior"):
        if not prior_images:
            raise ValueError(f"mode {mode!r} needs the images to build the prior from")
        paths = [
            cells(p)
            for e in data["images"]
            if e["image"] in prior_images
            for p in kept_scanpaths(e)
        ]
        prior = to_pixels(decode(step_maps(paths, per_step), radius))
    pairs = []
    for entry in data["images"]:
        if entry["image"] not in images:
            continue
        kept = kept_scanpaths(entry)
        for i, reference in enumerate(kept):
            if prior is None:
                others = [cells(o) for j, o in enumerate(kept) if j != i]
                predicted = to_pixels(decode(step_maps(others, per_step), radius))
            else:
                predicted = prior
            truth = [[f[0] - 1.0, f[1] - 1.0, f[2]] for f in reference[:STEPS]]
            pairs.append({"a": truth, "b": predicted})
    return {"width": width, "height": height, "pairs": pairs}


def scanmatch_scores(metric_lines: list[str]) -> list[float]:
    """The ScanMatch of each `gazepilot metrics` line."""
    scores = [json.loads(line)["scanmatch"] for line in metric_lines if line.strip()]
    if not scores:
        raise SystemExit("no `gazepilot metrics` lines on stdin")
    return scores


def summarise(lines: list[str]) -> str:
    scores = scanmatch_scores(lines)
    mean = sum(scores) / len(scores)
    std = math.sqrt(sum((s - mean) ** 2 for s in scores) / len(scores))
    return f"ScanMatch {mean:.3f} ({std:.3f}) over {len(scores)} pairs"


def measure(data_dir: Path, split: str, gazepilot: Path, radius: float) -> dict[str, float]:
    """Mean ScanMatch of the baselines, the embedded model, the humans and both ceilings."""

    def run(args: list[str], stdin: str | None = None) -> str:
        done = subprocess.run(
            [str(gazepilot), *args], input=stdin, capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise SystemExit(f"{gazepilot} {' '.join(args)} failed: {done.stderr.strip()}")
        return done.stdout

    common = ["eval", "--dataset", str(data_dir), "--split", split, "--json"]
    scores = {}
    for label, extra in (
        ("centre", ["--baseline", "center"]),
        ("Itti-Koch", ["--baseline", "itti-koch"]),
        ("GazeLNN", ["--inhibition-radius", str(radius)]),
    ):
        result = json.loads(run(common + extra))
        scores[label] = result["model"]["scanmatch"]["mean"]
    scores["human"] = result["human"]["scanmatch"]["mean"]
    data = json.loads((data_dir / "fixations.json").read_text())
    splits = json.loads((data_dir / "split.json").read_text())
    images, train = set(splits[split]), set(splits["train"])
    for label, mode in (
        ("train-split prior, per step", "prior-per-step"),
        ("ceiling, pooled", "pooled"),
        ("ceiling, per step", "per-step"),
    ):
        pairs = json.dumps(ceiling_pairs(data, images, mode, radius, train))
        metric_scores = scanmatch_scores(run(["metrics", "-"], pairs).splitlines())
        scores[label] = sum(metric_scores) / len(metric_scores)
    order = [
        "centre",
        "train-split prior, per step",
        "Itti-Koch",
        "GazeLNN",
        "human",
        "ceiling, pooled",
        "ceiling, per step",
    ]
    return {k: scores[k] for k in order}


def draw_chart(scores: dict[str, float], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def colour(label: str) -> str:
        if label == "GazeLNN":
            return "#d62728"
        if label == "human":
            return "#1f77b4"
        return "#2ca02c" if label.startswith("ceiling") else "#b0b0b0"

    labels = list(scores)
    colours = [colour(k) for k in labels]
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=120)
    bars = ax.barh(labels, [scores[k] for k in labels], color=colours)
    for bar, k in zip(bars, labels):
        ax.text(
            bar.get_width() + 0.005,
            bar.get_y() + bar.get_height() / 2,
            f"{scores[k]:.3f}",
            va="center",
            fontsize=8,
        )
    if "human" in scores:
        ax.axvline(scores["human"], color="#1f77b4", linestyle="--", linewidth=1)
    ax.set_xlim(0, max(scores.values()) * 1.15)
    ax.invert_yaxis()
    ax.set_xlabel("mean ScanMatch (higher is better)")
    ax.set_title(title, fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, help="dataset folder (fixations.json, split.json)")
    p.add_argument("--split", default="val")
    p.add_argument(
        "--mode",
        choices=["per-step", "pooled", "prior-per-step", "prior-pooled"],
        default="per-step",
        help="prior-*: an image-blind scanpath from the train split",
    )
    p.add_argument("--radius", type=float, default=3.0, help="inhibition radius in map cells")
    p.add_argument(
        "--summarise",
        action="store_true",
        help="read `gazepilot metrics` lines on stdin and print the mean ScanMatch",
    )
    p.add_argument(
        "--chart",
        type=Path,
        metavar="PNG",
        help="score everything with gazepilot and draw the bars into PNG",
    )
    p.add_argument(
        "--gazepilot",
        type=Path,
        default=Path("../../target/release/gazepilot"),
        help="the gazepilot binary --chart runs",
    )
    args = p.parse_args(argv)
    if args.summarise:
        print(summarise(sys.stdin.readlines()))
        return
    if args.data is None:
        p.error("--data is needed unless --summarise")
    for name in ("fixations.json", "split.json"):
        if not (args.data / name).is_file():
            p.error(f"{args.data / name} not found: --data wants a folder in the OSIE layout")
    data = json.loads((args.data / "fixations.json").read_text())
    split = json.loads((args.data / "split.json").read_text())
    splits = [k for k, v in split.items() if isinstance(v, list)]
    if args.split not in splits:
        p.error(f"split {args.split!r} is not in split.json (it has {', '.join(splits)})")
    if args.chart:
        if not args.gazepilot.is_file():
            p.error(f"--gazepilot {args.gazepilot}: no such file (cargo build --release)")
        scores = measure(args.data, args.split, args.gazepilot, args.radius)
        title = (
            f"OSIE {args.split} split, inhibition radius {args.radius:g}\n"
            "ceilings: the other subjects' fixations through gazepilot's decoder"
        )
        draw_chart(scores, args.chart, title)
        print(json.dumps(scores))
        return
    pairs = ceiling_pairs(data, set(split[args.split]), args.mode, args.radius, set(split["train"]))
    json.dump(pairs, sys.stdout)


if __name__ == "__main__":
    main()
