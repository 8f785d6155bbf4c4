"""Load an exported objectness model: the ONNX file alone tells the runtime everything it needs.

Precision (``load_model(..., precision=)``, ``Engine(..., precision=)``): ``fp32`` loads the file as
given; ``int8`` its variant ``NAME.int8.onnx`` beside it (export-onnx --int8), ModelError if there is
none; ``auto`` (the default) also considers the int8 variant where it exists and the CPU has integer
dot-product instructions (runtime/cpu.py: avx512_vnni, avx_vnni, asimddp); a variant that onnxruntime
cannot load is then passed over (the log line says why), not fatal. The bundled ``tiny`` has an int8
variant (faster on such CPUs); ``fast`` has none (its 1-16-channel layers run slower in int8,
benchmarks/research/int8_width.py).

Layout (``layout=``): ``blocked`` lets onnxruntime rewrite convolutions into its channel-blocked NCHWc
kernels (graph optimisation level "all"), ``plain`` keeps NCHW (level "extended"). Blocked kernels pad
channels to the SIMD width (16 floats on AVX-512), which pays for wide layers and costs for narrow
ones: the bundled ``fast`` (12-24 channels) runs faster blocked, narrower models plain. ``auto`` (the
default) considers both.

When more than one (precision, layout) pair is left, a trial at load (best of :data:`TRIAL_RUNS` runs
of each on a zero frame of :data:`TRIAL_SIDE` pixels) picks the fastest. ``ModelInfo.precision``,
``ModelInfo.layout`` and one INFO log line say which ran and why.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .contract import (
    DEFAULT_KEYS,
    DEFAULTS_KEY,
    FRAME_INPUT,
    FULL_SCALE_KEY,
    INPUT_KEY,
    INTENSITY_KEY,
    METADATA_FORMAT,
    METADATA_VERSION,
    MODEL_FULL_SCALE,
    MODEL_STRIDE,
    RESCORER_KEY,
    objectness_names,
)
from .cpu import has_int8_dot
from .errors import ConfigError, ModelError, first_line
from .normalize import Intensity
from .windows import WindowConfig

__all__ = [
    "BUNDLED_MODEL",
    "ENV_MODEL",
    "LAYOUTS",
    "PRECISIONS",
    "ModelInfo",
    "bundled_models",
    "default_model_path",
    "int8_variant",
    "load_model",
    "new_session",
    "read_metadata",
    "resolve_model_path",
]

log = logging.getLogger(__name__)
PRECISIONS = ("auto", "fp32", "int8")
LAYOUTS = ("auto", "blocked", "plain")
TRIAL_RUNS = 3
TRIAL_SIDE = 256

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
    precision: str = "fp32"  # the variant loaded: "fp32" (the file as given) or "int8" (NAME.int8.onnx)
    layout: str = "blocked"  # onnxruntime's kernels: "blocked" (NCHWc) or "plain" (NCHW)
    intensity: Intensity | None = None  # the input's intensity normalisation (``intensity`` metadata), if any

    @property
    def training(self) -> dict:
        return json.loads(self.metadata.get("training", "{}"))

    @property
    def defaults(self) -> dict:
        """Recommended proposal settings stored at export (runtime/contract.py ``DEFAULT_KEYS``); may
        be empty. ModelError (one line, naming the file) for a value of the wrong kind."""
        try:
            d = json.loads(self.metadata.get(DEFAULTS_KEY, "{}"))
        except ValueError:
            return {}
        out = {k: d[k] for k in DEFAULT_KEYS if k in d} if isinstance(d, dict) else {}
        for k, v in out.items():
            ok = (
                isinstance(v, bool)
                if k == "fan_only"
                else not isinstance(v, bool)
                and (isinstance(v, (int, float)) if k == "nms_iou" else isinstance(v, int) or v is None)
            )
            if not ok:
                raise ModelError(f"{self.path}: defaults metadata {k}={v!r} is not a valid setting")
        return out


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


def parse_intensity(path: Path, meta: dict, full_scale: float) -> Intensity | None:
    """The optional ``intensity`` metadata (runtime/normalize.py); None when the model has none. Its
    ``top`` (version 3: where a pixel counts as saturated) must be the input's ``full_scale``
    (:func:`parse_full_scale`)."""
    text = meta.get(INTENSITY_KEY)
    if text is None:
        return None
    try:
        norm = Intensity.from_json(text)
    except ConfigError as exc:
        raise ModelError(f"{path}: {exc}") from None
    if norm.version >= 3 and norm.top != full_scale:
        raise ModelError(f"{path}: intensity top {norm.top} is not the input's full scale {full_scale}")
    return norm


def parse_rescorer(path: Path, meta: dict) -> Path | None:
    """The optional ``rescorer`` metadata: ``{"file": NAME}``, a file in the model's own folder."""
    text = meta.get(RESCORER_KEY)
    if not text:
        return None
    try:
        name = str(json.loads(text)["file"])
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelError(f"{path}: invalid rescorer metadata ({exc})") from None
    if not name or Path(name).name != name:
        raise ModelError(f"{path}: rescorer file {name!r} must be a plain file name beside the model")
    return path.parent / name


def new_session(p: Path, threads: int, what: str = "model", layout: str = "blocked"):
    """An onnxruntime CPU session with ``threads`` intra-op threads, run sequentially, ``layout``
    ``blocked`` or ``plain`` (module docstring); ModelError ("cannot load <what>") with one line if
    onnxruntime refuses the file."""
    import onnxruntime as ort

    if threads < 1:
        raise ConfigError(f"threads must be >= 1, got {threads}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3
    if layout == "plain":
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    try:
        return ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises several private exception types
        raise ModelError(f"{p}: cannot load {what} ({first_line(exc)})") from None


def int8_variant(path: Path) -> Path:
    """The int8 variant of a model file: ``NAME.int8.onnx`` beside it."""
    return path.with_name(path.stem + ".int8.onnx")


def _trial_ms(sess, side: int = TRIAL_SIDE, runs: int = TRIAL_RUNS) -> float:
    import numpy as np

    x = np.zeros((1, 1, side, side), np.float32)
    name = sess.get_inputs()[0].name
    best = float("inf")
    for _ in range(runs + 1):  # the first run warms up
        t = time.perf_counter()
        sess.run(None, {name: x})
        best = min(best, time.perf_counter() - t)
    return best * 1000


_WARNED_INT8: set[Path] = set()  # int8 files forced on a CPU without integer dot products, warned of


def choose_precision(p: Path, threads: int, precision: str, layout: str = "auto"):
    """(file, session, precision, layout, reason) for ``precision`` in :data:`PRECISIONS` and ``layout``
    in :data:`LAYOUTS` (module docstring)."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if layout not in LAYOUTS:
        raise ConfigError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    q = int8_variant(p)
    files, why = [(p, "fp32")], "asked for"
    if precision == "int8":
        if not q.is_file():
            raise ModelError(f"{q}: int8 variant not found")
        if not has_int8_dot() and q not in _WARNED_INT8:  # once per file, however many engines load it
            _WARNED_INT8.add(q)  # AVX2 alone: its 8-bit kernels' 16-bit sums can saturate
            log.warning(
                "%s: int8 asked for on a CPU without integer dot-product instructions, where onnxruntime's "
                "8-bit kernels can saturate (docs/RESULTS.md, section 9); --precision auto runs fp32 here",
                q,
            )
        files = [(q, "int8")]
    elif precision == "auto":
        if not q.is_file():
            why = f"no {q.name}"
        elif not has_int8_dot():
            why = "CPU without integer dot-product instructions"
        else:
            files.append((q, "int8"))
            why = "CPU with integer dot products"
    layouts = ["blocked", "plain"] if layout == "auto" else [layout]
    pairs, sessions = [], []
    for f, prec in files:
        try:
            made = [
                new_session(f, threads, "int8 model" if prec == "int8" else "model", lay) for lay in layouts
            ]
        except ModelError as exc:
            if precision != "auto" or prec == "fp32":
                raise
            why = f"{q.name} does not load: {exc}"  # a broken variant is passed over, not fatal
            continue
        pairs += [(f, prec, lay) for lay in layouts]
        sessions += made
    if len(pairs) == 1:
        (f, prec, lay), s = pairs[0], sessions[0]
        return f, s, prec, lay, f"{prec} {why}, {lay} asked for"
    times = []
    for s in sessions:
        try:
            times.append(_trial_ms(s))
        except Exception:  # onnxruntime raises several private exception types
            times.append(math.inf)  # a variant that does not run is not chosen (the first if none runs)
    best = min(range(len(pairs)), key=lambda i: times[i])
    f, prec, lay = pairs[best]
    trial = ", ".join(f"{pp} {ll} {tt:.1f} ms" for (_, pp, ll), tt in zip(pairs, times))
    return f, sessions[best], prec, lay, f"trial {trial}; {why}"


def load_model(
    path: str | os.PathLike | None = None, threads: int = 1, precision: str = "auto", layout: str = "auto"
):
    """Return ``(onnxruntime.InferenceSession, ModelInfo)``; ModelError with one clear line otherwise.
    ``precision``: ``auto``, ``fp32`` or ``int8``; ``layout``: ``auto``, ``blocked`` or ``plain``
    (module docstring)."""
    p = resolve_model_path(path)
    if not p.is_file():
        raise ModelError(f"{p}: model file not found")
    p, sess, prec, lay, why = choose_precision(p, threads, precision, layout)
    meta = dict(sess.get_modelmeta().custom_metadata_map)
    model_id, windows, outputs = parse_metadata(p, meta)
    inputs = sess.get_inputs()
    have = tuple(o.name for o in sess.get_outputs())
    if [i.name for i in inputs] != [FRAME_INPUT] or have != outputs:
        raise ModelError(
            f"{p}: graph inputs/outputs {[i.name for i in inputs]}/{list(have)} do not match metadata "
            f"({[FRAME_INPUT]}/{list(outputs)})"
        )
    full_scale = parse_full_scale(p, meta)
    info = ModelInfo(
        p,
        model_id,
        windows,
        inputs[0].name,
        outputs,
        meta,
        parse_rescorer(p, meta),
        full_scale,
        prec,
        lay,
        parse_intensity(p, meta, full_scale),
    )
    log.info("model %s: %s %s %s (%s)", model_id, prec, lay, p, why)
    return sess, info


def read_metadata(path: str | os.PathLike) -> ModelInfo:
    """Model info without keeping a session (reads the file through onnxruntime)."""
    return load_model(path, precision="fp32", layout="blocked")[1]
