"""Named window configurations, and reading one from a preset name, a JSON file or a checkpoint."""

from __future__ import annotations

from pathlib import Path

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
    """``spec``: a preset name, a ``.json`` file, or a ``.pt``/``.onnx`` model carrying a configuration."""
    spec = spec or DEFAULT
    if spec in PRESETS:
        return PRESETS[spec]()
    path = Path(spec)
    if not path.is_file():
        raise ValueError(
            f"unknown window configuration {spec!r}: not a preset ({', '.join(PRESETS)}) or a file"
        )
    if path.suffix == ".json":
        return WindowConfig.from_json(path.read_text())
    if path.suffix == ".onnx":
        from ..runtime.model import read_metadata

        return read_metadata(path).windows
    from .checkpoint import read_checkpoint

    return WindowConfig.from_json(read_checkpoint(path)["window_config"])
