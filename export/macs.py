"""Multiply-accumulates of an ONNX graph for one frame size, counted from the graph itself.

Conv (and QLinearConv, ConvInteger): output elements x kernel height x kernel width x input channels per
group; MatMul (and MatMulInteger, QLinearMatMul) and Gemm: output elements x the reduced dimension.
Shapes come from onnx shape inference with the frame input fixed to ``1 x 1 x height x width`` and,
where it cannot tell (padding computed in the graph), from one onnxruntime run of a zero frame with
every node output exposed. Other ops (activations, pooling, quantise/dequantise) are not counted. benchmarks/speed.py prints the total
against the core's peak (runtime/cpu.py).
"""

from __future__ import annotations

import math
import os

from .errors import ExportError

CONV_OPS = ("Conv", "QLinearConv", "ConvInteger")
MATMUL_OPS = ("MatMul", "MatMulInteger", "QLinearMatMul", "Gemm")


def _shapes(model) -> dict[str, tuple[int, ...]]:
    import onnx

    g = model.graph
    out = {t.name: tuple(t.dims) for t in g.initializer}
    for v in list(g.input) + list(g.value_info) + list(g.output):
        dims = v.type.tensor_type.shape.dim
        if dims and all(d.HasField("dim_value") for d in dims):
            out.setdefault(v.name, tuple(d.dim_value for d in dims))
    for n in g.node:  # Constant nodes (weights folded into the graph that way)
        if n.op_type == "Constant":
            for a in n.attribute:
                if a.name == "value":
                    out.setdefault(n.output[0], tuple(onnx.numpy_helper.to_array(a.t).shape))
    return out


def _run_shapes(model, height: int, width: int) -> dict[str, tuple[int, ...]]:
    """Every node output's shape from one onnxruntime run of a zero frame."""
    import numpy as np
    import onnx
    import onnxruntime as ort

    m = onnx.ModelProto()
    m.CopyFrom(model)
    have = {o.name for o in m.graph.output}
    for n in m.graph.node:
        for name in n.output:
            if name and name not in have:
                m.graph.output.add().name = name
                have.add(name)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    opts.log_severity_level = 3
    x = np.zeros((1, 1, height, width), np.float32)
    try:
        s = ort.InferenceSession(m.SerializeToString(), opts, providers=["CPUExecutionProvider"])
        names = [o.name for o in s.get_outputs()]
        outs = s.run(names, {m.graph.input[0].name: x})
    except Exception:  # onnxruntime raises several private exception types
        return {}
    return {n: tuple(o.shape) for n, o in zip(names, outs)}


def count_macs(path: str | os.PathLike, height: int, width: int) -> dict[str, int]:
    """MACs per op type for one ``height`` x ``width`` frame through the model at ``path``; ExportError
    if a counted op's shapes cannot be inferred."""
    import onnx

    model = onnx.load(str(path))
    inp = model.graph.input[0].type.tensor_type.shape.dim
    for d, v in zip(inp, (1, 1, height, width)):
        d.ClearField("dim_param")
        d.dim_value = v
    model = onnx.shape_inference.infer_shapes(model)
    shapes = _shapes(model)
    ran = False
    total: dict[str, int] = {}
    for n in model.graph.node:
        if n.op_type not in CONV_OPS + MATMUL_OPS:
            continue
        w_name = n.input[3] if n.op_type in ("QLinearConv", "QLinearMatMul") else n.input[1]
        a_name = n.input[0]
        if not ran and any(x not in shapes for x in (n.output[0], w_name, a_name)):
            shapes, ran = {**_run_shapes(model, height, width), **shapes}, True
        out, w, a = shapes.get(n.output[0]), shapes.get(w_name), shapes.get(a_name)
        if out is None or w is None or (n.op_type in MATMUL_OPS and a is None):
            raise ExportError(f"{path}: cannot infer the shapes of {n.op_type} node {n.name!r}")
        if n.op_type in CONV_OPS:
            per_out = math.prod(w[1:])  # (C_out, C_in / group, kH, kW): one output's reduction
        elif n.op_type == "Gemm":
            trans_a = any(x.name == "transA" and x.i for x in n.attribute)
            per_out = a[0] if trans_a else a[-1]
        else:
            per_out = a[-1]
        total[n.op_type] = total.get(n.op_type, 0) + math.prod(out) * per_out
    return total
