"""Tables of `gazepilot sim --compare --worlds ... --seeds ... --json` sweeps, one per policy.

    python -m gazepilot_policy.compare reactive=runs/sim/reactive.json learned=runs/sim/learned.json

Prints a markdown table per world and seed (goal reached, collisions, voxels, fixation voxels and
mean h of the static and the active camera, for each policy), then the totals and medians: what
POLICY.md and the README show.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def load(path: Path) -> list[dict]:
    try:
        pairs = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"{path}: {e}") from e
    if not isinstance(pairs, list) or not all("static" in p and "active" in p for p in pairs):
        raise SystemExit(f"{path}: not the output of `gazepilot sim --compare --seeds ... --json`")
    return pairs


def ratio(active: float, static: float) -> float:
    return active / static if static else float("inf")


def _flight(s: dict) -> str:
    goal = "yes" if s["goal_reached"] else "no"
    h = s.get("mean_h")
    shown = f"{h:.4f}" if h is not None else "-"
    return f"{goal}, {s['collisions']}, {s['voxels_total']}, {s['fixation_voxels']}, {shown}"


def table(runs: dict[str, list[dict]]) -> str:
    names = list(runs)
    header = ["world", "seed"]
    for name in names:
        header += [f"{name} static", f"{name} active", f"{name} fixation ratio"]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + " --- |" * len(header),
    ]
    keyed = {name: {(p["world"], p["seed"]): p for p in pairs} for name, pairs in runs.items()}
    keys = sorted(set().union(*[set(k) for k in keyed.values()]))
    for world, seed in keys:
        row = [world, str(seed)]
        for name in names:
            p = keyed[name].get((world, seed))
            if p is None:
                row += ["-", "-", "-"]
                continue
            r = ratio(p["active"]["fixation_voxels"], p["static"]["fixation_voxels"])
            row += [_flight(p["static"]), _flight(p["active"]), f"{r:.2f}x"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def summary(name: str, pairs: list[dict]) -> str:
    n = len(pairs)
    out = []
    for camera in ("static", "active"):
        goals = sum(p[camera]["goal_reached"] for p in pairs)
        collided = sum(p[camera]["collisions"] > 0 for p in pairs)
        hs = [p[camera]["mean_h"] for p in pairs if p[camera].get("mean_h") is not None]
        mean_h = f"{statistics.mean(hs):.4f}" if hs else "-"
        label = camera
        out.append(
            f"{name} {label}: goal in {goals}/{n}, a collision in {collided}/{n}, mean h {mean_h}"
        )
    by_world: dict[str, list[dict]] = {}
    for p in pairs:
        by_world.setdefault(p["world"], []).append(p)
    for world, ps in sorted(by_world.items()):
        goals = sum(p["active"]["goal_reached"] for p in ps)
        out.append(f"{name} active, {world}: goal in {goals}/{len(ps)}")
    fix = [ratio(p["active"]["fixation_voxels"], p["static"]["fixation_voxels"]) for p in pairs]
    tot = [ratio(p["active"]["voxels_total"], p["static"]["voxels_total"]) for p in pairs]
    out.append(
        f"{name}: median active/static ratio, fixation voxels {statistics.median(fix):.2f}x, "
        f"all voxels {statistics.median(tot):.2f}x"
    )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="name=sweep.json")
    args = parser.parse_args()
    runs = {}
    for item in args.runs:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"{item!r}: expected name=path")
        runs[name] = load(Path(path))
    print("Each flight: goal reached, collisions, voxels, fixation voxels, mean h.\n")
    print(table(runs))
    print()
    for name, pairs in runs.items():
        print(summary(name, pairs))


if __name__ == "__main__":
    main()
