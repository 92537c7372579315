"""Top-down maps of one world and seed side by side (the picture in POLICY.md).

    python -m gazepilot_policy.figure --out maps.png \\
        "static camera=runs/sim/learned/office-1/topdown-static.png" \\
        "reactive=runs/sim/reactive/office-1/topdown-active.png" \\
        "learned=runs/sim/learned/office-1/topdown-active.png"

Each panel is `title=path` of a map that `gazepilot sim --out` wrote.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.image as mpimg
import matplotlib.pyplot as plt


def side_by_side(panels: list[tuple[str, Path]], out: Path, title: str = "") -> None:
    if not panels:
        raise ValueError("no panels: expected `title=path` arguments")
    images = []
    for name, path in panels:
        if not path.is_file():
            raise FileNotFoundError(f"{name}: {path} does not exist (run `gazepilot sim --out`)")
        images.append(mpimg.imread(str(path)))
    fig, axes = plt.subplots(1, len(images), figsize=(4.5 * len(images), 4.8))
    for ax, (name, _), image in zip(list(getattr(axes, "flat", [axes])), panels, images):
        ax.imshow(image)
        ax.set_title(name)
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--title", default="")
    parser.add_argument("panels", nargs="+", help="title=path to a topdown PNG")
    args = parser.parse_args()
    panels = []
    for item in args.panels:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"{item!r}: expected title=path")
        panels.append((name, Path(path)))
    try:
        side_by_side(panels, args.out, args.title)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(str(e)) from e


if __name__ == "__main__":
    main()
