"""Exact multiply-accumulate (MAC) and parameter counts of an exported ONNX graph.

The figures go into the export manifest and the benchmark, so they are counted from the graph
itself, node by node, with the rules below and nothing estimated.

Shapes
------
The dynamic batch axis is fixed before anything is counted: every symbolic dimension named in
``batch_dims`` (by default the ``dim_param`` names on axis 0 of the graph inputs, ``"N"`` in our
exports) is replaced by ``batch`` on the graph inputs and outputs, the exporter's value_info is
dropped, and ``onnx.shape_inference.infer_shapes(model, strict_mode=True, data_prop=True)``
rebuilds every shape from there. A graph without symbolic batch dims counts the same at any
``batch``. ONNX's
inference leaves some shapes open even then: ``Slice``, ``Reshape``, ``Expand``... only read
starts, ends and shapes that are constants, while the TorchScript exporter computes them at run
time from ``Shape`` (the depth-wise correlation's shifted slices, for one). So the shape
sub-graphs are constant-folded with numpy (small integer tensors only; the weights are never
read), the folded nodes replaced by ``Constant`` nodes, and inference is run again until nothing
more folds. Initializer and ``Constant`` output shapes are read from the tensors themselves.
A dimension that is still symbolic or unknown in a node that is counted raises ``ValueError``
naming the node.

MAC rules (one MAC = one multiply and one add; bias adds are not MACs)
-------------------------------------------------------------------------
- ``Conv``: output elements x (C_in / group) x prod(kernel spatial dims), i.e.
  ``numel(Y) * prod(W.shape[1:])``.
- ``ConvTranspose``: input elements x (C_out / group) x prod(kernel spatial dims), i.e.
  ``numel(X) * prod(W.shape[1:])``: every input element meets every tap of its group's filters.
- ``MatMul``: numpy semantics: a 1-D left operand is (1, K), a 1-D right operand is (K, 1), the
  leading dims broadcast; prod(broadcast batch dims) x M x K x N.
- ``Gemm``: M x K x N, with M, K, N read through ``transA`` / ``transB``; the ``alpha``/``beta``
  scaling and the C add are not counted.
- ``Mul``: one MAC per output element when both operands are floating-point tensors with more
  than one element. This is how two of MT-Track's products appear in the graph: the depth-wise
  correlation, written as one shifted Mul + Add per kernel tap, and TAdaConv's channel-scaled
  input ``x * (1 + s)``. A Mul by a scalar (attention's 1/sqrt(d), MTF's beta) is a rescaling,
  not a MAC, and integer Muls are shape arithmetic. An operand counts as a scalar only when it
  has one element whatever the batch size (checked at ``batch`` and ``batch + 1``), so a
  per-sample factor of shape (N, 1) is a MAC at batch 1 too and the count stays proportional
  to the batch.
- Every other op counts 0: Add, Sub, Div, Relu, Sigmoid, Softmax, LayerNormalization,
  BatchNormalization, pooling, ReduceMean, GridSample, reshapes, slices and the like.
- Ops that do multiply-accumulates these rules do not cover (Einsum, RNN/GRU/LSTM, the integer
  and quantised convs and matmuls, DeformConv, Attention), ops from other domains, model-local
  functions, and nodes with sub-graphs (If, Loop, Scan) raise ``NotImplementedError`` rather
  than be silently counted as 0. Our graphs have none.

Parameters
----------
The number of elements of the floating-point initializers (dense, and the stored values of
sparse ones) plus those of floating-point ``Constant``-node tensors with more than one element.
Scalar constants (epsilons, 1/sqrt(d), the exporter's folded literals) are not parameters;
integer tensors (shapes, axes, indices) never are. This counts what the graph stores, which can
differ from ``sum(p.numel() for p in module.parameters())``: BatchNorm running statistics left
as ``BatchNormalization`` inputs are counted, and the TorchScript exporter stores tensors with
identical values once (fresh LayerNorm weights, tied to the others by ``Identity`` nodes).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

__all__ = ["GraphStats", "count_graph", "format_macs"]

Dim = int | str | None
Shape = tuple[Dim, ...]
# (elem_type, shape or None when even the rank is unknown)
Info = tuple[int, Shape | None]

_FLOAT_TYPES = frozenset(
    getattr(TensorProto, name)
    for name in (
        "FLOAT", "DOUBLE", "FLOAT16", "BFLOAT16", "FLOAT8E4M3FN", "FLOAT8E4M3FNUZ",
        "FLOAT8E5M2", "FLOAT8E5M2FNUZ", "FLOAT4E2M1", "FLOAT6E2M3", "FLOAT6E3M2", "FLOAT8E8M0",
    )
    if hasattr(TensorProto, name)
)  # fmt: skip
_DEFAULT_DOMAINS = frozenset({"", "ai.onnx"})
_GRAPH_ATTRIBUTES = frozenset({onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS})
_COUNTED = frozenset({"Conv", "ConvTranspose", "MatMul", "Gemm", "Mul"})
# They multiply-accumulate, but not by a rule above: refusing them keeps the totals honest.
_UNSUPPORTED = frozenset(
    {
        "Einsum", "RNN", "GRU", "LSTM", "DeformConv", "ConvInteger", "MatMulInteger",
        "QLinearConv", "QLinearMatMul", "Attention",
    }
)  # fmt: skip
# Shape sub-graphs hold a handful of integers; a bigger tensor is data, never folded.
_FOLD_LIMIT = 1 << 14


@dataclass(frozen=True)
class GraphStats:
    """MACs at the requested batch, parameter elements, and MACs per op type (non-zero only)."""

    macs: int
    params: int
    macs_by_op: dict[str, int] = field(default_factory=dict, hash=False)


def count_graph(
    model: onnx.ModelProto | str | os.PathLike,
    batch: int = 1,
    *,
    batch_dims: Iterable[str] | None = None,
) -> GraphStats:
    """Count the MACs (at ``batch``) and parameters of an ONNX model; rules in the module doc.

    ``batch_dims`` names the symbolic dimensions that are the batch; by default every
    ``dim_param`` on axis 0 of a graph input. The model passed in is not modified.
    """
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch must be a positive int, got {batch!r}")
    if not isinstance(model, onnx.ModelProto):
        model = onnx.load(os.fspath(model))
    _check_supported(model)
    symbols = _batch_symbols(model.graph) if batch_dims is None else frozenset(batch_dims)

    infos = _resolve(model, batch, symbols)
    other: dict[str, Info] | None = None

    def one_element_at_any_batch(name: str) -> bool:
        nonlocal other
        if not symbols:
            return True  # nothing in the graph depends on the batch
        if other is None:  # resolved only when a Mul operand has one element at `batch`
            other = _resolve(model, batch + 1, symbols)
        shape = other.get(name, (0, None))[1]
        return shape is not None and all(isinstance(d, int) for d in shape) and _numel(shape) == 1

    by_op: dict[str, int] = {}
    for node in model.graph.node:
        if node.op_type not in _COUNTED:
            continue
        macs = _node_macs(node, infos, one_element_at_any_batch)
        if macs:
            by_op[node.op_type] = by_op.get(node.op_type, 0) + macs
    return GraphStats(
        macs=sum(by_op.values()),
        params=_count_params(model.graph),
        macs_by_op=dict(sorted(by_op.items())),
    )


def format_macs(n: int) -> str:
    """Three significant digits with a decimal SI prefix: "4.53 G", "12.1 M", "950 K", "512"."""
    if n < 0:
        raise ValueError(f"a MAC count cannot be negative: {n}")
    if n < 1000:
        return str(int(n))
    for exponent, prefix in ((3, "K"), (6, "M"), (9, "G"), (12, "T")):
        value = n / 10**exponent
        # 999.6 K would print as "1000 K": it is "1.00 M".
        if value < 999.5 or prefix == "T":
            break
    decimals = 2 if value < 9.995 else 1 if value < 99.95 else 0
    return f"{value:.{decimals}f} {prefix}"


# ---- what the graph may contain ----


def _check_supported(model: onnx.ModelProto) -> None:
    local = {(f.domain, f.name) for f in model.functions}
    for node in model.graph.node:
        label = _label(node)
        if any(a.type in _GRAPH_ATTRIBUTES for a in node.attribute):
            raise NotImplementedError(f"{label}: nodes with sub-graphs are not counted")
        if (node.domain, node.op_type) in local:
            raise NotImplementedError(f"{label}: model-local functions are not counted")
        if node.domain not in _DEFAULT_DOMAINS:
            raise NotImplementedError(f"{label}: ops of domain {node.domain!r} are not counted")
        if node.op_type in _UNSUPPORTED:
            raise NotImplementedError(f"{label}: no MAC rule for {node.op_type}")


def _label(node: onnx.NodeProto) -> str:
    name = node.name or (node.output[0] if node.output else "?")
    return f"node {name!r} ({node.op_type})"


def _batch_symbols(graph: onnx.GraphProto) -> frozenset[str]:
    initializers = {t.name for t in graph.initializer}
    symbols = set()
    for vi in graph.input:
        if vi.name in initializers:  # IR < 4 lists initializers as inputs; they are no batch
            continue
        dims = vi.type.tensor_type.shape.dim
        if dims and dims[0].HasField("dim_param"):
            symbols.add(dims[0].dim_param)
    return frozenset(symbols)


# ---- shapes ----


def _resolve(model: onnx.ModelProto, batch: int, symbols: frozenset[str]) -> dict[str, Info]:
    """Type and shape of every tensor at this batch: pin, infer, fold shape maths, repeat."""
    work = onnx.ModelProto()
    work.CopyFrom(model)
    graph = work.graph
    # Inference recomputes value_info; stale exporter entries could only conflict with it.
    del graph.value_info[:]
    for vi in list(graph.input) + list(graph.output):
        for dim in vi.type.tensor_type.shape.dim:
            if dim.HasField("dim_param") and dim.dim_param in symbols:
                dim.dim_value = batch
    # Large float initializers go in as typed inputs without data: inference only needs their
    # shapes, and this keeps each round from serialising the weights.
    weights = [t for t in graph.initializer if t.data_type in _FLOAT_TYPES and _numel(t.dims) > 64]
    if weights:
        names = {t.name for t in weights}
        kept = [t for t in graph.initializer if t.name not in names]
        declared = {vi.name for vi in graph.input}
        del graph.initializer[:]
        graph.initializer.extend(kept)
        graph.input.extend(
            helper.make_tensor_value_info(t.name, t.data_type, list(t.dims))
            for t in weights
            if t.name not in declared
        )
    # Values known so far, kept across rounds (decoding every Constant each round is most of
    # the time); small initializers are decoded when a fold first asks for them.
    known: dict[str, np.ndarray] = {}
    lazy = {
        t.name: t
        for t in graph.initializer
        if _numel(t.dims) <= _FOLD_LIMIT and t.data_location != TensorProto.EXTERNAL
    }
    # Each round turns at least one more node into a Constant, so this ends.
    while True:
        inferred = onnx.shape_inference.infer_shapes(work, strict_mode=True, data_prop=True)
        infos = _infos(inferred.graph)
        folded = _fold(graph, infos, known, lazy)
        if not folded:
            _add_initializer_infos(model.graph, infos)
            return infos
        nodes = []
        for node in graph.node:
            if node.op_type != "Constant" and node.output and all(o in folded for o in node.output):
                for out in node.output:
                    tensor = numpy_helper.from_array(folded[out], name=out)
                    nodes.append(helper.make_node("Constant", [], [out], value=tensor))
            else:
                nodes.append(node)
        del graph.node[:]
        graph.node.extend(nodes)


def _infos(graph: onnx.GraphProto) -> dict[str, Info]:
    infos: dict[str, Info] = {}
    for vi in list(graph.input) + list(graph.value_info) + list(graph.output):
        if not vi.type.HasField("tensor_type"):
            continue
        tt = vi.type.tensor_type
        shape = tuple(_dim(d) for d in tt.shape.dim) if tt.HasField("shape") else None
        infos[vi.name] = (tt.elem_type, shape)
    _add_initializer_infos(graph, infos)
    for node in graph.node:
        if node.op_type == "Constant" and node.output:
            info = _constant_info(node)
            if info is not None:
                infos[node.output[0]] = info
    return infos


def _add_initializer_infos(graph: onnx.GraphProto, infos: dict[str, Info]) -> None:
    for t in graph.initializer:
        infos[t.name] = (t.data_type, tuple(int(d) for d in t.dims))
    for s in graph.sparse_initializer:
        infos[s.values.name] = (s.values.data_type, tuple(int(d) for d in s.dims))


def _dim(d: onnx.TensorShapeProto.Dimension) -> Dim:
    if d.HasField("dim_value"):
        return int(d.dim_value)
    if d.HasField("dim_param"):
        return d.dim_param
    return None


def _constant_info(node: onnx.NodeProto) -> Info | None:
    for a in node.attribute:
        if a.name == "value":
            return a.t.data_type, tuple(int(d) for d in a.t.dims)
        if a.name == "sparse_value":
            return a.sparse_tensor.values.data_type, tuple(int(d) for d in a.sparse_tensor.dims)
        if a.name == "value_float":
            return TensorProto.FLOAT, ()
        if a.name == "value_floats":
            return TensorProto.FLOAT, (len(a.floats),)
        if a.name == "value_int":
            return TensorProto.INT64, ()
        if a.name == "value_ints":
            return TensorProto.INT64, (len(a.ints),)
        if a.name == "value_string":
            return TensorProto.STRING, ()
        if a.name == "value_strings":
            return TensorProto.STRING, (len(a.strings),)
    return None


def _numel(shape: Iterable[int]) -> int:
    return math.prod(int(d) for d in shape)


def _concrete(node: onnx.NodeProto, name: str, infos: Mapping[str, Info]) -> tuple[int, ...]:
    shape = infos.get(name, (0, None))[1]
    if shape is None:
        raise ValueError(f"{_label(node)}: the shape of {name!r} is unknown")
    if not all(isinstance(d, int) for d in shape):
        shown = tuple("?" if d is None else d for d in shape)
        raise ValueError(f"{_label(node)}: unresolved dimension in {name!r}, shape {shown}")
    return shape  # type: ignore[return-value]


# ---- constant folding of the shape sub-graphs ----


def _fold(
    graph: onnx.GraphProto,
    infos: Mapping[str, Info],
    known: dict[str, np.ndarray],
    lazy: dict[str, TensorProto],
) -> dict[str, np.ndarray]:
    """Values of the non-Constant node outputs that are computable now, small tensors only.

    ``known`` (values found so far) and ``lazy`` (small initializers not yet decoded) carry
    over between rounds and are updated here.
    """
    folded: dict[str, np.ndarray] = {}

    def value(name: str) -> np.ndarray | None:
        if name not in known and name in lazy:
            known[name] = numpy_helper.to_array(lazy.pop(name))
        return known.get(name)

    for node in graph.node:
        op = node.op_type
        if op == "Constant":
            if node.output[0] not in known:
                arr = _constant_value(node)
                if arr is not None:
                    known[node.output[0]] = arr
            continue
        if op in ("Shape", "Size"):
            shape = infos.get(node.input[0], (0, None))[1]
            if shape is None or not all(isinstance(d, int) for d in shape):
                continue
            if op == "Size":
                out = np.array(_numel(shape), dtype=np.int64)
            else:
                attrs = _attrs(node)
                start, end = attrs.get("start", 0), attrs.get("end", len(shape))
                out = np.array(shape[start:end], dtype=np.int64)
        else:
            fn = _FOLDERS.get(op)
            if fn is None or len(node.output) != 1:
                continue
            inputs = [value(i) if i else None for i in node.input]
            if any(x is None for x, i in zip(inputs, node.input, strict=True) if i):
                continue
            try:
                # Shape maths never divides by zero or overflows; a node that does is data,
                # and a failed fold only leaves its output to inference.
                with np.errstate(all="raise"):
                    out = np.asarray(fn(_attrs(node), inputs))
            except Exception:
                continue
        if out.size > _FOLD_LIMIT or out.dtype == object:
            continue
        known[node.output[0]] = out
        folded[node.output[0]] = out
    return folded


def _attrs(node: onnx.NodeProto) -> dict[str, object]:
    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _constant_value(node: onnx.NodeProto) -> np.ndarray | None:
    for a in node.attribute:
        if a.name == "value" and _numel(a.t.dims) <= _FOLD_LIMIT:
            if a.t.data_location == TensorProto.EXTERNAL:
                return None
            return numpy_helper.to_array(a.t)
        if a.name == "value_float":
            return np.array(a.f, dtype=np.float32)
        if a.name == "value_floats":
            return np.array(list(a.floats), dtype=np.float32)
        if a.name == "value_int":
            return np.array(a.i, dtype=np.int64)
        if a.name == "value_ints":
            return np.array(list(a.ints), dtype=np.int64)
    return None


def _axes(attrs: Mapping[str, object], xs: Sequence[np.ndarray | None], i: int) -> list[int]:
    """Axes from input ``i`` (opset >= 13) or the ``axes`` attribute (older opsets)."""
    if len(xs) > i and xs[i] is not None:
        return [int(a) for a in np.ravel(xs[i])]
    return [int(a) for a in attrs.get("axes", [])]  # type: ignore[union-attr]


def _unsqueeze(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    data, axes = xs[0], _axes(attrs, xs, 1)
    rank = data.ndim + len(axes)
    out = data
    for axis in sorted(a + rank if a < 0 else a for a in axes):
        out = np.expand_dims(out, axis)
    return out


def _squeeze(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    axes = _axes(attrs, xs, 1)
    return np.squeeze(xs[0], axis=tuple(axes) if axes else None)


def _slice(attrs: Mapping[str, object], xs: Sequence[np.ndarray | None]) -> np.ndarray:
    data, starts, ends = xs[0], xs[1], xs[2]
    assert data is not None and starts is not None and ends is not None
    axes = xs[3] if len(xs) > 3 and xs[3] is not None else np.arange(len(starts))
    steps = xs[4] if len(xs) > 4 and xs[4] is not None else np.ones(len(starts), np.int64)
    index: list[slice] = [slice(None)] * data.ndim
    # ONNX Slice clamps like Python slicing, negative indices counting from the end.
    for s, e, a, st in zip(starts, ends, axes, steps, strict=True):
        index[int(a)] = slice(int(s), int(e), int(st))
    return data[tuple(index)]


def _reshape(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    data, shape = xs[0], [int(s) for s in xs[1]]
    if not attrs.get("allowzero", 0):  # 0 copies the input's dimension
        shape = [data.shape[i] if s == 0 else s for i, s in enumerate(shape)]
    return data.reshape(shape)


def _div(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    a, b = xs
    if np.issubdtype(a.dtype, np.integer):
        if np.any(b == 0):
            raise ZeroDivisionError
        # Integer Div truncates towards zero (C semantics), numpy's // floors.
        return (np.sign(a) * np.sign(b) * (np.abs(a) // np.abs(b))).astype(a.dtype)
    return a / b


def _constant_of_shape(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    shape = [int(s) for s in xs[0]]
    if _numel(shape) > _FOLD_LIMIT:
        raise ValueError("too large to fold")
    fill = attrs.get("value")
    fill_value = numpy_helper.to_array(fill) if fill is not None else np.zeros(1, np.float32)
    return np.full(shape, fill_value.reshape(-1)[0], dtype=fill_value.dtype)


def _expand(attrs: Mapping[str, object], xs: Sequence[np.ndarray]) -> np.ndarray:
    shape = np.broadcast_shapes(xs[0].shape, tuple(int(s) for s in xs[1]))
    if _numel(shape) > _FOLD_LIMIT:
        raise ValueError("too large to fold")
    return np.broadcast_to(xs[0], shape).copy()


Folder = Callable[[Mapping[str, object], Sequence], np.ndarray]
_FOLDERS: dict[str, Folder] = {
    "Identity": lambda at, xs: xs[0],
    "Cast": lambda at, xs: xs[0].astype(helper.tensor_dtype_to_np_dtype(at["to"])),
    "Gather": lambda at, xs: np.take(xs[0], xs[1], axis=int(at.get("axis", 0))),
    "Unsqueeze": _unsqueeze,
    "Squeeze": _squeeze,
    "Concat": lambda at, xs: np.concatenate(xs, axis=int(at["axis"])),
    "Slice": _slice,
    "Reshape": _reshape,
    "Transpose": lambda at, xs: np.transpose(xs[0], at.get("perm")),
    "Range": lambda at, xs: np.arange(xs[0], xs[1], xs[2], dtype=xs[0].dtype),
    "ConstantOfShape": _constant_of_shape,
    "Expand": _expand,
    "Add": lambda at, xs: xs[0] + xs[1],
    "Sub": lambda at, xs: xs[0] - xs[1],
    "Mul": lambda at, xs: xs[0] * xs[1],
    "Div": _div,
    "Neg": lambda at, xs: -xs[0],
    "Abs": lambda at, xs: np.abs(xs[0]),
    "Min": lambda at, xs: np.minimum.reduce(np.broadcast_arrays(*xs)),
    "Max": lambda at, xs: np.maximum.reduce(np.broadcast_arrays(*xs)),
    "Equal": lambda at, xs: np.equal(xs[0], xs[1]),
    "Less": lambda at, xs: np.less(xs[0], xs[1]),
    "Greater": lambda at, xs: np.greater(xs[0], xs[1]),
    "Not": lambda at, xs: np.logical_not(xs[0]),
    "Where": lambda at, xs: np.where(xs[0], xs[1], xs[2]),
}


# ---- MACs ----


def _node_macs(
    node: onnx.NodeProto,
    infos: Mapping[str, Info],
    one_element_at_any_batch: Callable[[str], bool],
) -> int:
    op = node.op_type
    if op == "Conv":
        x = _concrete(node, node.input[0], infos)
        w = _concrete(node, node.input[1], infos)
        y = _concrete(node, node.output[0], infos)
        group = int(_attrs(node).get("group", 1))  # type: ignore[call-overload]
        if len(w) < 3 or x[1] != w[1] * group:
            raise ValueError(f"{_label(node)}: input {x} does not fit weight {w}, group {group}")
        return _numel(y) * _numel(w[1:])
    if op == "ConvTranspose":
        x = _concrete(node, node.input[0], infos)
        w = _concrete(node, node.input[1], infos)
        if len(w) < 3 or x[1] != w[0]:
            raise ValueError(f"{_label(node)}: input {x} does not fit weight {w}")
        return _numel(x) * _numel(w[1:])
    if op == "MatMul":
        return _matmul_macs(
            node, _concrete(node, node.input[0], infos), _concrete(node, node.input[1], infos)
        )
    if op == "Gemm":
        a = _concrete(node, node.input[0], infos)
        b = _concrete(node, node.input[1], infos)
        attrs = _attrs(node)
        if len(a) != 2 or len(b) != 2:
            raise ValueError(f"{_label(node)}: Gemm needs 2-D operands, got {a} and {b}")
        m, k = (a[1], a[0]) if attrs.get("transA", 0) else a
        k_b, n = (b[1], b[0]) if attrs.get("transB", 0) else b
        if k != k_b:
            raise ValueError(f"{_label(node)}: inner dimensions differ, {a} and {b}")
        return m * k * n
    if op == "Mul":
        # The output's type, else an input's: inference may not have typed every output.
        types = [infos.get(n, (0, None))[0] for n in (*node.output, *node.input)]
        elem = next((t for t in types if t), 0)
        if not elem:
            raise ValueError(f"{_label(node)}: the element type is unknown")
        if elem not in _FLOAT_TYPES:
            return 0  # integer shape arithmetic
        a = _concrete(node, node.input[0], infos)
        b = _concrete(node, node.input[1], infos)
        for name, shape in ((node.input[0], a), (node.input[1], b)):
            if _numel(shape) <= 1 and one_element_at_any_batch(name):
                return 0  # a rescaling by a scalar
        return _numel(_broadcast(node, a, b))
    raise AssertionError(f"no rule for {op}")


def _broadcast(node: onnx.NodeProto, a: Sequence[int], b: Sequence[int]) -> tuple[int, ...]:
    try:
        return tuple(int(d) for d in np.broadcast_shapes(tuple(a), tuple(b)))
    except ValueError as err:
        raise ValueError(
            f"{_label(node)}: shapes {tuple(a)} and {tuple(b)} do not broadcast"
        ) from err


def _matmul_macs(node: onnx.NodeProto, a: tuple[int, ...], b: tuple[int, ...]) -> int:
    if not a or not b:
        raise ValueError(f"{_label(node)}: MatMul operands cannot be 0-D")
    # numpy: a 1-D left operand is a row (1, K), a 1-D right operand a column (K, 1).
    a2 = (1, *a) if len(a) == 1 else a
    b2 = (*b, 1) if len(b) == 1 else b
    (m, k), (k_b, n) = a2[-2:], b2[-2:]
    if k != k_b:
        raise ValueError(f"{_label(node)}: inner dimensions differ, {a} and {b}")
    batch = _broadcast(node, a2[:-2], b2[:-2])
    return _numel(batch) * m * k * n


# ---- parameters ----


def _count_params(graph: onnx.GraphProto) -> int:
    total = sum(_numel(t.dims) for t in graph.initializer if t.data_type in _FLOAT_TYPES)
    # A sparse initializer's parameters are the values it stores.
    total += sum(
        _numel(s.values.dims)
        for s in graph.sparse_initializer
        if s.values.data_type in _FLOAT_TYPES
    )
    for node in graph.node:
        if node.op_type != "Constant":
            continue
        for a in node.attribute:
            if a.name == "value" and a.t.data_type in _FLOAT_TYPES:
                size = _numel(a.t.dims)
            elif a.name == "sparse_value" and a.sparse_tensor.values.data_type in _FLOAT_TYPES:
                size = _numel(a.sparse_tensor.values.dims)
            elif a.name == "value_floats":
                size = len(a.floats)
            else:
                continue
            if size > 1:  # scalar constants are literals, not learned parameters
                total += size
    return total
