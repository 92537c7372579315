"""Do two `gazepilot predict` outputs agree? Each image's fixations must lie within one map cell
of each other (the map is 48x32 cells over the image), in the same order.

    python3 tools/same_fixations.py x86_64.jsonl aarch64.jsonl
"""

from __future__ import annotations

import json
import sys

MAP_W, MAP_H = 48, 32


def load(path: str) -> dict[str, dict]:
    with open(path) as f:
        lines = [json.loads(text) for text in f if text.strip()]
    return {line["image"]: line for line in lines}


def main(a_path: str, b_path: str) -> int:
    a, b = load(a_path), load(b_path)
    if set(a) != set(b) or not a:
        print(f"different images: {sorted(a)} vs {sorted(b)}")
        return 1
    worst = 0.0
    for name, left in sorted(a.items()):
        right = b[name]
        cell = (left["width"] / MAP_W, left["height"] / MAP_H)
        if len(left["fixations"]) != len(right["fixations"]):
            print(f"{name}: {len(left['fixations'])} vs {len(right['fixations'])} fixations")
            return 1
        for i, (p, q) in enumerate(zip(left["fixations"], right["fixations"])):
            cells = max(abs(p[0] - q[0]) / cell[0], abs(p[1] - q[1]) / cell[1])
            worst = max(worst, cells)
            if cells > 1.0 + 1e-6:
                print(f"{name}: fixation {i + 1} at {p} vs {q}, {cells:.2f} cells apart")
                return 1
    print(f"{len(a)} images agree: fixations at most {worst:.2f} map cells apart")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
