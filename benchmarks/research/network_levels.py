"""Where a proposal network's multiply-accumulates and time go, per pyramid level and per layer.

    python benchmarks/research/network_levels.py trainer/models/fast.pt [more checkpoints] [--height 320 --width 480]

For each checkpoint: the MACs of every convolution on every level of a ``height`` x ``width`` frame
(counted from the layer shapes and each level's padded size: a conv's output positions times
c_in * kh * kw * c_out), then the time of the backbone alone and of backbone + head on each level with
onnxruntime on one thread (each part exported to its own ONNX file in a temporary folder; the head's
time is the difference). Pooling, ReLU, padding and normalisation are not counted.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from sonar_proposals.export.checkpoint import load_checkpoint
from sonar_proposals.export.fcn import FullyConvolutional
from sonar_proposals.runtime.windows import padded_levels
from torch import nn


def conv_macs(seq: nn.Module, h: int, w: int) -> tuple[list[tuple[str, int]], int, int]:
    """MACs of each Conv2d of ``seq`` (run in order) on an (h, w) input; returns the rows and the
    output size. 'same'-padded 3x3 and 1x1 convs keep the size, MaxPool2d(2) halves it."""
    rows = []
    for m in seq.modules():
        if isinstance(m, nn.Conv2d):
            kh, kw = m.kernel_size
            ph, pw = m.padding
            h, w = h + 2 * ph - kh + 1, w + 2 * pw - kw + 1
            macs = max(h, 0) * max(w, 0) * m.in_channels * kh * kw * m.out_channels
            rows.append((f"Conv({m.out_channels}, {kh}x{kw}) from {m.in_channels}", macs))
        elif isinstance(m, nn.MaxPool2d):
            h, w = h // 2, w // 2
    return rows, h, w


def ort_ms(module: nn.Module, x: np.ndarray, folder: Path, name: str, repeats: int) -> float:
    """Median ms of ``module`` on ``x`` with onnxruntime, one intra-op thread."""
    import onnxruntime as ort

    path = folder / f"{name}.onnx"
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, (torch.from_numpy(x),), str(path), opset_version=17, dynamo=False)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    feed = {sess.get_inputs()[0].name: x}
    sess.run(None, feed)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, feed)
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def report(path: str, height: int, width: int, repeats: int) -> None:
    model, mcfg, wcfg, blob = load_checkpoint(path)
    fcn = FullyConvolutional(model).eval()
    frame = np.random.default_rng(0).uniform(0, 255, (height, width)).astype(np.float32)
    print(
        f"== {path} ({blob['model_id']}; channels {mcfg.channels}, hidden {mcfg.fc_hidden}, head {mcfg.head}"
        f"{f' rank {mcfg.rank}' if mcfg.rank else ''}), frame {height}x{width}"
    )
    total_b = total_h = 0
    tb_all = tf_all = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for lv, level in enumerate(padded_levels(frame, wcfg)):
            hp, wp = level.shape
            brows, hf, wf = conv_macs(fcn.features, hp, wp)
            hrows, r, c = conv_macs(fcn.head, hf, wf)
            b, hd = sum(m for _, m in brows), sum(m for _, m in hrows)
            total_b, total_h = total_b + b, total_h + hd
            x = level[None, None].astype(np.float32)
            tb = ort_ms(fcn.features, x, Path(tmp), f"b{lv}", repeats)
            tf = ort_ms(fcn, x, Path(tmp), f"f{lv}", repeats)
            tb_all, tf_all = tb_all + tb, tf_all + tf
            print(
                f"level {lv} (scale {wcfg.scales[lv]:g}): padded {hp}x{wp}, features {hf}x{wf}, {r}x{c} cells"
            )
            for name, m in brows + hrows:
                print(f"  {name:<26} {m / 1e6:8.2f} M")
            print(
                f"  backbone {b / 1e6:.1f} M = {b / (hp * wp):.0f} per padded pixel, {tb:.2f} ms; "
                f"head {hd / 1e6:.1f} M = {hd / max(r * c, 1):.0f} per cell, {tf - tb:.2f} ms"
            )
    print(
        f"all levels: backbone {total_b / 1e6:.1f} M, head {total_h / 1e6:.1f} M, "
        f"{(total_b + total_h) / 1e6:.1f} M MACs per frame; network {tf_all:.2f} ms "
        f"(backbone {tb_all:.2f} ms, head {tf_all - tb_all:.2f} ms), onnxruntime 1 thread"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--repeats", type=int, default=30)
    a = p.parse_args()
    torch.set_num_threads(1)
    for path in a.checkpoints:
        report(path, a.height, a.width, a.repeats)


if __name__ == "__main__":
    main()
