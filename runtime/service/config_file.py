"""``sonar-proposald --config-file FILE.toml``: a vehicle's settings in one versioned file.

The keys are the flags' long names (``top-k = 50``, ``sonar = ["fls1", "fls2"]``, ``demo = true``),
each value checked exactly as the flag's; a flag given on the command line overrides the file's key
(a repeatable flag replaces the file's whole list). An unknown key, a value of the wrong kind, a file
that is missing or not TOML: :class:`ConfigError`, one line naming the file (and the key).

TOML comes from the standard library's ``tomllib`` (Python 3.11+), else from ``tomli``, the same parser
published for 3.10 (the ``tomli; python_version < "3.11"`` dependency): Ubuntu 22.04, the base of
NVIDIA's JetPack 6, ships Python 3.10.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

KINDS = ("flag", "list", "value")  # store_true flags, repeatable flags, flags with one value


class _Unset:
    def __repr__(self) -> str:
        return "<unset>"


UNSET = _Unset()
FLAG = re.compile(r"^argument [^:]*?--([\w-]+)[^:]*: ")  # argparse's "argument -m/--mode: " -> "key mode: "


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config file: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None


def file_arguments(values: Mapping[str, Any], kinds: Mapping[str, str], path: str | Path) -> list[str]:
    """The file's keys as command-line tokens (``--key=value``); ConfigError naming a bad key."""
    tokens: list[str] = []
    for key, value in values.items():
        kind = kinds.get(key.replace("-", "_"))
        if kind is None or "_" in key:
            raise ConfigError(f"{path}: unknown key {key!r} (keys are the flags' long names, e.g. 'top-k')")
        if kind == "flag":
            if not isinstance(value, bool):
                raise ConfigError(f"{path}: key {key!r} must be true or false, got {value!r}")
            tokens += [f"--{key}"] if value else []
            continue
        items = value if kind == "list" and isinstance(value, list) else [value]
        for item in items:
            if isinstance(item, bool) or not isinstance(item, str | int | float):
                want = "a string, a number or a list of them" if kind == "list" else "a string or a number"
                raise ConfigError(f"{path}: key {key!r} must be {want}, got {item!r}")
            tokens.append(f"--{key}={item}")
    return tokens


def parse_with_config_file(
    build_parser: Callable[[], argparse.ArgumentParser],
    argv: Sequence[str] | None,
    kinds: Mapping[str, str],
) -> argparse.Namespace:
    """``build_parser().parse_args(argv)``, then, with ``--config-file``, every key of the file whose flag
    the command line did not give. ``kinds``: argparse destination -> one of :data:`KINDS`; list
    destinations default to None, flags to False."""
    args = list(sys.argv[1:] if argv is None else argv)
    cli = build_parser().parse_args(args)
    path = getattr(cli, "config_file", None)
    if path is None:
        return cli
    tokens = file_arguments(read_toml(path), kinds, path)
    from_file = _strict(build_parser(), path).parse_args(tokens)
    probe = build_parser()  # which flags the command line gave: the others keep the UNSET default
    probe.set_defaults(**{d: UNSET for d, kind in kinds.items() if kind != "list"})
    given = probe.parse_args(args)
    keys = {t.split("=", 1)[0][2:].replace("-", "_") for t in tokens}
    for dest in keys:
        on_cli = (
            getattr(cli, dest) is not None if kinds[dest] == "list" else getattr(given, dest) is not UNSET
        )
        if not on_cli:
            setattr(cli, dest, getattr(from_file, dest))
    return cli


def _strict(parser: argparse.ArgumentParser, path: str | Path) -> argparse.ArgumentParser:
    """``parser`` whose errors (a value the flag refuses) are ConfigError naming the file."""

    def error(message: str) -> Any:
        raise ConfigError(f"{path}: " + FLAG.sub(r"key \1: ", message))

    parser.error = error  # type: ignore[method-assign]
    return parser
