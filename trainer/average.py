"""``sonar-average``: one checkpoint whose weights are the mean of several of the same model.

The epochs of one run (``sonar-train --keep-epochs``) with a constant learning rate scatter about a
minimum: their validation loss moves by a tenth from one epoch to the next. Their mean (stochastic
weight averaging, Izmailov et al. 2018, over the saved epochs) lies nearer its centre; the network has
no batch statistics to recompute, so the mean is the model. Every input must be the same network
(model and window configuration, the same tensors) trained on frames normalised the same way; the
result keeps the last input's normalisation and training record, adds ``averaged`` (the inputs) to
it, and carries no resumable state.

    sonar-average runs/any/s1ft/epoch{1..8}.pt -o runs/any/s1ft/average.pt --model-id fast-any-v2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..export.checkpoint import read_checkpoint
from ..runtime.errors import ConfigError
from .errors import CheckpointError

__all__ = ["average_checkpoints", "main"]

_SAME = ("model_config", "window_config", "normalization")


def average_checkpoints(paths: list[str], out: str, model_id: str = "") -> dict:
    """Write the mean of checkpoints ``paths`` to ``out`` (atomically) and return its blob;
    CheckpointError naming the first input that differs from the first one."""
    import torch

    if not paths:
        raise ConfigError("sonar-average needs at least one checkpoint")
    blobs = [read_checkpoint(p) for p in paths]
    first = blobs[0]
    intensity = (first.get("training") or {}).get("config", {}).get("intensity")
    for p, b in zip(paths[1:], blobs[1:]):
        for key in _SAME:
            if b.get(key) != first.get(key):
                raise CheckpointError(f"{p}: its {key} differs from {paths[0]}'s: not the same model")
        if (b.get("training") or {}).get("config", {}).get("intensity") != intensity:
            raise CheckpointError(f"{p}: trained on frames normalised otherwise than {paths[0]}")
        sd, sd0 = b["state_dict"], first["state_dict"]
        if sd.keys() != sd0.keys() or any(sd[k].shape != sd0[k].shape for k in sd0):
            raise CheckpointError(f"{p}: its tensors differ from {paths[0]}'s: not the same model")
    state = {
        k: (sum(b["state_dict"][k].double() for b in blobs) / len(blobs)).to(v.dtype)
        for k, v in first["state_dict"].items()
    }
    last = blobs[-1]
    blob = {k: v for k, v in last.items() if k not in ("state_dict", "train_state")}
    blob["state_dict"] = state
    blob["training"] = {**(last.get("training") or {}), "averaged": [str(p) for p in paths]}
    blob["metrics"] = {}  # the inputs' validation figures are not this model's
    if model_id:
        blob["model_id"] = model_id
    dest = Path(out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(dest)
    return blob


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="sonar-average", description="one checkpoint: the mean of the weights of several of one model"
    )
    p.add_argument("checkpoints", nargs="+", help="sonar-train checkpoints of the same model")
    p.add_argument("-o", "--out", required=True, help="the averaged checkpoint (.pt)")
    p.add_argument("--model-id", default="", help="its model_id (default: the last input's)")
    args = p.parse_args(argv)
    try:
        blob = average_checkpoints(args.checkpoints, args.out, args.model_id)
    except (CheckpointError, ConfigError, OSError) as exc:
        print(f"sonar-average: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {blob['model_id']}, the mean of {len(args.checkpoints)} checkpoints")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
