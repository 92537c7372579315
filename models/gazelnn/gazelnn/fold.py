"""Fold an exported graph into the plan a runtime executes without rewriting it.

    python -m gazelnn.fold export            # rewrites export/encoder.onnx and step.onnx

PyTorch's export keeps every BatchNormalization after its convolution, casts its constants one
node at a time and computes "same" padding with Shape/Gather/Pad chains. onnxruntime folds all
of that when it loads a graph; tract folds only some of it, and each unfolded batch norm costs
a pass over the activations. Here, with onnx and numpy only (no torch, so the committed model
can be refolded anywhere):

- each BatchNormalization that follows a Conv becomes that Conv's weights and bias;
- every node computed from constants and static shapes only becomes an initialiser;
- a zero Pad in front of a Conv becomes the Conv's own padding;
- a bilinear Resize of static shape becomes two MatMuls by constant interpolation matrices
  (bilinear resizing is separable and linear), which runtimes multiply with their fastest,
  threaded kernels instead of a generic resampling loop.

Parameters stay where they are (initialisers are never folded into each other), so warm
starts still find every trained weight under its PyTorch name: a folded convolution keeps its
weight's name, and its bias takes the batch norm's bias name (weights.load_onnx_weights reads a
missing batch norm as the identity).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections import Counter
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper
from onnx.reference import ReferenceEvaluator

GRAPHS = ("encoder.onnx", "step.onnx")
# Ops whose outputs depend on more than their inputs' values, never folded.
UNFOLDABLE = {"RandomNormal", "RandomUniform", "RandomNormalLike", "RandomUniformLike"}


def _consumers(graph: onnx.GraphProto) -> Counter[str]:
    uses: Counter[str] = Counter(name for node in graph.node for name in node.input if name)
    uses.update(output.name for output in graph.output)
    return uses


def _initialisers(graph: onnx.GraphProto) -> dict[str, onnx.TensorProto]:
    return {tensor.name: tensor for tensor in graph.initializer}


def _attribute(node: onnx.NodeProto, name: str, default: object) -> object:
    for attribute in node.attribute:
        if attribute.name == name:
            return onnx.helper.get_attribute_value(attribute)
    return default


def _set_tensor(graph: onnx.GraphProto, name: str, value: np.ndarray) -> None:
    """Adds or replaces initialiser `name`."""
    for k, tensor in enumerate(graph.initializer):
        if tensor.name == name:
            graph.initializer[k].CopyFrom(numpy_helper.from_array(value, name))
            return
    graph.initializer.append(numpy_helper.from_array(value, name))


def fold_batch_norms(graph: onnx.GraphProto) -> int:
    """Folds each inference-mode BatchNormalization into the Conv that alone feeds it; returns
    how many were folded."""
    producers = {output: node for node in graph.node for output in node.output}
    uses, tensors = _consumers(graph), _initialisers(graph)
    folded = []
    for bn in graph.node:
        if bn.op_type != "BatchNormalization" or len(bn.output) != 1:
            continue
        conv = producers.get(bn.input[0])
        params = bn.input[1:5]
        if (
            conv is None
            or conv.op_type != "Conv"
            or uses[bn.input[0]] != 1
            or any(name not in tensors or uses[name] != 1 for name in params)
            or conv.input[1] not in tensors
            or uses[conv.input[1]] != 1
        ):
            continue
        gamma, beta, mean, var = (
            numpy_helper.to_array(tensors[n]).astype(np.float64) for n in params
        )
        eps = float(_attribute(bn, "epsilon", 1e-5))
        weight = numpy_helper.to_array(tensors[conv.input[1]])
        bias = (
            numpy_helper.to_array(tensors[conv.input[2]]).astype(np.float64)
            if len(conv.input) > 2 and conv.input[2]
            else np.zeros(weight.shape[0])
        )
        scale = gamma / np.sqrt(var + eps)
        shape = (-1,) + (1,) * (weight.ndim - 1)
        _set_tensor(
            graph,
            conv.input[1],
            (weight.astype(np.float64) * scale.reshape(shape)).astype(weight.dtype),
        )
        bias_name = bn.input[2]  # the batch norm's bias name: warm starts look for it there
        _set_tensor(graph, bias_name, ((bias - mean) * scale + beta).astype(weight.dtype))
        del conv.input[2:]
        conv.input.append(bias_name)
        conv.output[0] = bn.output[0]
        folded.append(bn)
    for bn in folded:
        graph.node.remove(bn)
    return len(folded)


def _static_shapes(model: onnx.ModelProto) -> dict[str, tuple[int, ...]]:
    inferred = onnx.shape_inference.infer_shapes(model)
    shapes = {}
    g = inferred.graph
    for info in list(g.input) + list(g.value_info) + list(g.output):
        dims = info.type.tensor_type.shape.dim
        if info.type.tensor_type.HasField("shape") and all(d.HasField("dim_value") for d in dims):
            shapes[info.name] = tuple(d.dim_value for d in dims)
    for tensor in g.initializer:
        shapes[tensor.name] = tuple(tensor.dims)
    return shapes


def fold_constants(model: onnx.ModelProto) -> int:
    """Computes every node whose inputs are Constant nodes, folded values or static shapes
    (never trained parameters), storing what the rest of the graph still reads as initialisers;
    returns how many nodes were removed. Passes repeat until none folds more: each can make
    more shapes static (a Resize whose sizes were just folded, say)."""
    graph = model.graph
    opset = {op.domain: op.version for op in model.opset_import}
    known: dict[str, np.ndarray] = {}
    total = 0
    while True:
        shapes = _static_shapes(model)
        removed = []
        for node in graph.node:
            if node.op_type in UNFOLDABLE or node.domain not in ("", "ai.onnx"):
                continue
            if node.op_type == "Shape" and node.input[0] in shapes and not node.attribute:
                known[node.output[0]] = np.array(shapes[node.input[0]], dtype=np.int64)
            elif node.op_type == "Constant" or all(not n or n in known for n in node.input):
                feeds = {n: known[n] for n in node.input if n}
                outputs = ReferenceEvaluator(node, opsets=opset).run(None, feeds)
                known.update(zip(node.output, (np.asarray(o) for o in outputs)))
            else:
                continue
            removed.append(node)
        for node in removed:
            graph.node.remove(node)
        still_read = _consumers(graph)
        for name, value in known.items():
            if still_read[name]:
                _set_tensor(graph, name, value)
        total += len(removed)
        if not removed:
            return total


def fold_pads(graph: onnx.GraphProto) -> int:
    """Moves a constant zero Pad of the spatial axes into the Conv that alone reads it."""
    tensors, uses = _initialisers(graph), _consumers(graph)
    readers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            readers.setdefault(name, []).append(node)
    folded = []
    for pad in graph.node:
        if pad.op_type != "Pad" or _attribute(pad, "mode", b"constant") not in (
            b"constant",
            "constant",
        ):
            continue
        if len(pad.input) < 2 or pad.input[1] not in tensors or uses[pad.output[0]] != 1:
            continue
        if (
            len(pad.input) > 2
            and pad.input[2]
            and (pad.input[2] not in tensors or numpy_helper.to_array(tensors[pad.input[2]]).any())
        ):
            continue
        if len(pad.input) > 3 and pad.input[3]:
            continue  # explicit axes: not produced by torch's export
        conv = readers.get(pad.output[0], [None])[0]
        if conv is None or conv.op_type != "Conv" or conv.input[0] != pad.output[0]:
            continue
        pads = numpy_helper.to_array(tensors[pad.input[1]]).astype(int).tolist()
        rank = len(pads) // 2
        begin, end = pads[:rank], pads[rank:]
        if any(begin[:2]) or any(end[:2]) or min(pads) < 0:
            continue
        if _attribute(conv, "auto_pad", b"NOTSET") not in (b"NOTSET", "NOTSET"):
            continue
        own = list(_attribute(conv, "pads", [0] * (2 * (rank - 2))))
        spatial = rank - 2
        merged = [own[k] + begin[2 + k] for k in range(spatial)] + [
            own[spatial + k] + end[2 + k] for k in range(spatial)
        ]
        for attribute in list(conv.attribute):
            if attribute.name == "pads":
                conv.attribute.remove(attribute)
        conv.attribute.append(onnx.helper.make_attribute("pads", merged))
        conv.input[0] = pad.input[0]
        folded.append(pad)
    for pad in folded:
        graph.node.remove(pad)
    return len(folded)


def linear_resize_matrix(size_in: int, size_out: int) -> np.ndarray:
    """[size_out, size_in]: one axis of ONNX Resize's linear mode with half_pixel coordinates
    (PyTorch's bilinear, align_corners=False): each output blends its two nearest inputs, the
    source coordinate clamped to the edges."""
    matrix = np.zeros((size_out, size_in))
    for i in range(size_out):
        source = (i + 0.5) * size_in / size_out - 0.5
        source = min(max(source, 0.0), size_in - 1.0)
        low = int(np.floor(source))
        high = min(low + 1, size_in - 1)
        matrix[i, low] += 1.0 - (source - low)
        matrix[i, high] += source - low
    return matrix


def resizes_to_matmuls(model: onnx.ModelProto) -> int:
    """Rewrites each Resize of a 4-D tensor in linear mode, half_pixel coordinates and static
    sizes (batch and channels kept) as Rows @ X @ Columns^T; returns how many were rewritten."""
    graph = model.graph
    shapes, tensors = _static_shapes(model), _initialisers(graph)
    rewritten = 0
    for position, node in reversed(list(enumerate(graph.node))):
        if (
            node.op_type != "Resize"
            or _attribute(node, "mode", b"nearest") not in (b"linear",)
            or _attribute(node, "coordinate_transformation_mode", b"half_pixel")
            not in (b"half_pixel",)
            or _attribute(node, "antialias", 0)
            or any(node.input[1:3])
            or len(node.input) < 4
            or node.input[3] not in tensors
            or node.input[0] not in shapes
        ):
            continue
        shape_in = shapes[node.input[0]]
        shape_out = tuple(int(v) for v in numpy_helper.to_array(tensors[node.input[3]]))
        if len(shape_in) != 4 or len(shape_out) != 4 or shape_in[:2] != shape_out[:2]:
            continue
        (h, w), (rows, cols) = shape_in[2:], shape_out[2:]
        dtype = np.float32
        x, out = node.input[0], node.output[0]
        replacement = []
        if cols != w:
            columns = f"{out}.columns"
            _set_tensor(graph, columns, linear_resize_matrix(w, cols).T.astype(dtype))
            wide = f"{out}.wide" if rows != h else out
            replacement.append(
                onnx.helper.make_node("MatMul", [x, columns], [wide], name=f"{node.name}.columns")
            )
            x = wide
        if rows != h:
            rows_name = f"{out}.rows"
            _set_tensor(graph, rows_name, linear_resize_matrix(h, rows).astype(dtype))
            replacement.append(
                onnx.helper.make_node("MatMul", [rows_name, x], [out], name=f"{node.name}.rows")
            )
        if not replacement:
            replacement.append(onnx.helper.make_node("Identity", [x], [out], name=node.name))
        graph.node.remove(node)
        for offset, new in enumerate(replacement):
            graph.node.insert(position + offset, new)
        rewritten += 1
    return rewritten


def drop_unused_initialisers(graph: onnx.GraphProto) -> int:
    uses = _consumers(graph)
    unused = [tensor for tensor in graph.initializer if not uses[tensor.name]]
    for tensor in unused:
        graph.initializer.remove(tensor)
    return len(unused)


def fold_model(model: onnx.ModelProto) -> dict[str, int]:
    """Folds `model` in place; returns what was folded, for the log."""
    graph = model.graph
    report = {
        "batch_norms": fold_batch_norms(graph),
        "constant_nodes": fold_constants(model),
        "pads": fold_pads(graph),
    }
    report["resizes"] = resizes_to_matmuls(model)
    report["unused_initialisers"] = drop_unused_initialisers(graph)
    del graph.value_info[:]  # stale after the rewrite; runtimes infer their own
    onnx.checker.check_model(model)
    return report


def fold_folder(folder: Path) -> dict[str, dict[str, int]]:
    """Folds encoder.onnx and step.onnx in `folder` and rewrites their checksums in
    manifest.json."""
    reports = {}
    for name in GRAPHS:
        path = folder / name
        model = onnx.load(str(path))
        reports[name] = fold_model(model)
        onnx.save(model, str(path))
    manifest_path = folder / "manifest.json"
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        manifest["files"] = {
            name: hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in GRAPHS
        }
        manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return reports


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("folder", type=Path, help="an export folder (encoder.onnx, step.onnx)")
    args = p.parse_args(argv)
    for name, report in fold_folder(args.folder).items():
        print(f"{name}: " + ", ".join(f"{count} {what}" for what, count in report.items()))


if __name__ == "__main__":
    main()
