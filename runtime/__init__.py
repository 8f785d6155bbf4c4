"""The vehicle's runtime: the proposal engine (numpy + onnxruntime), model loading, the frame sources,
``sonar-detect``, ``sonar-replay`` and the service (:mod:`.service`).

``from sonar_proposals.runtime import Engine`` (or any name of ``__all__``) imports that name's module
on first use, so importing the package, or one of its modules, loads no more than that module needs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# The package's API, name -> the module that defines it: listed here only (``__all__`` is its keys).
_API = {
    "Engine": ".engine",
    "ProposalConfig": ".stages",
    "Proposals": ".stages",
    "load_model": ".loader",
    "FrameSource": ".sources.frames",
    "SourceFrame": ".sources.frames",
    "PngFrames": ".sources.frames",
    "SyntheticFrames": ".sources.frames",
    "ArisFrames": ".sources.frames",
    "BagFrames": ".sources.frames",
}
__all__ = list(_API)

if TYPE_CHECKING:  # static checkers: the same names, with their types (each module's __all__ has them)
    from .engine import *  # noqa: F403 - Engine, ProposalConfig, Proposals
    from .loader import *  # noqa: F403 - load_model
    from .sources.frames import *  # noqa: F403 - the frame sources


def __getattr__(name: str) -> Any:
    """Import the module that defines ``name`` (one of :data:`__all__`) when it is first used."""
    if name in _API:
        return getattr(importlib.import_module(_API[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
