"""Load an exported objectness model: the ONNX file alone tells the runtime everything it needs."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from .contract import (
    DEFAULT_KEYS,
    DEFAULTS_KEY,
    FRAME_INPUT,
    FULL_SCALE_KEY,
    INPUT_KEY,
    METADATA_FORMAT,
    METADATA_VERSION,
    MODEL_FULL_SCALE,
    MODEL_STRIDE,
    objectness_names,
)
from .errors import ConfigError, ModelError
from .windows import WindowConfig

BUNDLED_MODEL = Path(__file__).with_name("models") / "fast.onnx"
ENV_MODEL = "SONAR_MODEL"


@dataclass(frozen=True)
class ModelInfo:
    path: Path
    model_id: str
    windows: WindowConfig
    input_name: str
    output_names: tuple[str, ...]
    metadata: dict
    rescorer: Path | None = None  # the rescoring stage's ONNX file (metadata ``rescorer``), if any
    full_scale: float = MODEL_FULL_SCALE  # input value of a full-scale pixel (``input`` metadata)

    @property
    def training(self) -> dict:
        return json.loads(self.metadata.get("training", "{}"))

    @property
    def defaults(self) -> dict:
        """Recommended proposal settings stored at export (``top_k``, ``nms_iou``, ``pre_nms``,
        ``rescore``, ``max_side``); may be empty."""
        try:
            d = json.loads(self.metadata.get(DEFAULTS_KEY, "{}"))
        except ValueError:
            return {}
        return {k: d[k] for k in DEFAULT_KEYS if k in d}


def default_model_path() -> Path:
    env = os.environ.get(ENV_MODEL)
    return resolve_model_path(env) if env else BUNDLED_MODEL


def bundled_models() -> dict[str, Path]:
    """The models shipped in the package, by name (``fast``: the default; ``tiny``: the larger one)."""
    return {p.stem: p for p in sorted(BUNDLED_MODEL.parent.glob("*.onnx")) if "." not in p.stem}


def resolve_model_path(path: str | os.PathLike | None) -> Path:
    """A file path, or the name of a bundled model (e.g. ``fast``), or None for the default."""
    if not path:
        return default_model_path()
    p = Path(path)
    if not p.exists() and p.suffix == "" and str(path) in bundled_models():
        return bundled_models()[str(path)]
    return p


def parse_metadata(path: Path, meta: dict) -> tuple[str, WindowConfig, tuple[str, ...]]:
    if meta.get("sonar_proposals.format") != METADATA_FORMAT:
        raise ModelError(f"{path}: not a sonar-proposals model (no {METADATA_FORMAT!r} metadata)")
    version = meta.get("sonar_proposals.version", "")
    if version != str(METADATA_VERSION):
        raise ModelError(f"{path}: model format version {version!r}, this runtime reads {METADATA_VERSION}")
    try:
        windows = WindowConfig.from_json(meta["window_config"])
        outputs = tuple(json.loads(meta["outputs"]))
        model_id = meta["model_id"]
        model_cfg = json.loads(meta.get("model_config", "{}"))
        input_size = int(model_cfg.get("input_size", windows.receptive))
    except (KeyError, ValueError, TypeError, ConfigError) as exc:
        raise ModelError(f"{path}: incomplete model metadata ({exc})") from None
    if outputs != tuple(objectness_names(len(windows.scales))):
        raise ModelError(
            f"{path}: outputs {list(outputs)} for {len(windows.scales)} pyramid levels, expected "
            f"{objectness_names(len(windows.scales))}"
        )
    try:
        windows.check_model(input_size, MODEL_STRIDE, str(path))
    except ConfigError as exc:
        raise ModelError(str(exc)) from None
    return model_id, windows, outputs


def parse_full_scale(path: Path, meta: dict) -> float:
    """The input's ``full_scale`` (``input`` metadata JSON): what a full-scale pixel is fed as;
    :data:`~.contract.MODEL_FULL_SCALE` when the model states none."""
    try:
        value = float(json.loads(meta.get(INPUT_KEY, "{}")).get(FULL_SCALE_KEY, MODEL_FULL_SCALE))
    except (ValueError, TypeError, AttributeError) as exc:
        raise ModelError(f"{path}: invalid input metadata ({exc})") from None
    if not (math.isfinite(value) and value > 0):
        raise ModelError(f"{path}: input full_scale must be finite and > 0, got {value}")
    return value


def parse_rescorer(path: Path, meta: dict) -> Path | None:
    """The optional ``rescorer`` metadata: ``{"file": NAME}``, a file in the model's own folder."""
    text = meta.get("rescorer")
    if not text:
        return None
    try:
        name = str(json.loads(text)["file"])
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelError(f"{path}: invalid rescorer metadata ({exc})") from None
    if not name or Path(name).name != name:
        raise ModelError(f"{path}: rescorer file {name!r} must be a plain file name beside the model")
    return path.parent / name


def first_line(exc: BaseException) -> str:
    """An exception as one short line (onnxruntime's messages run over several)."""
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:200]


def new_session(p: Path, threads: int, what: str = "model"):
    """An onnxruntime CPU session with ``threads`` intra-op threads, run sequentially; ModelError
    ("cannot load <what>") with one line if onnxruntime refuses the file."""
    import onnxruntime as ort

    if threads < 1:
        raise ConfigError(f"threads must be >= 1, got {threads}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises several private exception types
        raise ModelError(f"{p}: cannot load {what} ({first_line(exc)})") from None


def load_model(path: str | os.PathLike | None = None, threads: int = 1):
    """Return ``(onnxruntime.InferenceSession, ModelInfo)``; ModelError with one clear line otherwise."""
    p = resolve_model_path(path)
    if not p.is_file():
        raise ModelError(f"{p}: model file not found")
    sess = new_session(p, threads, "model")
    meta = dict(sess.get_modelmeta().custom_metadata_map)
    model_id, windows, outputs = parse_metadata(p, meta)
    inputs = sess.get_inputs()
    have = tuple(o.name for o in sess.get_outputs())
    if [i.name for i in inputs] != [FRAME_INPUT] or have != outputs:
        raise ModelError(
            f"{p}: graph inputs/outputs {[i.name for i in inputs]}/{list(have)} do not match metadata "
            f"({[FRAME_INPUT]}/{list(outputs)})"
        )
    info = ModelInfo(
        p,
        model_id,
        windows,
        inputs[0].name,
        outputs,
        meta,
        parse_rescorer(p, meta),
        parse_full_scale(p, meta),
    )
    return sess, info


def read_metadata(path: str | os.PathLike) -> ModelInfo:
    """Model info without keeping a session (reads the file through onnxruntime)."""
    return load_model(path)[1]
