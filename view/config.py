"""``sonar-view``'s settings: a frozen, validated ViewConfig that maps 1:1 to the command line.

Every default lives here. ``parse_config`` turns argv into a ViewConfig (argparse exits 2 on a bad
flag); ``ViewConfig.check`` raises :class:`~.errors.ViewConfigError` for values argparse cannot see.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, fields
from pathlib import Path

from ..protocol import keys
from ..protocol.session import add_zenoh_arguments
from ..runtime import argtypes
from .errors import ViewConfigError

DEFAULT_HTTP_PORT = 8080
DEFAULT_SHOW = 10  # boxes drawn on the page, best first
DEFAULT_MAX_RATE = 15.0  # frames per second sent to each page at most
DEFAULT_PAGE_MAX_SIDE = 1024  # frames with a longer side are downscaled for the page (not in the recording)
DEFAULT_CHUNK_KB = 1024  # MCAP chunk: what a crash can lose at most
PAIR_FRAMES = 16  # frames kept per sonar waiting for their ProposalSet
MAX_SONARS = 64  # sonars the viewer keeps state for (oldest forgotten)


@dataclass(frozen=True)
class ViewConfig:
    """The flags of ``sonar-view`` (see ``sonar-view --help``)."""

    sonar: str = "*"  # one sonar id, or "*": all
    prefix: str = keys.DEFAULT_PREFIX
    http: int | None = DEFAULT_HTTP_PORT  # None: no page; 0: any free port (printed)
    http_host: str = "127.0.0.1"
    show: int = DEFAULT_SHOW
    max_rate: float = DEFAULT_MAX_RATE
    page_max_side: int = DEFAULT_PAGE_MAX_SIDE
    foxglove: int | None = None  # None: no Foxglove server; 0: any free port (printed)
    foxglove_host: str = "127.0.0.1"
    record: str | None = None  # MCAP file; rotated files get -1, -2, ... before the suffix
    record_max_mb: float | None = None  # None: one file
    record_chunk_kb: int = DEFAULT_CHUNK_KB
    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: str | None = None
    cfg: tuple[str, ...] = ()
    no_multicast_scouting: bool = False

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        if self.sonar != "*":
            try:
                keys.validate_id(self.sonar, "sonar id")
            except ValueError as exc:
                raise ViewConfigError(f"--sonar: {exc}") from None
        for name in ("http", "foxglove"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise ViewConfigError(f"--{name}: port must be in 0..65535, got {port}")
        if self.http is not None and self.foxglove is not None and self.http == self.foxglove != 0:
            raise ViewConfigError(f"--http and --foxglove cannot share port {self.http}")
        if self.show < 0:
            raise ViewConfigError(f"--show must be >= 0, got {self.show}")
        if not (math.isfinite(self.max_rate) and self.max_rate > 0):
            raise ViewConfigError(f"--max-rate must be > 0, got {self.max_rate}")
        if self.page_max_side < 16:
            raise ViewConfigError(f"--page-max-side must be >= 16, got {self.page_max_side}")
        if self.record_max_mb is not None and not (
            math.isfinite(self.record_max_mb) and self.record_max_mb >= 1
        ):
            raise ViewConfigError(f"--record-max-mb must be >= 1, got {self.record_max_mb}")
        if not 16 <= self.record_chunk_kb <= 65536:
            raise ViewConfigError(f"--record-chunk-kb must be in 16..65536, got {self.record_chunk_kb}")
        if self.record is not None:
            p = Path(self.record)
            if p.suffix.lower() != ".mcap":
                raise ViewConfigError(f"--record: {p}: the file name must end in .mcap")
            if not p.parent.is_dir():
                raise ViewConfigError(f"--record: {p.parent}: no such folder")
        if self.http is None and self.foxglove is None and self.record is None:
            raise ViewConfigError("nothing to do: --no-http without --foxglove or --record")


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port in 0..65535 (0: any free one), got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sonar-view",
        description="See the proposals: a browser page, a Foxglove server and MCAP recording.",
    )
    d = ViewConfig.__dataclass_fields__
    p.add_argument("--sonar", type=argtypes.sonar_id, metavar="ID", help="one sonar (default all)")
    p.add_argument("--prefix", type=argtypes.prefix, default=keys.DEFAULT_PREFIX, help="key prefix (sonar)")
    g = p.add_argument_group("page")
    g.add_argument(
        "--http", type=_port, default=DEFAULT_HTTP_PORT, metavar="PORT", help="the page's port (0: any free)"
    )
    g.add_argument("--no-http", action="store_true", help="no page")
    g.add_argument("--http-host", default=d["http_host"].default, metavar="ADDR", help="default 127.0.0.1")
    g.add_argument("--show", type=int, default=DEFAULT_SHOW, metavar="N", help="boxes drawn (default 10)")
    g.add_argument(
        "--max-rate",
        type=argtypes.positive_float,
        default=DEFAULT_MAX_RATE,
        metavar="HZ",
        help=f"frames sent to a page per second at most (default {DEFAULT_MAX_RATE:g})",
    )
    g.add_argument(
        "--page-max-side",
        type=int,
        default=DEFAULT_PAGE_MAX_SIDE,
        metavar="PX",
        help=f"larger frames are downscaled for the page (default {DEFAULT_PAGE_MAX_SIDE})",
    )
    f = p.add_argument_group("foxglove and recording")
    f.add_argument("--foxglove", type=_port, metavar="PORT", help="a Foxglove WebSocket server (0: any port)")
    f.add_argument("--foxglove-host", default=d["foxglove_host"].default, metavar="ADDR")
    f.add_argument("--record", metavar="FILE.mcap", help="record frames, proposals and status to MCAP")
    f.add_argument(
        "--record-max-mb", type=argtypes.positive_float, metavar="MB", help="start a new file past this size"
    )
    f.add_argument(
        "--record-chunk-kb",
        type=int,
        default=DEFAULT_CHUNK_KB,
        metavar="KB",
        help=f"MCAP chunk size, what a crash can lose at most (default {DEFAULT_CHUNK_KB})",
    )
    add_zenoh_arguments(p)
    return p


def parse_config(argv: list[str] | None = None) -> ViewConfig:
    """ViewConfig from the command line (argparse exits 2 on a bad flag; ViewConfigError on bad values)."""
    a = build_parser().parse_args(argv)
    values = {f.name: getattr(a, f.name, None) for f in fields(ViewConfig)}
    values["sonar"] = a.sonar or "*"
    values["http"] = None if a.no_http else a.http
    for name in ("connect", "listen", "cfg"):
        values[name] = tuple(values[name] or ())
    values["no_multicast_scouting"] = bool(a.no_multicast_scouting)
    return ViewConfig(**values)
