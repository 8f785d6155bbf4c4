"""Zenoh session set-up of sonar-proposals: configuration from flags, reconnection back-off, the flags.

The session flags mirror Zenoh's own examples (``-m``, ``-e``, ``-l``, ``-c``, ``--cfg``,
``--no-multicast-scouting``), plus ``--zenoh ENDPOINT``, shorthand for ``--connect ENDPOINT``.
This is the one place a ``zenoh.Config`` is built: the client library, the service, sonar-replay
and the benchmarks all call :func:`make_config` (or :func:`config_from_args`).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Iterable, Mapping
from typing import Any

import zenoh

from .errors import ProtocolError, ZenohConfigError
from .messages import MAX_LINK_BYTES

__all__ = [
    "DEFAULT_CONNECT_RETRY",
    "add_zenoh_arguments",
    "config_from_args",
    "make_config",
    "open_session",
    "session_from_args",
]

MODES = ("peer", "client", "router")
DEFAULT_CONNECT_RETRY: Mapping[str, int] = {
    "period_init_ms": 250,
    "period_max_ms": 1000,
    "period_increase_factor": 2,
}
"""The long-running programs' reconnection back-off (``connect/retry``): try again after 250 ms,
doubling up to 1 s (Zenoh's own default tops out at 4 s). Used unless ``--config``/``--cfg`` set one."""

RX_MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"
RX_MAX_MESSAGE_SIZE = MAX_LINK_BYTES
"""Zenoh's receive limit (``transport/link/rx/max_message_size``) set by :func:`make_config`: the
protocol's largest message plus 64 KiB for Zenoh's own framing (key expression, attachment). Zenoh
drops a larger message before reassembling it (its default, 1 GiB, would reassemble and copy it
first). Set unless the file or a ``cfg`` entry changed the key from Zenoh's default."""
_ZENOH_RX_DEFAULT = zenoh.Config().get_json(RX_MAX_MESSAGE_KEY)


def _as_list(value: str | Iterable[str] | None) -> list[str]:
    if value is None:
        return []
    return [value] if isinstance(value, str) else list(value)


def make_config(
    mode: str | None = None,
    connect: str | Iterable[str] = (),
    listen: str | Iterable[str] = (),
    config_file: str | None = None,
    cfg: str | Iterable[str] = (),
    no_multicast_scouting: bool = False,
    connect_retry: Mapping[str, Any] | None = None,
    rx_max_message_size: int | None = RX_MAX_MESSAGE_SIZE,
) -> zenoh.Config:
    """Build a ``zenoh.Config`` the way Zenoh's examples do from their command-line flags.

    The file (if any) is loaded first; then ``mode``, ``connect/endpoints``, ``listen/endpoints``
    and ``scouting/multicast/enabled`` are set; each ``cfg`` entry ``"KEY:VALUE"`` (VALUE is JSON5,
    e.g. ``transport/unicast/max_links:2``) is inserted last, so it wins. ``connect_retry`` (e.g.
    :data:`DEFAULT_CONNECT_RETRY`) becomes ``connect/retry`` unless the file or a ``cfg`` set it;
    ``rx_max_message_size`` (:data:`RX_MAX_MESSAGE_SIZE`; None: leave Zenoh's) becomes
    ``transport/link/rx/max_message_size`` unless the file or a ``cfg`` changed it from Zenoh's default.
    Raises :class:`ZenohConfigError` for a bad mode or ``cfg`` entry, ``zenoh.ZError`` for what
    Zenoh refuses (an unreadable file, a bad JSON5 value).
    """
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if mode is not None:
        if mode not in MODES:
            raise ZenohConfigError(f"zenoh mode must be one of {MODES}, got {mode!r}")
        conf.insert_json5("mode", json.dumps(mode))
    if connect := _as_list(connect):
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen := _as_list(listen):
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(False))
    for item in _as_list(cfg):
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ZenohConfigError(f"--cfg expects KEY:VALUE (VALUE in JSON5), got {item!r}")
        conf.insert_json5(key, value)
    if connect_retry is not None and conf.get_json("connect/retry") in ("null", ""):
        conf.insert_json5("connect/retry", json.dumps(dict(connect_retry)))
    if rx_max_message_size is not None and conf.get_json(RX_MAX_MESSAGE_KEY) == _ZENOH_RX_DEFAULT:
        conf.insert_json5(RX_MAX_MESSAGE_KEY, json.dumps(int(rx_max_message_size)))
    return conf


def open_session(
    mode: str | None = None,
    connect: str | Iterable[str] = (),
    listen: str | Iterable[str] = (),
    config_file: str | None = None,
    cfg: str | Iterable[str] = (),
    no_multicast_scouting: bool = False,
    connect_retry: Mapping[str, Any] | None = None,
) -> zenoh.Session:
    """Open a Zenoh session configured as :func:`make_config` describes. Close it with ``.close()``."""
    return zenoh.open(
        make_config(mode, connect, listen, config_file, cfg, no_multicast_scouting, connect_retry)
    )


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add the Zenoh session flags to ``parser`` (in an argument group, which is returned)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("-m", "--mode", choices=MODES, help="the Zenoh session mode (default: peer)")
    g.add_argument(
        "-e", "--connect", metavar="ENDPOINT", action="append", help="endpoint to connect to (repeatable)"
    )
    g.add_argument("--zenoh", dest="connect", metavar="ENDPOINT", action="append", help="same as --connect")
    g.add_argument(
        "-l", "--listen", metavar="ENDPOINT", action="append", help="endpoint to listen on (repeatable)"
    )
    g.add_argument("-c", "--config", metavar="FILE", help="a Zenoh configuration file (JSON5)")
    g.add_argument("--cfg", metavar="KEY:VALUE", action="append", help="set a config KEY to a JSON5 VALUE")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    return g


def config_from_args(args: Any, connect_retry: Mapping[str, Any] | None = None) -> zenoh.Config:
    """``zenoh.Config`` from anything with the attributes :func:`add_zenoh_arguments` defines (a parsed
    namespace, the service's config; a missing attribute means the default)."""
    return make_config(
        getattr(args, "mode", None),
        getattr(args, "connect", None) or (),
        getattr(args, "listen", None) or (),
        getattr(args, "config", None),
        getattr(args, "cfg", None) or (),
        bool(getattr(args, "no_multicast_scouting", False)),
        connect_retry,
    )


def cli_config(args: Any, prog: str, connect_retry: Mapping[str, Any] | None = None) -> zenoh.Config | None:
    """:func:`config_from_args` for command ``prog``: None, after one line on stderr naming what was
    wrong, when the configuration is bad (the command then exits 2)."""
    try:
        return config_from_args(args, connect_retry)
    except (ProtocolError, zenoh.ZError, OSError) as exc:
        print(f"{prog}: error: bad Zenoh configuration: {exc}", file=sys.stderr)
        return None


def stop_on_signals() -> threading.Event:
    """An event that SIGTERM and SIGINT set (a command's main thread waits on it)."""
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    return stop


def session_from_args(args: Any, connect_retry: Mapping[str, Any] | None = None) -> zenoh.Session:
    """Open a Zenoh session from a namespace parsed with :func:`add_zenoh_arguments`."""
    return zenoh.open(config_from_args(args, connect_retry))
