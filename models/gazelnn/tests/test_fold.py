"""gazelnn.fold: the folded graph computes what the export computed, with nothing left to fold."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper

from gazelnn.fold import fold_model

EXPORT = Path(__file__).resolve().parents[1] / "export"
# What torch's export leaves and a folded graph must not hold.
FOLDED_AWAY = {
    "BatchNormalization",
    "Cast",
    "Constant",
    "Shape",
    "Gather",
    "Pad",
    "ConstantOfShape",
    "Resize",
}


def torch_like_block(rng: np.random.Generator) -> onnx.ModelProto:
    """ "Same" padding computed from the input's shape (as torch exports it), a Conv without
    bias, a BatchNormalization, a Clip whose bounds are cast constants."""
    c_in, c_out = 3, 4
    init = [
        numpy_helper.from_array(
            rng.standard_normal((c_out, c_in, 3, 3)).astype(np.float32), "conv.weight"
        ),
        numpy_helper.from_array(rng.uniform(0.5, 2, c_out).astype(np.float32), "bn.weight"),
        numpy_helper.from_array(rng.standard_normal(c_out).astype(np.float32), "bn.bias"),
        numpy_helper.from_array(rng.standard_normal(c_out).astype(np.float32), "bn.running_mean"),
        numpy_helper.from_array(rng.uniform(0.1, 3, c_out).astype(np.float32), "bn.running_var"),
    ]
    nodes = [
        helper.make_node("Shape", ["x"], ["shape"]),
        helper.make_node(
            "Constant", [], ["rank_index"], value=numpy_helper.from_array(np.array(2, np.int64))
        ),
        helper.make_node("Gather", ["shape", "rank_index"], ["height"]),
        helper.make_node(
            "Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0, np.int64))
        ),
        helper.make_node("Sub", ["height", "height"], ["nothing"]),  # 0, from the shape
        helper.make_node(
            "Constant",
            [],
            ["one_pad"],
            value=numpy_helper.from_array(np.array([0, 0, 1, 1, 0, 0, 1, 1], np.int64)),
        ),
        helper.make_node("Add", ["one_pad", "nothing"], ["pads"]),
        helper.make_node("Pad", ["x", "pads"], ["padded"]),
        helper.make_node("Conv", ["padded", "conv.weight"], ["conv"], kernel_shape=[3, 3]),
        helper.make_node(
            "BatchNormalization",
            ["conv", "bn.weight", "bn.bias", "bn.running_mean", "bn.running_var"],
            ["bn"],
            epsilon=1e-3,
        ),
        helper.make_node(
            "Constant", [], ["low64"], value=numpy_helper.from_array(np.array(0.0, np.float64))
        ),
        helper.make_node("Cast", ["low64"], ["low"], to=TensorProto.FLOAT),
        helper.make_node(
            "Constant", [], ["high"], value=numpy_helper.from_array(np.array(6.0, np.float32))
        ),
        helper.make_node("Clip", ["bn", "low", "high"], ["y"]),
    ]
    graph = helper.make_graph(
        nodes,
        "block",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, c_in, 8, 12])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, c_out, 8, 12])],
        init,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    return ort.InferenceSession(model.SerializeToString()).run(None, {"x": x})[0]


def test_a_folded_block_is_one_conv_and_computes_the_same() -> None:
    rng = np.random.default_rng(0)
    model = torch_like_block(rng)
    x = rng.standard_normal((1, 3, 8, 12)).astype(np.float32)
    before = run(model, x)
    report = fold_model(model)
    assert report["batch_norms"] == 1 and report["pads"] == 1
    assert [n.op_type for n in model.graph.node] == ["Conv", "Clip"]
    conv = model.graph.node[0]
    assert list(conv.input) == ["x", "conv.weight", "bn.bias"]  # the names warm starts read
    assert [list(a.ints) for a in conv.attribute if a.name == "pads"] == [[1, 1, 1, 1]]
    assert {t.name for t in model.graph.initializer} >= {"conv.weight", "bn.bias"}
    assert "bn.running_var" not in {t.name for t in model.graph.initializer}
    after = run(model, x)
    assert np.abs(after - before).max() < 1e-5 * max(1.0, np.abs(before).max())
    assert np.abs(before).max() > 0.1  # the block computes something


def test_a_shared_or_read_batch_norm_input_is_left_alone() -> None:
    """A convolution whose output something else reads too cannot absorb the batch norm."""
    model = torch_like_block(np.random.default_rng(1))
    conv_out = helper.make_tensor_value_info("conv", TensorProto.FLOAT, [1, 4, 8, 12])
    model.graph.output.append(conv_out)
    assert fold_model(model)["batch_norms"] == 0
    assert "BatchNormalization" in {n.op_type for n in model.graph.node}


def test_the_committed_graphs_are_folded() -> None:
    for name in ("encoder.onnx", "step.onnx"):
        ops = Counter(n.op_type for n in onnx.load(str(EXPORT / name)).graph.node)
        assert not FOLDED_AWAY & set(ops), f"{name} still holds {FOLDED_AWAY & set(ops)}"
    encoder = Counter(n.op_type for n in onnx.load(str(EXPORT / "encoder.onnx")).graph.node)
    assert encoder["Conv"] == 52  # every convolution kept, each with its batch norm inside


@pytest.mark.parametrize("size_in", [(4, 6), (8, 12), (5, 7), (32, 48), (64, 96)])
def test_a_bilinear_resize_becomes_matmuls_that_compute_torchs_resize(
    size_in: tuple[int, int],
) -> None:
    """Upsampling by whole and fractional factors, the identity, downsampling: the matrices
    reproduce torch's bilinear resize (align_corners=False), as exported."""
    rng = np.random.default_rng(2)
    x = rng.standard_normal((1, 3, *size_in)).astype(np.float32)
    sizes = numpy_helper.from_array(np.array([1, 3, 32, 48], np.int64), "sizes")
    node = helper.make_node(
        "Resize",
        ["x", "", "", "sizes"],
        ["y"],
        mode="linear",
        coordinate_transformation_mode="half_pixel",
    )
    graph = helper.make_graph(
        [node],
        "resize",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, *size_in])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 32, 48])],
        [sizes],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    before = run(model, x)
    assert fold_model(model)["resizes"] == 1
    assert "Resize" not in {n.op_type for n in model.graph.node}
    after = run(model, x)
    expected = torch.nn.functional.interpolate(
        torch.from_numpy(x), size=(32, 48), mode="bilinear", align_corners=False
    ).numpy()
    assert np.abs(before - expected).max() < 1e-5
    assert np.abs(after - expected).max() < 1e-5
