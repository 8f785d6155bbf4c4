"""One 3x3 convolution in fp32 and in int8 at several widths: where onnxruntime's int8 kernel wins (issue 15).

    python benchmarks/research/int8_width.py [--repeats 20]

For each layer shape a one-node ONNX graph (convolution + ReLU) is written (fp32) and quantised
(static QDQ, per channel, uint8 activations, int8 weights, calibrated on 4 random inputs), both are run
interleaved on one thread and profiled; printed per case: the convolution kernel alone (fp32 ``Conv``
against int8 ``QLinearConv``, best of the repeats, onnxruntime's profiler) and the whole graph (with the
int8 graph's quantise, dequantise and layout nodes). First the bundled `fast` model's own layers (its
first pyramid level on a 480 x 320 frame: 1-16 input and 4-21 output channels), then wider 3x3 layers
of the same size, to show from what width onnxruntime's int8 kernels pay off. (onnxruntime's
symmetric int8 convolution, the fast one, takes only layers with input channels a multiple of 4 and
at least 16 output channels; the others go through im2col and an integer GEMM.)
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

# (name, input channels, output channels, kernel (h, w), stride, input (h, w)): the bundled `fast`
# model's convolutions on a 480 x 320 frame's first pyramid level, then wider 3x3 layers of its size
CASES = [
    ("fast features.0", 1, 8, (3, 3), 2, (482, 322)),
    ("fast features.2", 8, 8, (1, 1), 1, (240, 160)),
    ("fast features.5", 8, 16, (3, 3), 1, (240, 160)),
    ("fast features.7", 16, 4, (1, 1), 1, (240, 160)),
    ("fast head.0", 4, 8, (24, 1), 1, (120, 80)),
    ("fast head.1", 8, 16, (1, 24), 1, (97, 80)),
    ("fast head.3", 16, 21, (1, 1), 1, (97, 57)),
    ("3x3", 16, 16, (3, 3), 1, (240, 160)),
    ("3x3", 16, 32, (3, 3), 1, (240, 160)),
    ("3x3", 32, 64, (3, 3), 1, (240, 160)),
    ("3x3", 64, 64, (3, 3), 1, (240, 160)),
]


def conv_model(c_in: int, c_out: int, kernel: tuple[int, int], stride: int, path: Path, rng) -> None:
    kh, kw = kernel
    w = (rng.standard_normal((c_out, c_in, kh, kw)) / np.sqrt(kh * kw * c_in)).astype(np.float32)
    b = np.zeros(c_out, np.float32)
    pads = [1, 1, 1, 1] if kernel == (3, 3) and stride == 1 else [0, 0, 0, 0]
    node = helper.make_node(
        "Conv", ["x", "w", "b"], ["c"], kernel_shape=[kh, kw], pads=pads, strides=[stride, stride]
    )
    relu = helper.make_node("Relu", ["c"], ["y"])
    graph = helper.make_graph(
        [node, relu],
        "conv",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, c_in, None, None])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, c_out, None, None])],
        [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)


class Inputs(CalibrationDataReader):
    def __init__(self, xs):
        self.it = iter(xs)

    def get_next(self):
        x = next(self.it, None)
        return None if x is None else {"x": x}


def session(path: Path, prefix: str) -> ort.InferenceSession:
    o = ort.SessionOptions()
    o.intra_op_num_threads = 1
    o.log_severity_level = 3
    o.enable_profiling = True
    o.profile_file_prefix = prefix
    return ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])


def kernel_ms(profile: str, ops: set[str]) -> float:
    """Best time of one run of the nodes of type ``ops`` in an onnxruntime profile (ms)."""
    runs, this = [], 0.0
    for e in json.loads(Path(profile).read_text()):
        if e.get("cat") == "Session" and e["name"] == "model_run":
            runs.append(this)
            this = 0.0
        elif (
            e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["args"].get("op_name") in ops
        ):
            this += e["dur"] / 1000
    return min(runs[1:] or runs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=20)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    print(f"onnxruntime {ort.__version__}, one thread, best of {a.repeats}")
    print(
        "| layer | in -> out, kernel, input | MMAC | fp32 Conv ms | int8 QLinearConv ms | kernel int8/fp32 | graph fp32 ms | graph int8 ms | graph int8/fp32 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, c_in, c_out, kernel, stride, (h, w)) in enumerate(CASES):
            f32, q8 = Path(tmp, f"c{i}.onnx"), Path(tmp, f"c{i}.int8.onnx")
            conv_model(c_in, c_out, kernel, stride, f32, rng)
            xs = [rng.random((1, c_in, h, w), dtype=np.float32) for _ in range(5)]
            quantize_static(
                str(f32),
                str(q8),
                Inputs(xs[:4]),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
            )
            s = {k: session(m, os.path.join(tmp, k)) for k, m in (("fp32", f32), ("int8", q8))}
            best = {k: np.inf for k in s}
            x = {"x": xs[4]}
            for _ in range(a.repeats):
                for k, sess in s.items():
                    t = time.perf_counter()
                    sess.run(None, x)
                    best[k] = min(best[k], time.perf_counter() - t)
            k32 = kernel_ms(s["fp32"].end_profiling(), {"Conv", "FusedConv"})
            k8 = kernel_ms(s["int8"].end_profiling(), {"QLinearConv"})
            y = s["fp32"].run(None, x)[0]
            mmac = y.shape[2] * y.shape[3] * c_out * c_in * kernel[0] * kernel[1] / 1e6
            g32, g8 = best["fp32"] * 1000, best["int8"] * 1000
            shape = f"{c_in} -> {c_out}, {kernel[0]}x{kernel[1]}{' /2' if stride > 1 else ''}, {h}x{w}"
            print(
                f"| {name} | {shape} | {mmac:.1f} | {k32:.2f} | {k8:.2f} | {k8 / k32:.2f} | {g32:.2f} | {g8:.2f} | {g8 / g32:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
