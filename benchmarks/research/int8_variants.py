"""int8 quantisation variants of a model against its fp32 file, one thread, interleaved (issue 15).

    python benchmarks/research/int8_variants.py [MODEL.onnx]

Calibrates on the first 16 of the first 896 training frames (never val), writes runs/int8/v_*.onnx and
prints the best of 15 session.run per variant on one frame, with the largest objectness error.
"""

import os
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process
from sonar_proposals.export.quantize import calibration_frames

os.sched_setaffinity(0, {0})
D = "../shared/data/watertank"
os.makedirs("runs/int8", exist_ok=True)
Path("runs/int8/cal.txt").write_text("\n".join(Path(D + "/splits/train.txt").read_text().split()[:16]) + "\n")
fr = calibration_frames(D + "/images", 16, "runs/int8/cal.txt")
src = sys.argv[1] if len(sys.argv) > 1 else "runtime/models/fast.onnx"
pre = "runs/int8/pre.onnx"
quant_pre_process(src, pre, skip_symbolic_shape=True)
names = [n.name for n in onnx.load(pre).graph.node if n.op_type == "Conv"]
first = [n for n in names if "features.0" in n]
head = [n for n in names if "head.0" in n]
wide = [n for n in names if "features.5" in n or "head.1" in n]  # bundled fast's 8 -> 16 layers
V = {
    "qdq_pc": dict(quant_format=QuantFormat.QDQ, per_channel=True),
    "qop_pc": dict(quant_format=QuantFormat.QOperator, per_channel=True),
    "qdq_pt": dict(quant_format=QuantFormat.QDQ, per_channel=False),
    "qdq_no_first": dict(quant_format=QuantFormat.QDQ, per_channel=True, nodes_to_exclude=first),
    "qdq_no_first_head": dict(quant_format=QuantFormat.QDQ, per_channel=True, nodes_to_exclude=first + head),
    "qdq_head_only": dict(quant_format=QuantFormat.QDQ, per_channel=True, nodes_to_quantize=head),
    # only the layers where int8 kernels gain (benchmarks/research/int8_width.py): 8 input, 16 output channels
    "qdq_8to16_only": dict(quant_format=QuantFormat.QDQ, per_channel=True, nodes_to_quantize=wide),
}


class R(CalibrationDataReader):
    def __init__(s):
        s.it = iter(fr)

    def get_next(s):
        f = next(s.it, None)
        return None if f is None else {"frame": f[None, None]}


paths = {"fp32": src}
for k, kw in V.items():
    out = f"runs/int8/v_{k}.onnx"
    quantize_static(pre, out, R(), activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, **kw)
    paths[k] = out
S = {}
for k, p in paths.items():
    o = ort.SessionOptions()
    o.intra_op_num_threads = 1
    o.log_severity_level = 3
    S[k] = ort.InferenceSession(p, o, providers=["CPUExecutionProvider"])
x = {"frame": fr[0][None, None]}
ref = S["fp32"].run(None, x)
best = {k: np.inf for k in S}
for _ in range(15):
    for k, s in S.items():
        t = time.perf_counter()
        s.run(None, x)
        best[k] = min(best[k], time.perf_counter() - t)
for k, s in S.items():
    err = max(float(np.abs(a - b).max()) for a, b in zip(ref, s.run(None, x)))
    print(f"{k:20s} {best[k] * 1000:6.1f} ms  max abs err {err:.4f}")
