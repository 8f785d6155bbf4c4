"""Write a checkpoint as one self-contained ONNX file with metadata, and prove the rewrite exact."""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..runtime.contract import DEFAULTS_KEY, FRAME_INPUT, METADATA_FORMAT, METADATA_VERSION
from ..runtime.synth import SynthConfig, synth_frame
from ..runtime.windows import WindowConfig, padded_levels
from .fcn import FullyConvolutional, ProposalNet, output_names

OPSET = 17
CHECK_SIZES = ((480, 320), (211, 257), (193, 200), (600, 800))  # each level must fit one window


def build_net(model, windows: WindowConfig, normalization: dict) -> ProposalNet:
    return ProposalNet(model, windows, normalization["mean"], normalization["std"]).eval()


def metadata(blob: dict, windows: WindowConfig, defaults: dict | None = None) -> dict[str, str]:
    """Everything the runtime needs, as ONNX string metadata (the runtime duplicates none of it).
    ``defaults``: recommended proposal settings (top_k, nms_iou) the runtime uses unless told otherwise."""
    metrics = {k: v for k, v in blob.get("metrics", {}).items() if k != "history"}
    return {
        DEFAULTS_KEY: json.dumps(defaults or {}),
        "sonar_proposals.format": METADATA_FORMAT,
        "sonar_proposals.version": str(METADATA_VERSION),
        "model_id": str(blob["model_id"]),
        "window_config": windows.to_json(),
        "input": json.dumps(
            {
                "name": FRAME_INPUT,
                "layout": "NCHW",
                "batch": 1,
                "channels": 1,
                "units": "raw pixel values (0..255 for 8-bit frames)",
            }
        ),
        "normalization": json.dumps(
            {**blob["normalization"], "applied": "in graph, after padding: (x - mean) / std"}
        ),
        "outputs": json.dumps(output_names(windows)),
        "model_config": json.dumps(blob["model_config"]),
        "training": json.dumps(blob.get("training", {}), default=str),
        "metrics": json.dumps(metrics, default=str),
    }


def export_onnx(net: ProposalNet, windows: WindowConfig, meta: dict[str, str], path: str | Path) -> Path:
    """Export with dynamic height and width, embed metadata, write atomically; returns the path."""
    import onnx

    path = Path(path)
    dummy = torch.zeros(1, 1, 480, 320)
    names = output_names(windows)
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and constant-folding notes
        torch.onnx.export(
            net,
            (dummy,),
            buf,
            input_names=[FRAME_INPUT],
            output_names=names,
            dynamic_axes={FRAME_INPUT: {2: "height", 3: "width"}},
            opset_version=OPSET,
            dynamo=False,
        )
    proto = onnx.load_from_string(buf.getvalue())
    proto.doc_string = (
        "sonar-proposals objectness network: raw frame in, one objectness map per pyramid level out"
    )
    return write_onnx(proto, meta, path)


def write_onnx(proto, meta: dict[str, str], path: Path) -> Path:
    """Replace the model's metadata by ``meta``, check it, write it atomically (temp file + rename)."""
    import onnx

    del proto.metadata_props[:]
    for k, v in sorted(meta.items()):
        proto.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(proto)
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(proto.SerializeToString())  # small model: weights inline, no external .data file
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class Checks:
    head_vs_fc: float  # (a) max |conv head - FC model| on 96x96 inputs
    ort_vs_torch: float  # (b) max |onnxruntime - torch| over full frames of several sizes
    cells_mean: float  # (c) mean |full-frame cell - patch model on its 96x96 crop|
    cells_max: float
    cells_compared: int
    head_vs_fc_logits: float = 0.0  # (a) the same before the sigmoid

    def lines(self) -> list[str]:
        return [
            f"(a) conv head vs FC model on 96x96 inputs: max abs diff {self.head_vs_fc:.3g} "
            f"(logits {self.head_vs_fc_logits:.3g})",
            f"(b) onnxruntime vs torch on frames {', '.join(f'{h}x{w}' for h, w in CHECK_SIZES)}: "
            f"max abs diff {self.ort_vs_torch:.3g}",
            f"(c) {self.cells_compared} full-frame cells vs patch model on their 96x96 crops: "
            f"mean abs diff {self.cells_mean:.3g}, max {self.cells_max:.3g} (not zero by design: the "
            f"patch model zero-pads its 3x3 convolutions at the crop's border, the frame has real pixels there)",
        ]


def check_export(
    model, net: ProposalNet, windows: WindowConfig, normalization: dict, onnx_path, seed: int = 0
) -> Checks:
    """Run the three checks of exactness; raises nothing, returns the figures."""
    import onnxruntime as ort

    gen = torch.Generator().manual_seed(seed)
    mean, std = normalization["mean"], normalization["std"]
    fcn = FullyConvolutional(model).eval()
    s = model.cfg.input_size
    with torch.no_grad():
        frame = synth_frame(seed + 1).image.astype(np.float32)
        ys = torch.randint(0, frame.shape[0] - s, (16,), generator=gen).tolist()
        xs = torch.randint(0, frame.shape[1] - s, (16,), generator=gen).tolist()
        crops = np.stack([frame[y : y + s, x : x + s] for y, x in zip(ys, xs)])  # (16, s, s) real-looking
        x = torch.cat([torch.from_numpy(crops)[:, None], torch.rand(8, 1, s, s, generator=gen) * 255])
        x = (x - mean) / std  # (24, 1, s, s)
        a = float((fcn(x)[:, :, 0, 0] - model(x)).abs().max())  # (24, K, 1, 1) -> (24, K)
        a_logit = float((fcn.head(fcn.features(x))[:, :, 0, 0] - model.logits(x)).abs().max())
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        sess = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
        b = 0.0
        for h, w in CHECK_SIZES:
            frame = torch.rand(1, 1, h, w, generator=gen) * 255
            ref = net(frame)
            got = sess.run(None, {FRAME_INPUT: frame.numpy()})
            b = max([b] + [float(np.abs(g - r.numpy()).max()) if g.size else 0.0 for g, r in zip(got, ref)])
        # (c) every cell of a small synthetic frame, every level, against the patch model on its crop.
        img = synth_frame(seed, SynthConfig(width=200, height=240)).image.astype(np.float32)
        maps = net(torch.from_numpy(img)[None, None])
        diffs = []
        for lvl, m in zip(padded_levels(img, windows), maps):
            _, k, rows, cols = m.shape
            if rows * cols == 0:
                continue
            st = windows.stride
            rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
            crops = np.stack(
                [lvl[st * r : st * r + s, st * c : st * c + s] for r, c in zip(rr.ravel(), cc.ravel())]
            )
            xc = (torch.from_numpy(crops)[:, None] - mean) / std  # (rows*cols, 1, s, s)
            patch = torch.cat([model(xc[i : i + 256]) for i in range(0, len(xc), 256)])  # (rows*cols, K)
            full = m[0].permute(1, 2, 0).reshape(-1, k)  # (K, rows, cols) -> (rows*cols, K)
            d = (full - patch).abs().numpy()
            diffs.append(d.ravel())
        allc = np.concatenate(diffs)
        n_cells = int(allc.size // model.cfg.num_outputs)
    return Checks(a, b, float(allc.mean()), float(allc.max()), n_cells, a_logit)
