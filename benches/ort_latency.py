"""onnxruntime's latency on gazepilot's exported graphs, single-threaded, as JSON.

The same measurement as `gazepilot latency --json`: median of N runs after 3 warm-ups, the
encoder, one step, and a whole frame (the encoder, then 8 steps with the map fed back; the
frame is the graphs alone, from an already-normalised input, as `frame_ms` there).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np
import onnxruntime as ort


def median_ms(fn: Callable[[], object], runs: int) -> float:
    for _ in range(3):
        fn()
    samples = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return statistics.median(samples)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--runs", type=int, default=30)
    args = p.parse_args()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    providers = ["CPUExecutionProvider"]
    enc = ort.InferenceSession(str(args.model / "encoder.onnx"), opts, providers=providers)
    step = ort.InferenceSession(str(args.model / "step.onnx"), opts, providers=providers)
    # Recipe 1 graphs: encoder -> features; step(features, prev_map, hidden, dt). Recipe 2 adds
    # the frame term: encoder -> (features, frame); step(features, frame, prev_map, hidden, dt).
    # Feeding by name runs both.
    image = np.random.default_rng(0).standard_normal(enc.get_inputs()[0].shape).astype(np.float32)
    prior = np.zeros((1, 32, 48), np.float32)
    prior[0, 16, 24] = 1.0
    hidden = np.zeros((1, 512), np.float32)
    dt = np.ones((1, 1), np.float32)
    encoded = dict(zip((o.name for o in enc.get_outputs()), enc.run(None, {"image": image})))

    def one_step() -> object:
        return step.run(None, {**encoded, "prev_map": prior, "hidden": hidden, "dt": dt})

    def frame() -> None:
        outputs = enc.run(None, {"image": image})
        frame_inputs = dict(zip(encoded, outputs))
        m, h = prior, hidden
        for _ in range(8):
            m, h = step.run(None, {**frame_inputs, "prev_map": m, "hidden": h, "dt": dt})

    result = {
        "runtime": "onnxruntime " + ort.__version__,
        "encoder_ms": median_ms(lambda: enc.run(None, {"image": image}), args.runs),
        "step_ms": median_ms(one_step, args.runs),
        "frame_ms": median_ms(frame, args.runs),
        "runs": args.runs,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
