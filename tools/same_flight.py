"""Did two `gazepilot sim --json` flights of one seed fly the same mission? Everything but what
measures the machine (latencies, wall time) and what was written about the flight (an MCAP
recording's summary) must be equal; floats within 1e-6 relative, since another CPU's kernels
may round GazeLNN's last bits differently.

    python3 tools/same_flight.py x86_64-sim.json aarch64-sim.json
"""

from __future__ import annotations

import json
import math
import sys

NOT_THE_FLIGHT = {"latency", "wall_s", "recording"}


def differences(a: object, b: object, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b)):
            if key in NOT_THE_FLIGHT and not path:
                continue
            out += differences(a.get(key), b.get(key), f"{path}.{key}")
        return out
    if isinstance(a, float) or isinstance(b, float):
        if (
            isinstance(a, (int, float))
            and isinstance(b, (int, float))
            and math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)
        ):
            return []
    elif a == b:
        return []
    return [f"{path or '.'}: {a!r} vs {b!r}"]


def main(a_path: str, b_path: str) -> int:
    with open(a_path) as f:
        a = json.load(f)
    with open(b_path) as f:
        b = json.load(f)
    found = differences(a, b)
    if found:
        print("the flights differ:\n  " + "\n  ".join(found))
        return 1
    print(
        f"same flight: {a['world']} seed {a['seed']}, {a['time_s']} s, "
        f"path {a['path_length_m']:.2f} m, {a['fixation_voxels']} fixation voxels"
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
