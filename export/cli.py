"""``export-onnx model.pt [-o model.onnx] [--int8]``: the checkpoint as a runnable ONNX model, checked.

``export-onnx model.onnx --int8``: an exported proposal model's int8 variant only, ``model.int8.onnx``
beside it (the name the engine looks for, runtime/loader.py).

``export-onnx model.onnx --rescorer rescore.pt -o out.onnx [--default-...]``: an exported proposal model
with another rescorer: the same network and metadata, the rescorer written beside ``out.onnx`` and the
defaults given laid over the model's own (a retrained rescorer on a first stage whose checkpoint is not
at hand, as the leave-classes-out folds' published ones; the same file as exporting the checkpoint so).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from ..runtime.argtypes import non_negative_int, positive_int, top_k, unit_float
from ..runtime.contract import DEFAULT_KEYS, DEFAULTS_KEY, INTENSITY_KEY, RESCORER_KEY
from ..runtime.errors import ConfigError, SonarRuntimeError
from ..runtime.normalize import Intensity
from .errors import CheckpointError, ExportError

# Largest |difference| the exactness checks accept. float32 sums of 24 x 24 x C products come out a few
# 1e-6 apart in another order, and torch's thread count changes the order: with one torch thread the
# tiny model's onnxruntime-vs-torch check gave 1.007e-5 (1e-5 failed it); a wrong rewrite (padding, a
# transposed kernel) differs by 1e-2 and more.
TOLERANCE = 5e-5
# The recommended settings stored in a model (runtime/contract.py DEFAULT_KEYS) and the ExportConfig
# fields (--default-* flags) that give them.
DEFAULT_FIELDS = dict(
    zip(
        DEFAULT_KEYS,
        (
            "default_top_k",
            "default_nms",
            "default_pre_nms",
            "default_rescore",
            "default_max_side",
            "default_min_side",
            "default_fan_only",
        ),
        strict=True,
    )
)


@dataclass(frozen=True)
class ExportConfig:
    checkpoint: str
    output: str | None = None
    int8: bool = False
    calibration: str | None = None
    calibration_frames: int = 32
    calibration_list: str | None = None
    check: bool = True
    default_top_k: int | None = None
    default_nms: float | None = None
    default_pre_nms: int | None = None
    rescorer: str | None = None  # rescorer checkpoint (sonar-train-rescore): written as NAME.rescore.onnx
    default_rescore: int | None = None
    default_max_side: int | None = None
    default_min_side: int | None = None
    default_fan_only: bool | None = None  # stored as the model's fan_only default (absent: off)
    intensity: str | None = None  # JSON parameters of the intensity normalisation ("{}": the contract's)


def parse_args(argv=None) -> ExportConfig:
    p = argparse.ArgumentParser(prog="export-onnx", description=__doc__.splitlines()[0])
    p.add_argument(
        "checkpoint",
        help="checkpoint by sonar-train (.pt), or an exported model (.onnx, with --int8 or --rescorer)",
    )
    p.add_argument("-o", "--output", help="ONNX file (default: the checkpoint's name with .onnx)")
    p.add_argument("--int8", action="store_true", help="also write a static int8 (QDQ) model, NAME.int8.onnx")
    p.add_argument("--calibration", help="folder of PNG frames for int8 calibration (default: synthetic)")
    p.add_argument("--calibration-frames", type=positive_int, default=32)
    p.add_argument("--calibration-list", help="file of frame names to calibrate on (e.g. splits/train.txt)")
    p.add_argument("--no-check", dest="check", action="store_false", help="skip the exactness checks")
    p.add_argument("--default-top-k", type=top_k, help="recommended proposals per frame, stored in the model")
    p.add_argument("--default-nms", type=unit_float, help="recommended NMS IoU, stored in the model")
    p.add_argument(
        "--default-pre-nms",
        type=positive_int,
        help="recommended candidates entering NMS, stored in the model",
    )
    p.add_argument(
        "--rescorer", help="rescorer checkpoint (sonar-train-rescore), written as NAME.rescore.onnx"
    )
    p.add_argument(
        "--default-rescore",
        type=non_negative_int,
        help="recommended proposals to re-rank, stored in the model",
    )
    p.add_argument(
        "--default-max-side",
        type=non_negative_int,
        help="working size stored in the model: longer frames are downscaled to it (0: never)",
    )
    p.add_argument(
        "--default-min-side",
        type=positive_int,
        help="stored in the model: frames whose longer side is shorter are upsampled by a whole factor",
    )
    p.add_argument(
        "--default-fan-only",
        action="store_const",
        const=True,
        help="store in the model: drop proposals centred outside the frame's fan (runtime/valid.py)",
    )
    p.add_argument(
        "--intensity",
        nargs="?",
        const="{}",
        type=intensity_json,
        metavar="JSON",
        help="store in the model: normalise each frame's intensity (runtime/normalize.py) with the "
        "contract's parameters, or those given as a JSON object, e.g. '{\"center\": 70}'",
    )
    return ExportConfig(**vars(p.parse_args(argv)))


def intensity_json(text: str) -> str:
    """--intensity's value: JSON parameters of an intensity normalisation, as its metadata value."""
    try:
        given = json.loads(text)
        if not isinstance(given, dict):
            raise TypeError(f"a JSON {type(given).__name__}, not an object")
        return Intensity(**given).to_json()
    except (ValueError, TypeError, ConfigError) as exc:
        raise argparse.ArgumentTypeError(f"invalid parameters ({exc})") from None


def intensity_metadata(cfg: ExportConfig, blob: dict | None = None) -> str | None:
    """The ``intensity`` metadata value --intensity asks for, else the one checkpoint ``blob`` was
    trained on (``sonar-train --intensity`` records it; one trained before it recorded any took each
    frame's own statistics: version 1); None: neither."""
    if cfg.intensity is not None:
        return intensity_json(cfg.intensity)
    training = (blob or {}).get("training") or {}
    if not (training.get("config") or {}).get("intensity"):
        return None
    recorded = training.get("intensity")
    return Intensity.from_json(recorded).to_json() if recorded else Intensity(version=1, frames=1).to_json()


def run(cfg: ExportConfig) -> int:
    from .checkpoint import load_checkpoint
    from .onnx_export import build_net, check_export, export_onnx, metadata

    if Path(cfg.checkpoint).suffix == ".onnx":
        return with_rescorer(cfg) if cfg.rescorer else int8_only(cfg)
    if cfg.default_rescore is not None and cfg.default_rescore < 0:
        raise ExportError(f"--default-rescore must be >= 0, got {cfg.default_rescore}")
    model, _mcfg, windows, blob = load_checkpoint(cfg.checkpoint)
    out = Path(cfg.output) if cfg.output else Path(cfg.checkpoint).with_suffix(".onnx")
    net = build_net(model, windows, blob["normalization"])
    meta = metadata(blob, windows, given_defaults(cfg))
    norm = intensity_metadata(cfg, blob)
    if norm is not None:
        meta[INTENSITY_KEY] = norm
    if cfg.rescorer:  # written first: a model never names a rescorer file that is not there
        meta[RESCORER_KEY] = write_rescorer(cfg.rescorer, out, norm is not None)
    elif cfg.default_rescore:
        raise ExportError("--default-rescore needs --rescorer")
    export_onnx(net, windows, meta, out)
    print(f"wrote {out} ({out.stat().st_size / 1024:.1f} KiB, model id {blob['model_id']})")
    if cfg.check:
        checks = check_export(model, net, windows, blob["normalization"], out)
        for line in checks.lines():
            print(line)
        if checks.head_vs_fc > TOLERANCE or checks.ort_vs_torch > TOLERANCE:
            raise ExportError(f"exactness check failed (tolerance {TOLERANCE})")
    finish_int8(cfg, out)
    return 0


def given_defaults(cfg: ExportConfig, base: dict | None = None) -> dict:
    """The model's recommended settings: ``base`` (an exported model's own) with those given laid over,
    in one order whichever way they came."""
    given = {k: getattr(cfg, field) for k, field in DEFAULT_FIELDS.items()}
    merged = {**(base or {}), **{k: v for k, v in given.items() if v is not None}}
    return {k: merged[k] for k in DEFAULT_KEYS if k in merged}


def write_rescorer(checkpoint: str, out: Path, normalised: bool) -> str:
    """Export the rescorer beside the model ``out`` (NAME.rescore.onnx), checked; returns the model's
    metadata value that names it. ExportError where the rescorer learnt from crops normalised
    otherwise than the model's frames (``normalised``: the model names an intensity normalisation)."""
    from .rescore_network import export_rescorer, load_rescorer

    rnet, rblob = load_rescorer(checkpoint)
    learnt = (rblob.get("training") or {}).get("proposal_intensity")
    if learnt is not None and bool(learnt) != normalised:
        said = ("normalised", "raw") if learnt else ("raw", "normalised")
        raise ExportError(
            f"{checkpoint}: rescorer trained on {said[0]} crops, but this model's frames are {said[1]} "
            "(runtime/normalize.py; the proposal model it was trained on and this one differ)"
        )
    rpath = out.with_name(out.stem + ".rescore.onnx")
    err = export_rescorer(rblob, rnet, rpath)
    print(
        f"wrote {rpath} ({rpath.stat().st_size / 1024:.1f} KiB, rescorer {rblob['model_id']}); "
        f"onnxruntime vs torch: max abs diff {err:.3g}"
    )
    if err > TOLERANCE:
        raise ExportError(f"rescorer exactness check failed (tolerance {TOLERANCE})")
    return json.dumps({"file": rpath.name, "model_id": str(rblob["model_id"])})


def with_rescorer(cfg: ExportConfig) -> int:
    """An exported model given with --rescorer: written to -o with that rescorer and the defaults given."""
    import onnx

    from ..runtime.loader import read_metadata
    from .onnx_export import write_onnx

    src = fp32_model(cfg.checkpoint)
    if cfg.output is None or Path(cfg.output).resolve() == src.resolve():
        raise ExportError(f"{src}: give -o, another file, for the model with its rescorer")
    info = read_metadata(src)  # a proposal model of this project, or a one-line error
    try:
        proto = onnx.load(str(src))
    except (OSError, ValueError) as exc:  # read above, so hardly: a file changed in between
        raise ExportError(f"{src}: cannot read it ({exc})") from None
    out, meta = Path(cfg.output), dict(info.metadata)
    meta[DEFAULTS_KEY] = json.dumps(given_defaults(cfg, info.defaults))
    norm = intensity_metadata(cfg)
    if norm is not None:
        meta[INTENSITY_KEY] = norm
    meta[RESCORER_KEY] = write_rescorer(cfg.rescorer, out, INTENSITY_KEY in meta)
    write_onnx(proto, meta, out)
    print(f"wrote {out} ({out.stat().st_size / 1024:.1f} KiB, model id {info.model_id})")
    finish_int8(cfg, out)
    return 0


def fp32_model(path: str) -> Path:
    """An exported model given on the command line: refused if it is an int8 variant."""
    src = Path(path)
    if src.stem.endswith(".int8"):
        raise ExportError(f"{src}: an int8 variant; give its fp32 model")
    return src


def finish_int8(cfg: ExportConfig, out: Path) -> None:
    """Write ``out``'s int8 variant with --int8; without, remove one left from an earlier export (the
    engine would load it, with that export's network, rescorer and defaults)."""
    from ..runtime.loader import int8_variant

    if cfg.int8:
        write_int8(cfg, out)
    elif int8_variant(out).is_file():
        int8_variant(out).unlink()
        print(f"removed {int8_variant(out)} (an earlier export's; give --int8 for a new one)")


def int8_only(cfg: ExportConfig) -> int:
    """An exported model given: its int8 variant only (the export settings do not apply)."""
    from ..runtime.loader import read_metadata

    flags = {
        "-o": cfg.output,
        **{"--" + f.replace("_", "-"): getattr(cfg, f) for f in DEFAULT_FIELDS.values()},
    }
    given = [flag for flag, v in flags.items() if v is not None]
    if given:
        raise ExportError(f"{cfg.checkpoint}: {', '.join(given)} need --rescorer for an exported model")
    if not cfg.int8:
        raise ExportError(f"{cfg.checkpoint}: an exported model: give --int8, or --rescorer with -o")
    src = fp32_model(cfg.checkpoint)
    read_metadata(src)  # a proposal model of this project, or a one-line error
    write_int8(cfg, src)
    return 0


def write_int8(cfg: ExportConfig, out: Path) -> None:
    from ..runtime.loader import int8_variant
    from .quantize import calibration_frames, compare, network_inputs, quantize

    frames = network_inputs(
        out, calibration_frames(cfg.calibration, cfg.calibration_frames, cfg.calibration_list)
    )
    q = quantize(out, int8_variant(out), frames)
    r = compare(out, q, frames)
    print(f"wrote {q} ({q.stat().st_size / 1024:.1f} KiB)")
    print(
        f"int8 vs fp32 on {r['frames']} calibration frames: objectness mean abs err {r['mean_abs_err']:.4f}, "
        f"max {r['max_abs_err']:.4f}; one thread: fp32 {r['fp32_ms']:.1f} ms, int8 {r['int8_ms']:.1f} ms "
        f"per {frames[0].shape[1]}x{frames[0].shape[0]} frame"
    )


def main(argv=None) -> int:
    cfg = parse_args(argv)
    try:
        return run(cfg)
    except CheckpointError as exc:
        print(f"export-onnx: {exc}", file=sys.stderr)
        return 2
    except (ExportError, SonarRuntimeError, OSError) as exc:
        print(f"export-onnx: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
