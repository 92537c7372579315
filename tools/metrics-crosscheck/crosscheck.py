"""Writes tests/fixtures/metrics/osie_crosscheck.json: fixed OSIE scanpath pairs scored by
independent public implementations, which the Rust metrics must reproduce.

- Levenshtein: the `Levenshtein` package on the grid strings.
- ScanMatch: GazeParser's ScanMatch (Needleman-Wunsch and normalisation, a port of the MATLAB
  original) fed with the 12x8 grid symbols of gazepilot's convention.
- Hausdorff: scipy.spatial.distance.directed_hausdorff, both ways.
- Fréchet: similaritymeasures.frechet_dist (discrete Fréchet).
- DTW and FastDTW: fastdtw.dtw and fastdtw.fastdtw (radius 1) with the Euclidean distance.
- TDE: a direct port of Fahimi & Bruce's reference (k = 3, mean mode, a = reference).

Usage (from the repository root):
    python3 -m venv /tmp/metrics-crosscheck-venv
    /tmp/metrics-crosscheck-venv/bin/pip install --no-deps -r tools/metrics-crosscheck/requirements.txt
    /tmp/metrics-crosscheck-venv/bin/python tools/metrics-crosscheck/crosscheck.py \
        --osie ../shared/datasets/osie --out tests/fixtures/metrics/osie_crosscheck.json
"""

from __future__ import annotations

import argparse
import json
import math
from importlib.metadata import version
from pathlib import Path

import fastdtw
import Levenshtein
import numpy as np
import similaritymeasures
from GazeParser.ScanMatch import ScanMatch
from scipy.spatial.distance import directed_hausdorff, euclidean

GRID_COLS, GRID_ROWS = 12, 8
THRESHOLD = 3.5
TDE_K = 3
TEMPORAL_BIN_MS = 50.0
# (test-split image index, reference subject index, compared subject index, cut to 8?)
PAIRS = [(i, a, b, cut) for i in range(6) for (a, b) in ((0, 1), (5, 11)) for cut in (False, True)]
# Plus, uncut, the two longest scanpaths of the test images with the longest ones: long enough
# for FastDTW's coarsening to restrict the path, where it departs from exact DTW.
LONG_PAIRS = 8
# Plus long sequences made of OSIE data, subjects 1-5 one after another against subjects 6-10,
# on a few test images: enough points for several FastDTW levels.
CONCATENATED = (0, 1, 2)

Fixations = list[list[float]]


def grid_symbols(fix: Fixations, width: float, height: float) -> list[int]:
    """gazepilot's convention: row * 12 + col, col = floor(x * 12 / W), clamped."""
    out = []
    for x, y, _ in fix:
        col = min(max(math.floor(x * GRID_COLS / width), 0), GRID_COLS - 1)
        row = min(max(math.floor(y * GRID_ROWS / height), 0), GRID_ROWS - 1)
        out.append(row * GRID_COLS + col)
    return out


def binned(symbols: list[int], fix: Fixations) -> list[int]:
    """GazeParser's temporal binning: repeat round(duration / bin) times (numpy rounding)."""
    repeats = np.round(np.array([f[2] for f in fix]) / TEMPORAL_BIN_MS).astype(int)
    return [s for s, r in zip(symbols, repeats) for _ in range(r)]


def tde(reference: np.ndarray, compared: np.ndarray, k: int) -> float:
    """Fahimi & Bruce's TDE, mean mode: each compared k-window's nearest reference k-window."""
    ref_windows = [reference[i : i + k] for i in range(len(reference) - k + 1)]
    distances = []
    for window in (compared[i : i + k] for i in range(len(compared) - k + 1)):
        distances.append(min(np.linalg.norm(window - r) for r in ref_windows) / k)
    return float(sum(distances) / len(distances))


def score(a: Fixations, b: Fixations, width: float, height: float, matcher: ScanMatch) -> dict:
    pa = np.array([f[:2] for f in a], dtype=float)
    pb = np.array([f[:2] for f in b], dtype=float)
    sa, sb = grid_symbols(a, width, height), grid_symbols(b, width, height)
    text_a = "".join(chr(0x4E00 + s) for s in sa)
    text_b = "".join(chr(0x4E00 + s) for s in sb)
    scanmatch, _, _ = matcher.match(np.array(sa), np.array(sb))
    binned_a, binned_b = binned(sa, a), binned(sb, b)
    scanmatch_bin, _, _ = matcher.match(np.array(binned_a), np.array(binned_b))
    fast, _ = fastdtw.fastdtw(pa, pb, radius=1, dist=euclidean)
    exact, _ = fastdtw.dtw(pa, pb, dist=euclidean)
    return {
        "levenshtein": Levenshtein.distance(text_a, text_b),
        "scanmatch": float(scanmatch),
        "scanmatch_bin50": float(scanmatch_bin),
        "hausdorff": max(directed_hausdorff(pa, pb)[0], directed_hausdorff(pb, pa)[0]),
        "frechet": float(similaritymeasures.frechet_dist(pa, pb)),
        "dtw": float(exact),
        "fastdtw": float(fast),
        "tde": tde(pa, pb, TDE_K),
    }


def check_gazeparser_grid(matcher: ScanMatch, fixations: list[Fixations], width: int, height: int) -> None:
    """GazeParser's own pixel-to-symbol mask agrees with the floor convention on whole pixels."""
    for fix in fixations:
        whole = np.array([[math.floor(x), math.floor(y), d] for x, y, d in fix], dtype=float)
        theirs = matcher.fixationToSequence(whole).astype(int).tolist()
        ours = grid_symbols(whole.tolist(), width, height)
        assert theirs == ours, (theirs, ours)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--osie", type=Path, required=True, help="the OSIE dataset directory")
    parser.add_argument("--out", type=Path, required=True, help="the fixture to write")
    args = parser.parse_args()

    data = json.loads((args.osie / "fixations.json").read_text())
    split = json.loads((args.osie / "split.json").read_text())
    width, height = data["image_width"], data["image_height"]
    by_name = {img["image"]: img for img in data["images"]}
    matcher = ScanMatch(Xres=width, Yres=height, Xbin=GRID_COLS, Ybin=GRID_ROWS, Threshold=THRESHOLD)

    chosen = list(PAIRS)
    longest = []
    for index, name in enumerate(split["test"]):
        lengths = sorted(((len(s["fixations"]), k) for k, s in enumerate(by_name[name]["subjects"])), reverse=True)
        longest.append((lengths[1][0], index, lengths[0][1], lengths[1][1]))
    for _, index, ref, cmp in sorted(longest, reverse=True)[:LONG_PAIRS]:
        chosen.append((index, ref, cmp, False))

    pairs = []
    for index in CONCATENATED:
        image = by_name[split["test"][index]]
        a = [[x - 1.0, y - 1.0, float(d)] for s in image["subjects"][0:5] for x, y, d in s["fixations"]]
        b = [[x - 1.0, y - 1.0, float(d)] for s in image["subjects"][5:10] for x, y, d in s["fixations"]]
        a = [[round(x, 6), round(y, 6), d] for x, y, d in a]
        b = [[round(x, 6), round(y, 6), d] for x, y, d in b]
        expected = score(a, b, width, height, matcher)
        pairs.append({"image": image["image"], "reference_subject": "1-5", "compared_subject": "6-10", "a": a, "b": b, "expected": expected})
    for image_index, ref, cmp, cut in chosen:
        image = by_name[split["test"][image_index]]

        def scanpath(subject: int) -> Fixations:
            # OSIE is in 1-based MATLAB pixels; gazepilot scores 0-based pixels.
            fix = [[round(x - 1.0, 6), round(y - 1.0, 6), float(d)] for x, y, d in image["subjects"][subject]["fixations"]]
            return fix[:8] if cut else fix

        a, b = scanpath(ref), scanpath(cmp)
        check_gazeparser_grid(matcher, [a, b], width, height)
        pairs.append(
            {
                "image": image["image"],
                "reference_subject": image["subjects"][ref]["subject"],
                "compared_subject": image["subjects"][cmp]["subject"],
                "a": a,
                "b": b,
                "expected": score(a, b, width, height, matcher),
            }
        )

    packages = ["numpy", "scipy", "fastdtw", "similaritymeasures", "Levenshtein", "GazeParser"]
    fixture = {
        "generated_by": "tools/metrics-crosscheck/crosscheck.py",
        "source": "OSIE test split (Xu et al. 2014, MIT License), coordinates minus 1 (0-based pixels)",
        "packages": {name: version(name) for name in packages},
        "scanmatch_bin50": f"ScanMatch with a {TEMPORAL_BIN_MS:g} ms temporal bin",
        "width": width,
        "height": height,
        "pairs": pairs,
    }
    args.out.write_text(json.dumps(fixture, separators=(",", ":")) + "\n")
    print(f"wrote {len(pairs)} pairs to {args.out}")


if __name__ == "__main__":
    main()
