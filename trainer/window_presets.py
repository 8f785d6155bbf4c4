"""Named window configurations, and reading one from a preset name, a JSON file or a model.

A ``.pt`` checkpoint is read with export/checkpoint.py (torch), a ``.onnx`` model with
runtime/loader.py's ``read_metadata``: both give the window configuration the model was trained with.
"""

from __future__ import annotations

from pathlib import Path

from ..export.checkpoint import read_checkpoint
from ..export.errors import CheckpointError
from ..runtime.errors import ConfigError, first_line
from ..runtime.loader import read_metadata
from ..runtime.windows import WindowConfig

ASPECTS7 = (0.25, 1 / 3, 0.5, 1.0, 2.0, 3.0, 4.0)

PRESETS = {
    # The paper's single 96x96 window at stride 4 on the frame itself.
    "paper": lambda: WindowConfig(scales=(1.0,), padding=0, shapes=((96.0, 96.0),)),
    # 21 shapes: sizes 24/34/48 x aspects 1/4..4 on a 3-level pyramid, 24 px padding per level.
    "grid21": lambda: WindowConfig.grid(sizes=(24, 34, 48), aspects=ASPECTS7, padding=24),
}
DEFAULT = "grid21"


def resolve_windows(spec: str | None) -> WindowConfig:
    """``spec``: a preset name, a ``.json`` file, an ``.onnx`` model or a checkpoint (any other file, e.g. ``.pt``) carrying a configuration.

    ConfigError for an unknown name or a bad JSON file, ModelError for a bad ``.onnx``, CheckpointError
    for a bad ``.pt``; each names the file.
    """
    spec = spec or DEFAULT
    if spec in PRESETS:
        return PRESETS[spec]()
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(
            f"unknown window configuration {spec!r}: not a preset ({', '.join(PRESETS)}) or a file"
        )
    if path.suffix == ".onnx":
        return read_metadata(path).windows
    if path.suffix == ".json":
        try:
            return WindowConfig.from_json(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError, ConfigError) as exc:
            raise ConfigError(f"{path}: not a window configuration ({first_line(exc)})") from None
    text = read_checkpoint(path)["window_config"]  # any other file: a checkpoint (.pt)
    try:
        return WindowConfig.from_json(text)
    except (ValueError, ConfigError) as exc:
        raise CheckpointError(f"{path}: bad window_config ({first_line(exc)})") from None
