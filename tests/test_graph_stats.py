"""MAC and parameter counts of small ONNX graphs, each expectation worked out by hand from the
shapes in the test, never by the function under test."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from mtt_export.graph_stats import GraphStats, count_graph, format_macs

F = TensorProto.FLOAT


def _model(nodes, inputs, outputs, initializers=()) -> onnx.ModelProto:
    graph = helper.make_graph(nodes, "g", inputs, outputs, initializer=list(initializers))
    # No onnx.checker here: it insists on output shapes, which these tests leave to inference
    # (count_graph's strict-mode inference rejects a malformed graph anyway).
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def _in(name: str, shape, elem: int = F) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, elem, list(shape))


def _out(name: str, elem: int = F) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, elem, None)  # left to inference


def _weight(name: str, shape, dtype=np.float32) -> onnx.TensorProto:
    rng = np.random.default_rng(0)
    return numpy_helper.from_array(rng.standard_normal(shape).astype(dtype), name)


def _const(name: str, value) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _i64(*values: int) -> np.ndarray:
    return np.array(values, dtype=np.int64)


# ---- Conv / ConvTranspose ----


def test_conv_with_stride_padding_and_groups():
    conv = helper.make_node(
        "Conv", ["x", "w", "b"], ["y"], name="conv", strides=[2, 2], pads=[1, 1, 1, 1], group=2
    )
    model = _model(
        [conv],
        [_in("x", ["N", 4, 11, 11])],
        [_out("y")],
        [_weight("w", (8, 2, 3, 3)), _weight("b", (8,))],
    )
    # Output side (11 + 1 + 1 - 3) // 2 + 1 = 6. N * C_out * H_out * W_out * (C_in / group)
    # * k_h * k_w; the bias add is no MAC.
    expected = 1 * 8 * 6 * 6 * (4 // 2) * 3 * 3
    stats = count_graph(model)
    params = 8 * 2 * 3 * 3 + 8
    assert stats == GraphStats(macs=expected, params=params, macs_by_op={"Conv": expected})


def test_conv_transpose_counts_per_input_element():
    node = helper.make_node("ConvTranspose", ["x", "w"], ["y"], strides=[2, 2])
    model = _model([node], [_in("x", ["N", 4, 5, 5])], [_out("y")], [_weight("w", (4, 3, 2, 2))])
    # N * C_in * H_in * W_in input elements, each meeting (C_out / group) * k_h * k_w taps.
    assert count_graph(model).macs == 1 * 4 * 5 * 5 * 3 * 2 * 2


# ---- MatMul / Gemm ----


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        # attention scores: batch dims (N, 6), M=121, K=32, N=121
        (["N", 6, 121, 32], ["N", 6, 32, 121], 1 * 6 * 121 * 32 * 121),
        # batch dims (N, 1) and (3,) broadcast to (N, 3); M=5, K=4, N=7
        (["N", 1, 5, 4], [3, 4, 7], 1 * 3 * 5 * 4 * 7),
        # a 2-D right operand broadcasts over (N, 6)
        (["N", 6, 121, 32], [32, 16], 1 * 6 * 121 * 32 * 16),
        # 1-D right operand is a column (K, 1): batch N, M=5, K=4, N=1
        (["N", 5, 4], [4], 1 * 5 * 4 * 1),
        # 1-D left operand is a row (1, K): batch N, M=1, K=4, N=7
        ([4], ["N", 4, 7], 1 * 1 * 4 * 7),
        # two vectors: one dot product of K=4
        ([4], [4], 4),
    ],
)
def test_matmul_follows_numpy_broadcasting(a, b, expected):
    node = helper.make_node("MatMul", ["a", "b"], ["y"])
    model = _model([node], [_in("a", a), _in("b", b)], [_out("y")])
    assert count_graph(model).macs == expected


def test_gemm_respects_transpositions():
    linear = helper.make_node("Gemm", ["x", "w", "b"], ["y"], transB=1)
    model = _model(
        [linear], [_in("x", ["N", 20])], [_out("y")], [_weight("w", (10, 20)), _weight("b", (10,))]
    )
    # x (N, 20) times w^T (20, 10): M=N, K=20, N=10; the C add is no MAC.
    assert count_graph(model).macs == 1 * 20 * 10

    both = helper.make_node("Gemm", ["a", "b"], ["y"], transA=1, transB=1)
    model = _model([both], [_in("a", [20, 3]), _in("b", [5, 20])], [_out("y")])
    # a^T (3, 20) times b^T (20, 5): M=3, K=20, N=5
    assert count_graph(model).macs == 3 * 20 * 5


# ---- Mul ----


def test_mul_of_two_tensors_counts_but_mul_by_a_scalar_does_not():
    nodes = [
        helper.make_node("Mul", ["x", "s"], ["scaled"]),  # TAdaConv's x * (1 + s)
        _const("inv_sqrt_d", np.array(0.125, dtype=np.float32)),
        helper.make_node("Mul", ["scaled", "inv_sqrt_d"], ["y"]),
        helper.make_node("Mul", ["y", "beta"], ["z"]),  # MTF's beta, shape (1,)
    ]
    model = _model(
        nodes,
        [_in("x", ["N", 4, 5, 5]), _in("s", ["N", 4, 1, 1])],
        [_out("z")],
        [_weight("beta", (1,))],
    )
    # one MAC per element of the (N, 4, 5, 5) product; the two scalings are free
    expected = 1 * 4 * 5 * 5
    stats = count_graph(model)
    assert stats.macs == expected
    assert stats.macs_by_op == {"Mul": expected}


def test_a_per_sample_factor_is_not_a_scalar_at_batch_1():
    # TAdaConv's bias term b * (1 + f): (1, C) times (N, 1) has one factor of one element at
    # batch 1 only; it is counted at every batch so the count stays proportional.
    node = helper.make_node("Mul", ["b", "f"], ["y"])
    model = _model([node], [_in("f", ["N", 1])], [_out("y")], [_weight("b", (1, 4))])
    assert count_graph(model, batch=1).macs == 1 * 4
    assert count_graph(model, batch=3).macs == 3 * 4


def test_integer_mul_is_shape_arithmetic():
    nodes = [
        helper.make_node("Shape", ["x"], ["shape"]),
        helper.make_node("Mul", ["shape", "shape"], ["y"]),
    ]
    model = _model(nodes, [_in("x", ["N", 4, 5, 5])], [_out("y", TensorProto.INT64)])
    assert count_graph(model).macs == 0


def test_depthwise_correlation_through_run_time_slice_ends():
    # The exporter's shifted slice: its end is computed from Shape at run time, which ONNX's own
    # inference leaves unknown; the counter folds it. search[:, :, 2:H, :] * kernel
    nodes = [
        helper.make_node("Shape", ["search"], ["shape"]),
        _const("axis2", _i64(2)),
        helper.make_node("Gather", ["shape", "axis2"], ["h"], axis=0),
        _const("zero", _i64(0)),
        helper.make_node("Unsqueeze", ["h", "zero"], ["end"]),
        _const("start", _i64(2)),
        _const("axes", _i64(2)),
        helper.make_node("Slice", ["search", "start", "end", "axes"], ["window"]),
        helper.make_node("Mul", ["window", "kernel"], ["y"], name="tap"),
    ]
    model = _model(
        nodes, [_in("search", ["N", 4, 8, 8]), _in("kernel", ["N", 4, 1, 1])], [_out("y")]
    )
    # window (N, 4, 8 - 2, 8): one MAC per element
    assert count_graph(model).macs == 1 * 4 * (8 - 2) * 8


# ---- batch, parameters, errors ----


def _conv_then_attention() -> onnx.ModelProto:
    nodes = [
        helper.make_node("Conv", ["x", "w"], ["f"], pads=[1, 1, 1, 1]),
        helper.make_node("Reshape", ["f", "tokens_shape"], ["t"]),
        helper.make_node("Transpose", ["t"], ["tt"], perm=[0, 2, 1]),
        helper.make_node("MatMul", ["t", "tt"], ["y"]),
    ]
    return _model(
        nodes,
        [_in("x", ["N", 3, 10, 10])],
        [_out("y")],
        [_weight("w", (8, 3, 3, 3)), numpy_helper.from_array(_i64(0, 8, 100), "tokens_shape")],
    )


def test_batch_scales_batch_proportional_counts():
    model = _conv_then_attention()
    conv = 1 * 8 * 10 * 10 * 3 * 3 * 3  # N * C_out * H * W * C_in * k * k ("same" padding)
    matmul = 1 * 8 * 100 * 8  # (N, 8, 100) x (N, 100, 8): batch N, M=8, K=100, N=8
    assert count_graph(model, batch=1).macs_by_op == {"Conv": conv, "MatMul": matmul}
    three = count_graph(model, batch=3)
    assert three.macs_by_op == {"Conv": 3 * conv, "MatMul": 3 * matmul}
    assert three.macs == 3 * (conv + matmul)
    assert three.params == 8 * 3 * 3 * 3  # the int64 shape is no parameter


def test_params_count_float_initializers_and_non_scalar_constants():
    nodes = [
        helper.make_node("Conv", ["x", "w", "b"], ["c"]),
        helper.make_node("Mul", ["c", "beta"], ["m"]),
        _const("eps", np.array(1e-5, dtype=np.float32)),
        helper.make_node("Add", ["m", "eps"], ["a"]),
        _const("scale", np.ones((1, 3, 1, 1), dtype=np.float32)),
        helper.make_node("Mul", ["a", "scale"], ["s"]),
        helper.make_node("Constant", [], ["pair"], value_floats=[1.0, 2.0]),
        helper.make_node("Constant", [], ["one"], value_float=1.0),
        _const("target", _i64(0, 3 * 4 * 4)),
        helper.make_node("Reshape", ["s", "target"], ["y"]),
    ]
    model = _model(
        nodes,
        [_in("x", ["N", 2, 6, 6])],
        [_out("y"), _out("pair"), _out("one")],
        [_weight("w", (3, 2, 3, 3)), _weight("b", (3,)), _weight("beta", (1,))],
    )
    # initializers: w, b, and beta (a learned scalar is still a parameter); Constant tensors:
    # scale (1, 3, 1, 1) and the two value_floats; not eps, one or the int64 target.
    expected = 3 * 2 * 3 * 3 + 3 + 1 + 1 * 3 * 1 * 1 + 2
    assert count_graph(model).params == expected


def test_an_unresolved_symbolic_dim_names_the_node():
    conv = helper.make_node("Conv", ["x", "w"], ["y"], name="stem")
    weight = _weight("w", (4, 3, 3, 3))
    model = _model([conv], [_in("x", ["N", 3, "H", "W"])], [_out("y")], [weight])
    with pytest.raises(ValueError, match="stem"):
        count_graph(model)


def test_subgraphs_are_refused():
    branch = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["z"])], "branch", [], [_out("z")]
    )
    node = helper.make_node("If", ["c"], ["y"], then_branch=branch, else_branch=branch)
    model = _model([node], [_in("c", [], TensorProto.BOOL), _in("x", ["N", 2])], [_out("y")])
    with pytest.raises(NotImplementedError, match="sub-graph"):
        count_graph(model)


def test_ops_without_a_rule_are_refused_not_counted_as_zero():
    node = helper.make_node("Einsum", ["a", "b"], ["y"], equation="ij,jk->ik")
    model = _model([node], [_in("a", [2, 3]), _in("b", [3, 4])], [_out("y")])
    with pytest.raises(NotImplementedError, match="Einsum"):
        count_graph(model)


def test_bad_batch_is_refused():
    with pytest.raises(ValueError, match="batch"):
        count_graph(_conv_then_attention(), batch=0)


def test_reads_paths_and_leaves_the_model_alone(tmp_path: Path):
    model = _conv_then_attention()
    before = model.SerializeToString()
    expected = count_graph(model)
    assert model.SerializeToString() == before
    path = tmp_path / "g.onnx"
    onnx.save(model, path)
    assert count_graph(path) == expected
    assert count_graph(str(path)) == expected


def test_a_thousand_node_correlation_is_fast():
    # The exporter's depth-wise correlation at k = 11: per tap, slice ends computed from Shape,
    # a Mul and an Add; about 1000 nodes like the real graphs.
    k, c, side = 11, 8, 20
    out = side - k + 1
    nodes = [
        helper.make_node("Shape", ["search"], ["shape"]),
        _const("hw", _i64(2, 3)),
        helper.make_node("Gather", ["shape", "hw"], ["size"], axis=0),
        _const("axes", _i64(2, 3)),
    ]
    total = None
    for i in range(k):
        for j in range(k):
            p = f"t{i}_{j}_"
            nodes += [
                _const(p + "start", _i64(i, j)),
                _const(p + "shift", _i64(i - k + 1, j - k + 1)),
                helper.make_node("Add", ["size", p + "shift"], [p + "end"]),
                helper.make_node("Slice", ["search", p + "start", p + "end", "axes"], [p + "win"]),
                _const(p + "kstart", _i64(i, j)),
                _const(p + "kend", _i64(i + 1, j + 1)),
                helper.make_node("Slice", ["kernel", p + "kstart", p + "kend", "axes"], [p + "w"]),
                helper.make_node("Mul", [p + "win", p + "w"], [p + "prod"]),
            ]
            if total is None:
                total = p + "prod"
            else:
                nodes.append(helper.make_node("Add", [total, p + "prod"], [p + "sum"]))
                total = p + "sum"
    nodes.append(helper.make_node("Identity", [total], ["y"]))
    model = _model(
        nodes, [_in("search", ["N", c, side, side]), _in("kernel", ["N", c, k, k])], [_out("y")]
    )
    assert len(model.graph.node) > 1000
    start = time.perf_counter()
    stats = count_graph(model)
    elapsed = time.perf_counter() - start
    assert stats.macs == k * k * (1 * c * out * out)  # k*k taps, one MAC per output element each
    assert elapsed < 1.0


# ---- format_macs ----


@pytest.mark.parametrize(
    ("n", "text"),
    [
        (4_530_000_000, "4.53 G"),
        (12_100_000, "12.1 M"),
        (950_000, "950 K"),
        (6_474_572_096, "6.47 G"),
        (999_600, "1.00 M"),  # rounds up into the next prefix
        (1_000, "1.00 K"),
        (512, "512"),
        (0, "0"),
    ],
)
def test_format_macs(n: int, text: str):
    assert format_macs(n) == text


# ---- a real export ----


def _export(torch, module, args, path: Path, inputs: list[str]) -> None:
    with warnings.catch_warnings():
        # The TorchScript exporter is deprecated upstream, and tracing a shape into an
        # int is what makes a slice static: both warnings are expected here.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            module,
            args,
            str(path),
            dynamo=False,
            opset_version=17,
            input_names=inputs,
            output_names=["y"],
            dynamic_axes={name: {0: "N"} for name in [*inputs, "y"]},
        )


def test_torch_export_matches_the_hand_count(tmp_path: Path):
    torch = pytest.importorskip("torch")
    from torch import nn

    torch.manual_seed(0)
    module = nn.Sequential(
        nn.Conv2d(3, 4, 3), nn.ReLU(), nn.Flatten(), nn.Linear(4 * 6 * 6, 5)
    ).eval()
    path = tmp_path / "tiny.onnx"
    _export(torch, module, (torch.randn(2, 3, 8, 8),), path, ["x"])
    # conv: N * 4 * 6 * 6 outputs, each 3 * 3 * 3 taps; linear: N x 144 times 144 x 5
    per_sample = 4 * 6 * 6 * 3 * 3 * 3 + (4 * 6 * 6) * 5
    stats = count_graph(path)
    assert stats.macs == 1 * per_sample
    assert stats.params == sum(p.numel() for p in module.parameters())
    assert count_graph(path, batch=3).macs == 3 * per_sample


def test_torch_export_of_the_depthwise_correlation(tmp_path: Path):
    torch = pytest.importorskip("torch")
    from mtt_export.correlation import depthwise_correlation

    class Correlation(torch.nn.Module):
        def forward(self, search, kernel):
            return depthwise_correlation(search, kernel)

    path = tmp_path / "corr.onnx"
    args = (torch.randn(2, 3, 7, 7), torch.randn(2, 3, 3, 3))
    _export(torch, Correlation(), args, path, ["search", "kernel"])
    # 3 * 3 taps, each one MAC per element of the (N, 3, 7 - 3 + 1, 7 - 3 + 1) output
    assert count_graph(path).macs_by_op == {"Mul": 3 * 3 * (1 * 3 * 5 * 5)}
