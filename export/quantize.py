"""Static int8 quantisation (onnxruntime, QDQ, calibrated on real or synthetic frames)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..runtime.contract import FRAME_INPUT
from ..runtime.listfile import read_stems
from ..runtime.png import read_png
from ..runtime.synth import synth_frame
from .errors import ExportError


def calibration_frames(folder: str | None, count: int = 32, names: str | None = None) -> list[np.ndarray]:
    """Up to ``count`` PNG frames from ``folder`` (those listed in the ``names`` file, else all, sorted
    by name), else synthetic frames. Calibrate on training frames, never on the evaluation split."""
    if folder:
        if names:
            stems = read_stems(names)
            files = [Path(folder) / f"{n}.png" for n in stems][:count]
        else:
            files = sorted(Path(folder).glob("*.png"))[:count]
        if not files:
            raise ExportError(f"{folder}: no PNG frames for calibration")
        return [read_png(f).astype(np.float32) for f in files]
    return [synth_frame(10_000 + i).image.astype(np.float32) for i in range(count)]


def network_inputs(model: Path, frames: list[np.ndarray]) -> list[np.ndarray]:
    """``frames`` (0..255 values) as the engine feeds them to ``model``'s network: its working frames,
    downscaled to its own ``max_side`` and normalised where its metadata names an intensity
    normalisation (runtime/normalize.py), so that int8 ranges are calibrated on the values it will see."""
    from ..runtime.engine import Engine

    engine = Engine(model, precision="fp32")
    return [engine.working(np.clip(np.rint(f), 0, 255).astype(np.uint8))[0] for f in frames]


def quantize(fp32_path: Path, int8_path: Path, frames: list[np.ndarray]) -> Path:
    """``int8_path``: ``fp32_path`` (a proposal network) as static int8, calibrated on ``frames``."""
    return quantize_feeds(
        fp32_path, int8_path, [{FRAME_INPUT: f[None, None]} for f in frames]
    )  # (1, 1, H, W)


def quantize_feeds(fp32_path: Path, int8_path: Path, feeds: list[dict[str, np.ndarray]]) -> Path:
    """``int8_path``: any of the project's ONNX files as static int8 (QDQ, per channel, uint8
    activations, int8 weights), calibrated on ``feeds`` (input name -> array), metadata copied."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(feeds)

        def get_next(self):
            return next(self.it, None)

    pre = int8_path.with_name(int8_path.stem + ".pre.onnx")
    tmp = int8_path.with_name(int8_path.stem + ".tmp.onnx")  # renamed when complete: never half a file
    try:
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        quantize_static(
            str(pre),
            str(tmp),
            Reader(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
        )
        _copy_metadata(fp32_path, tmp)
        tmp.replace(int8_path)
    finally:
        pre.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    return int8_path


def _copy_metadata(src: Path, dst: Path) -> None:
    import onnx

    a, b = onnx.load(str(src)), onnx.load(str(dst))
    del b.metadata_props[:]
    for p in a.metadata_props:
        value = p.value + "-int8" if p.key == "model_id" else p.value
        b.metadata_props.add(key=p.key, value=value)
    dst.write_bytes(b.SerializeToString())


def compare(fp32_path: Path, int8_path: Path, frames: list[np.ndarray], repeats: int = 10) -> dict:
    """Per-frame time on one thread of both models and the int8 objectness error on ``frames``."""
    import onnxruntime as ort

    def session(p):
        o = ort.SessionOptions()
        o.intra_op_num_threads = 1
        o.inter_op_num_threads = 1
        return ort.InferenceSession(str(p), o, providers=["CPUExecutionProvider"])

    s32, s8 = session(fp32_path), session(int8_path)
    errs = []
    for f in frames:
        x = {FRAME_INPUT: f[None, None]}
        errs += [np.abs(a - b).ravel() for a, b in zip(s32.run(None, x), s8.run(None, x)) if a.size]
    err = np.concatenate(errs)
    x = {FRAME_INPUT: frames[0][None, None]}

    def timed(s):
        s.run(None, x)
        t = time.perf_counter()
        for _ in range(repeats):
            s.run(None, x)
        return (time.perf_counter() - t) / repeats * 1000

    return {
        "fp32_ms": timed(s32),
        "int8_ms": timed(s8),
        "mean_abs_err": float(err.mean()),
        "max_abs_err": float(err.max()),
        "frames": len(frames),
    }
