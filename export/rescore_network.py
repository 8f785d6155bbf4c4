"""The rescoring stage: a small CNN that looks at each proposal's own crop and predicts its IoU with
the object, to re-rank the proposal network's best few (runtime/rescore.py runs it).

The proposal network scores 21 window shapes from one 96x96 receptive field per cell, so neighbouring
windows on one object (IoU 0.3-0.5 with it) often outrank the window that fits. Here each proposal
is cropped as its box grown by ``context``, resampled to ``size x size`` (runtime/crops.py), and a
3-stage CNN plus the box's log-size and the first stage's logit gives a new score.
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..runtime.contract import (
    BOX_DELTAS_KEY,
    CROP_CONTEXT_KEY,
    CROP_SIZE_KEY,
    CROPS_INPUT,
    DELTAS_OUTPUT,
    EXTRAS_DESCRIPTION,
    EXTRAS_INPUT,
    NUM_EXTRAS,
    RESCORE_CHECKPOINT_FORMAT,
    RESCORE_CHECKPOINT_VERSION,
    RESCORE_CONFIG_KEY,
    RESCORE_FORMAT,
    RESCORE_INPUTS,
    RESCORE_VERSION,
    SCORE_OUTPUT,
)
from ..runtime.errors import ConfigError
from .checkpoint import torch_load
from .errors import CheckpointError
from .onnx_export import write_onnx


@dataclass(frozen=True)
class RescoreConfig:
    size: int = 24  # crop side in pixels
    context: float = 1.5  # crop = box grown by this factor about its centre
    channels: tuple[int, ...] = (8, 16, 16)  # Conv(c, 3x3) ReLU MaxPool2, per stage
    hidden: int = 16
    box_deltas: bool = True  # also predict 4 box deltas (runtime/boxes.py decode_deltas) per proposal

    def __post_init__(self) -> None:
        if not self.channels or self.size % (2 ** len(self.channels)) != 0:
            raise ConfigError(f"crop size {self.size} must be divisible by 2^{len(self.channels)}")
        if self.context <= 0 or self.hidden < 1:
            raise ConfigError(f"invalid rescoring config {self}")

    def to_dict(self) -> dict:
        """The configuration as stored (runtime/contract.py names the keys the runtime reads)."""
        d = asdict(self)
        d["channels"] = list(self.channels)
        assert {CROP_SIZE_KEY, CROP_CONTEXT_KEY, BOX_DELTAS_KEY} <= d.keys()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RescoreConfig:
        return cls(**{**d, "channels": tuple(d["channels"])})


class RescoreNet(nn.Module):
    """crops (N, 1, S, S) normalised, extras (N, 3) -> logits (N,)."""

    def __init__(self, cfg: RescoreConfig):
        super().__init__()
        self.cfg = cfg
        layers, c_in = [], 1
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            c_in = c
        self.features = nn.Sequential(*layers)
        side = cfg.size // 2 ** len(cfg.channels)
        self.fc = nn.Linear(c_in * side * side + NUM_EXTRAS, cfg.hidden)
        self.out = nn.Linear(cfg.hidden, 5 if cfg.box_deltas else 1)

    def forward(self, crops: torch.Tensor, extras: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Logits (N,) and box deltas (N, 4) (None without ``box_deltas``)."""
        f = self.features(crops).flatten(1)  # (N, C * S/8 * S/8)
        h = torch.relu(self.fc(torch.cat([f, extras], 1)))
        y = self.out(h)  # (N, 1 or 5)
        return y[:, 0], (y[:, 1:] if self.cfg.box_deltas else None)


class RescoreGraph(nn.Module):
    """The exported graph: raw crops (N, 1, S, S) and extras (N, 3) -> score (N,) in [0, 1] (and box
    deltas (N, 4) with ``box_deltas``); normalisation in the graph."""

    def __init__(self, net: RescoreNet, mean: float, std: float):
        super().__init__()
        self.net = net
        self.register_buffer("mean", torch.tensor(float(mean)))
        self.register_buffer("std", torch.tensor(float(std)))

    def forward(self, crops: torch.Tensor, extras: torch.Tensor):
        logit, deltas = self.net((crops - self.mean) / self.std, extras)
        return torch.sigmoid(logit) if deltas is None else (torch.sigmoid(logit), deltas)


def save_rescorer(
    path, net: RescoreNet, normalization: dict, training: dict, metrics: dict, model_id: str
) -> None:
    """Write a rescorer checkpoint atomically (temp file + rename)."""
    path = Path(path)
    blob = {
        "format": RESCORE_CHECKPOINT_FORMAT,
        "version": RESCORE_CHECKPOINT_VERSION,
        "model_id": model_id,
        "config": net.cfg.to_dict(),
        "normalization": dict(normalization),
        "training": dict(training),
        "metrics": dict(metrics),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
    }
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, tmp)
    tmp.replace(path)


def load_rescorer(path) -> tuple[RescoreNet, dict]:
    """Return ``(net in eval mode, blob)``; CheckpointError with a one-line reason otherwise."""
    path = Path(path)
    blob = torch_load(path, "no such rescorer checkpoint")
    if not isinstance(blob, dict) or blob.get("format") != RESCORE_CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a sonar-proposals rescorer checkpoint")
    if blob.get("version") != RESCORE_CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: rescorer checkpoint version {blob.get('version')!r} "
            f"(this build reads {RESCORE_CHECKPOINT_VERSION})"
        )
    try:
        net = RescoreNet(RescoreConfig.from_dict(blob["config"]))
        net.load_state_dict(blob["state_dict"])
        for key in ("mean", "std"):  # numbers, or the checkpoint is inconsistent
            float(blob["normalization"][key])
    except (TypeError, ValueError, RuntimeError, KeyError, ConfigError) as exc:
        raise CheckpointError(
            f"{path}: inconsistent rescorer checkpoint ({str(exc).splitlines()[0][:200]})"
        ) from None
    return net.eval(), blob


def export_rescorer(blob: dict, net: RescoreNet, path, opset: int = 17) -> float:
    """Write the rescorer as ONNX (inputs ``crops`` (N, 1, S, S) raw pixels and ``extras`` (N, 3),
    output ``score`` (N,)) with its metadata, atomically; returns max |onnxruntime - torch| on random
    inputs of three batch sizes, relative to max(1, |value|) (the exactness check)."""
    import onnx
    import onnxruntime as ort

    path = Path(path)
    norm = blob["normalization"]
    graph = RescoreGraph(net, norm["mean"], norm["std"]).eval()
    s = net.cfg.size
    dummy = (torch.zeros(4, 1, s, s), torch.zeros(4, NUM_EXTRAS))
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outs = [SCORE_OUTPUT, DELTAS_OUTPUT] if net.cfg.box_deltas else [SCORE_OUTPUT]
        axes = {name: {0: "n"} for name in [*RESCORE_INPUTS, *outs]}
        torch.onnx.export(
            graph,
            dummy,
            buf,
            input_names=list(RESCORE_INPUTS),
            output_names=outs,
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    proto = onnx.load_from_string(buf.getvalue())
    proto.doc_string = "sonar-proposals rescorer: proposal crops in, predicted IoU-objectness out"
    meta = {
        "sonar_proposals.format": RESCORE_FORMAT,
        "sonar_proposals.version": str(RESCORE_VERSION),
        "model_id": str(blob["model_id"]),
        RESCORE_CONFIG_KEY: json.dumps(net.cfg.to_dict()),
        "inputs": json.dumps(
            {
                CROPS_INPUT: "raw pixels, box grown by context, size x size (runtime/crops.py)",
                EXTRAS_INPUT: EXTRAS_DESCRIPTION,
            }
        ),
        "normalization": json.dumps({**norm, "applied": "in graph: (crops - mean) / std"}),
        "training": json.dumps(blob.get("training", {}), default=str),
        "metrics": json.dumps(
            {k: v for k, v in blob.get("metrics", {}).items() if k != "history"}, default=str
        ),
    }
    write_onnx(proto, meta, path)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(0)
    worst = 0.0
    with torch.no_grad():
        for n in (1, 7, 100):
            c, e = torch.rand(n, 1, s, s, generator=gen) * 255, torch.randn(n, NUM_EXTRAS, generator=gen)
            got = sess.run(outs, {CROPS_INPUT: c.numpy(), EXTRAS_INPUT: e.numpy()})
            ref = graph(c, e)
            ref = ref if isinstance(ref, tuple) else (ref,)
            # relative to the size of the values (deltas are not bounded like the scores)
            rel = [
                float((np.abs(g - r.numpy()) / np.maximum(1.0, np.abs(r.numpy()))).max())
                for g, r in zip(got, ref)
            ]
            worst = max([worst, *rel])
    return worst
