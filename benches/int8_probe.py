"""An int8 copy of an exported GazeLNN encoder, for timing it in tract (`gazepilot latency`).

    python benches/int8_probe.py --model models/gazelnn/export --out /tmp/int8-qop \
        --mode qop --data ../shared/datasets/osie
    target/release/gazepilot latency --model /tmp/int8-qop --runs 5

Folds the batch norms into the convolutions (onnxruntime's `quant_pre_process`), then quantises
the convolutions and matrix products with onnxruntime 1.32: `qop` static QLinearConv /
QLinearMatMul (uint8 activations calibrated on 64 train images, int8 weights per channel),
`qop-per-tensor` the same with one weight scale a tensor, `dynamic` ConvInteger /
MatMulInteger. Only plain ONNX operators are produced (no com.microsoft ones), which tract
loads. The step graph, the manifest and the metadata are copied unchanged.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    QuantFormat,
    QuantType,
    quantize_dynamic,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process
from PIL import Image

MODES = ("qop", "qop-per-tensor", "dynamic")
CALIBRATION_IMAGES = 64


class Calibration(CalibrationDataReader):
    """Train images, resized and normalised as gazepilot feeds the encoder."""

    def __init__(self, data: Path, input_name: str, props: dict[str, str]) -> None:
        norm = json.loads(props["gazepilot.normalisation"])
        width, height = (int(v) for v in props["gazepilot.input_size"].split("x"))
        names = json.loads((data / "split.json").read_text())["train"][:CALIBRATION_IMAGES]
        mean = np.array(norm["mean"], np.float32).reshape(3, 1, 1)
        std = np.array(norm["std"], np.float32).reshape(3, 1, 1)

        def inputs() -> Iterator[dict[str, np.ndarray]]:
            for name in names:
                image = Image.open(data / "stimuli" / name).convert("RGB")
                image = image.resize((width, height), Image.BILINEAR)
                x = np.asarray(image, np.float32).transpose(2, 0, 1) / 255.0
                yield {input_name: ((x - mean) / std)[None]}

        self._inputs = inputs()

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._inputs, None)


def quantise(model: Path, out: Path, mode: str, data: Path) -> Path:
    if mode not in MODES:
        raise ValueError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    out.mkdir(parents=True, exist_ok=True)
    source = onnx.load(str(model / "encoder.onnx"))
    props = {p.key: p.value for p in source.metadata_props}
    folded = out / "encoder-folded.onnx"
    quant_pre_process(str(model / "encoder.onnx"), str(folded), skip_symbolic_shape=True)
    target = out / "encoder.onnx"
    ops = ["Conv", "MatMul"]
    if mode == "dynamic":
        quantize_dynamic(
            str(folded), str(target), weight_type=QuantType.QUInt8, op_types_to_quantize=ops
        )
    else:
        quantize_static(
            str(folded),
            str(target),
            Calibration(data, source.graph.input[0].name, props),
            quant_format=QuantFormat.QOperator,
            per_channel=mode == "qop",
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QUInt8,
            op_types_to_quantize=ops,
        )
    folded.unlink()
    quantised = onnx.load(str(target))
    del quantised.metadata_props[:]
    for key, value in props.items():
        entry = quantised.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(quantised, str(target))
    for name in ("step.onnx", "manifest.json"):
        shutil.copy(model / name, out / name)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="an export folder")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--mode", choices=MODES, default="qop")
    parser.add_argument("--data", type=Path, required=True, help="the OSIE folder")
    args = parser.parse_args()
    target = quantise(args.model, args.out, args.mode, args.data)
    print(f"wrote {target} ({target.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
