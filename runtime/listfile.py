"""List files: one frame name a line (``splits/val.txt``, ``--list`` of sonar-detect and sonar-replay).

A line holds one name; surrounding blanks are dropped, empty lines and lines starting with ``#`` are
skipped, and a trailing ``.png`` is removed, so ``frame-1``, ``frame-1.png`` and ``  frame-1`` name the
same frame. The order of the file is kept, and so are repeated names.
"""

from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def read_stems(path: str | Path) -> list[str]:
    """The frame names (stems) listed in ``path``; ConfigError naming the file if it cannot be read."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise ConfigError(f"{p}: cannot read list file ({reason})") from None
    return parse_stems(text)


def parse_stems(text: str) -> list[str]:
    """:func:`read_stems` of a list file's text."""
    out = []
    for line in text.splitlines():
        name = line.strip()
        if not name or name.startswith("#"):
            continue
        out.append(name[: -len(".png")] if name.lower().endswith(".png") else name)
    return out
