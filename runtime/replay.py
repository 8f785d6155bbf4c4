"""``sonar-replay``: publish PNG files or synthetic frames as sonar Frames over Zenoh at a fixed rate.

    sonar-replay --images DIR [--list FILE] [--rate HZ] [--loop] [--sonar ID] [--prefix P] [zenoh flags]
    sonar-replay --synthetic N [--size WxH] ...

PNG files are taken sorted by name (or in the order of the stems in ``--list``) and decoded with
runtime/png.py, all before the first frame is sent (``--lazy``: each just before it is sent). A file
that cannot be decoded is reported by name and skipped. Synthetic frames carry the fan geometry of
runtime/synth.py; ``--geometry`` sets (or overrides) the geometry sent with every frame.
"""

from __future__ import annotations

import argparse
import functools
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..protocol import EncodeError, FanGeometry, ProtocolError, keys
from ..protocol.session import DEFAULT_CONNECT_RETRY, add_zenoh_arguments, config_from_args
from . import argtypes
from .errors import ImageError, SonarRuntimeError, SourceError
from .listfile import read_stems
from .png import read_png
from .synth import SynthConfig, synth_frame

Source = Callable[[], np.ndarray | None]  # returns the image, or None if it cannot be read


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sonar-replay", description="Publish sonar frames over Zenoh.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", metavar="DIR", type=Path, help="folder of PNG frames (sorted by name)")
    src.add_argument(
        "--synthetic", metavar="N", type=argtypes.positive_int, help="publish N synthetic frames"
    )
    p.add_argument("--list", metavar="FILE", type=Path, help="with --images: only these stems, in this order")
    p.add_argument("--lazy", action="store_true", help="decode each PNG just before sending it")
    p.add_argument(
        "--size", type=argtypes.frame_size, default=(320, 480), metavar="WxH", help="synthetic frame size"
    )
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed (frame i uses seed + i)")
    p.add_argument(
        "--rate", type=argtypes.rate, default=5.0, metavar="HZ", help="frames per second (0: flood)"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end (until interrupted)")
    p.add_argument(
        "--sonar", type=argtypes.sonar_id, default="replay", metavar="ID", help="sonar id (default replay)"
    )
    p.add_argument(
        "--prefix", type=argtypes.prefix, default=keys.DEFAULT_PREFIX, help="key prefix (default sonar)"
    )
    p.add_argument(
        "--geometry", type=argtypes.geometry, metavar="AX,AY,MPP[,ORIENT]", help="fan geometry to send"
    )
    p.add_argument("--start-seq", type=argtypes.seq, default=0, metavar="SEQ", help="seq of the first frame")
    p.add_argument(
        "--wait-subscriber",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="wait up to this long for a subscriber to the frame key before sending (default 3; 0: no wait)",
    )
    p.add_argument(
        "--max-frames", type=argtypes.positive_int, metavar="N", help="stop after sending N frames"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print only the final line")
    add_zenoh_arguments(p)
    return p


def synth_config(width: int, height: int) -> SynthConfig:
    """The default synthetic fan scaled to another frame size."""
    s = height / 480.0
    return SynthConfig(
        width=width,
        height=height,
        apex_below=120.0 * s,
        near_margin=15.0 * s,
        far_margin=25.0 * s,
        min_size=max(4.0, 12.0 * s),
        max_size=max(8.0, min(160.0 * s, 0.5 * width, 0.5 * height)),
        metres_per_pixel=0.012 / s,
    )


def synthetic_sources(
    n: int, size: tuple[int, int], seed: int
) -> tuple[list[tuple[str, Source]], FanGeometry]:
    """N synthetic frames (made in advance when they fit in 64 MiB, else each when it is sent)."""
    cfg = synth_config(*size)
    first = synth_frame(seed, cfg)
    geom = FanGeometry(first.apex_x, first.apex_y, first.metres_per_pixel)
    names = [f"synthetic-{seed + i}" for i in range(n)]
    if n * first.image.nbytes <= 64 << 20:
        images = [first.image] + [synth_frame(seed + i, cfg).image for i in range(1, n)]
        return [(name, _const(img)) for name, img in zip(names, images)], geom
    return [(name, _synthetic(seed + i, cfg)) for i, name in enumerate(names)], geom


def _const(image: np.ndarray) -> Source:
    return lambda: image


def _synthetic(seed: int, cfg: SynthConfig) -> Source:
    return lambda: synth_frame(seed, cfg).image


def png_sources(
    folder: Path, list_file: Path | None, lazy: bool, say: Callable[[str], None]
) -> list[tuple[str, Source]]:
    """The PNG files of ``folder`` (or those ``list_file`` names, in its order) as named sources.

    SourceError if the folder is not one, ConfigError (from ``read_stems``) if the list is unreadable.
    """
    if not folder.is_dir():
        raise SourceError(f"{folder}: not a folder")
    files = {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() == ".png" and p.is_file()}
    if list_file is not None:
        stems = read_stems(list_file)
        for s in stems:
            if s not in files:
                say(f"skipping {s}: no {s}.png in {folder}")
        paths = [files[s] for s in stems if s in files]
    else:
        paths = list(files.values())

    def read(path: Path) -> np.ndarray | None:
        try:
            return read_png(path)
        except ImageError as exc:
            say(f"skipping {path.name}: {exc}")
            return None

    if lazy:
        return [(p.name, functools.partial(read, p)) for p in paths]
    out: list[tuple[str, Source]] = []
    for p in paths:
        img = read(p)
        if img is not None:
            out.append((p.name, _const(img)))
    return out


def _frames(
    sources: list[tuple[str, Source]], loop: bool, stop: threading.Event
) -> Iterator[tuple[str, np.ndarray]]:
    bad: set[str] = set()
    while not stop.is_set():
        sent = 0
        for name, src in sources:
            if stop.is_set() or name in bad:
                continue
            img = src()
            if img is None:
                bad.add(name)
                continue
            sent += 1
            yield name, img
        if not loop or sent == 0:
            return


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.list is not None and args.images is None:
        build_parser().error("--list needs --images")
    say = (lambda _m: None) if args.quiet else (lambda m: print(m, flush=True))
    geometry = args.geometry
    try:
        if args.synthetic is not None:
            sources, synth_geom = synthetic_sources(args.synthetic, args.size, args.seed)
            geometry = geometry or synth_geom
        else:
            sources = png_sources(args.images, args.list, args.lazy, _warn)
    except SonarRuntimeError as exc:
        print(f"sonar-replay: error: {exc}", file=sys.stderr)
        return 1
    if not sources:
        print("sonar-replay: error: no frames to publish", file=sys.stderr)
        return 1

    import zenoh

    try:
        conf = config_from_args(args, DEFAULT_CONNECT_RETRY)
    except (ProtocolError, zenoh.ZError, OSError) as exc:
        print(f"sonar-replay: error: bad Zenoh configuration: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"sonar-replay: error: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    try:
        n = publish(session, args, sources, geometry, stop, say)
    finally:
        session.close()
    return 0 if n else 1


def _warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def publish(
    session: Any,
    args: argparse.Namespace,
    sources: list[tuple[str, Source]],
    geometry: FanGeometry | None,
    stop: threading.Event,
    say: Callable[[str], None],
) -> int:
    """Send the frames through the protocol's FramePublisher at ``--rate``; returns how many were sent."""
    from ..protocol.client import FramePublisher

    with FramePublisher(session, args.sonar, args.prefix) as pub:
        if not pub.wait_for_subscriber(args.wait_subscriber, stop) and args.wait_subscriber > 0:
            _warn(f"no subscriber on {pub.key} after {args.wait_subscriber:g} s; publishing anyway")
        n, seq, t0 = 0, args.start_seq, time.monotonic()
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        t_next, last_print = t0, t0
        for name, image in _frames(sources, args.loop, stop):
            if period:
                stop.wait(max(0.0, t_next - time.monotonic()))
                t_next = max(t_next + period, time.monotonic() - period)  # no catch-up burst
            if stop.is_set():
                break
            try:
                pub.publish(image, seq=seq, geometry=geometry)
            except EncodeError as exc:
                _warn(f"skipping {name}: {exc}")
                continue
            n, seq = n + 1, seq + 1
            now = time.monotonic()
            if now - last_print >= 1.0:
                say(f"published {n} frames on {pub.key} ({n / (now - t0):.1f} Hz), last {name} seq={seq - 1}")
                last_print = now
            if args.max_frames is not None and n >= args.max_frames:
                break
        dt = time.monotonic() - t0
        time.sleep(0.1)  # let the last frames leave before the session closes
        rate = n / dt if dt > 0 else 0.0
        print(f"published {n} frames on {pub.key} in {dt:.2f} s ({rate:.1f} Hz)", flush=True)
    return n


if __name__ == "__main__":
    sys.exit(main())
