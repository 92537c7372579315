#!/usr/bin/env bash
# Runs the same exported GazeLNN graphs in onnxruntime and in gazepilot (tract) on this machine,
# single-threaded, and prints the frame-latency ratio as its last line.
#   benches/compare-onnxruntime.sh [MODEL_DIR] [RUNS]
# Needs the recipe's Python environment (.venv, see models/gazelnn/README.md) for onnxruntime.
set -euo pipefail
cd "$(dirname "$0")/.."
model=${1:-models/gazelnn/export}
runs=${2:-30}
python=${PYTHON:-.venv/bin/python}
[ -x "$python" ] || { echo "no Python at $python: set PYTHON or create .venv (models/gazelnn/README.md)" >&2; exit 2; }
cargo build --release --quiet
tract=$(OMP_NUM_THREADS=1 target/release/gazepilot latency --model "$model" --runs "$runs" --json)
ort=$(OMP_NUM_THREADS=1 "$python" benches/ort_latency.py --model "$model" --runs "$runs")
echo "tract:       $tract"
echo "onnxruntime: $ort"
"$python" - "$tract" "$ort" <<'PY'
import json, sys
t, o = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for k in ("encoder_ms", "step_ms", "frame_ms"):
    print(f"{k:>10}: tract {t[k]:7.2f}  onnxruntime {o[k]:7.2f}  ratio {t[k] / o[k]:.2f}")
print(f"tract/onnxruntime frame-latency ratio: {t['frame_ms'] / o['frame_ms']:.2f}")
PY
