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
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..protocol import EncodeError, FanGeometry, Frame, encode_frame, frame_key, keys
from ..protocol.client import add_zenoh_arguments
from . import argtypes
from .errors import ImageError
from .png import read_png
from .service_config import zenoh_config_of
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
        return [(name, lambda img=img: img) for name, img in zip(names, images)], geom
    return [(name, lambda i=i: synth_frame(seed + i, cfg).image) for i, name in enumerate(names)], geom


def png_sources(
    folder: Path, list_file: Path | None, lazy: bool, say: Callable[[str], None]
) -> list[tuple[str, Source]]:
    if not folder.is_dir():
        raise SystemExit(f"sonar-replay: error: {folder}: not a folder")
    files = {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() == ".png" and p.is_file()}
    if list_file is not None:
        try:
            stems = [s.strip() for s in list_file.read_text().splitlines()]
        except OSError as exc:
            raise SystemExit(f"sonar-replay: error: {list_file}: {exc.strerror or exc}") from None
        stems = [s for s in stems if s and not s.startswith("#")]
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
        return [(p.name, lambda p=p: read(p)) for p in paths]
    out = []
    for p in paths:
        img = read(p)
        if img is not None:
            out.append((p.name, lambda img=img: img))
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
    warn = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    geometry = args.geometry
    if args.synthetic is not None:
        sources, synth_geom = synthetic_sources(args.synthetic, args.size, args.seed)
        geometry = geometry or synth_geom
    else:
        sources = png_sources(args.images, args.list, args.lazy, warn)
    if not sources:
        print("sonar-replay: error: no frames to publish", file=sys.stderr)
        return 1
    try:
        conf = zenoh_config_of(args)
    except Exception as exc:  # noqa: BLE001
        print(f"sonar-replay: error: bad Zenoh configuration: {exc}", file=sys.stderr)
        return 2

    import zenoh

    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    key = frame_key(args.sonar, args.prefix)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"sonar-replay: error: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    n = 0
    try:
        pub = session.declare_publisher(key)
        deadline = time.monotonic() + max(0.0, args.wait_subscriber)
        while not pub.matching_status.matching and time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.02)
        if args.wait_subscriber > 0 and not pub.matching_status.matching:
            warn(f"no subscriber on {key} after {args.wait_subscriber:g} s; publishing anyway")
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
                pub.put(encode_frame(Frame(seq, time.time_ns(), args.sonar, image, geometry)))
            except EncodeError as exc:
                warn(f"skipping {name}: {exc}")
                continue
            n, seq = n + 1, seq + 1
            now = time.monotonic()
            if now - last_print >= 1.0:
                say(f"published {n} frames on {key} ({n / (now - t0):.1f} Hz), last {name} seq={seq - 1}")
                last_print = now
            if args.max_frames is not None and n >= args.max_frames:
                break
        dt = time.monotonic() - t0
        time.sleep(0.1)  # let the last frames leave before the session closes
        print(f"published {n} frames on {key} in {dt:.2f} s ({n / dt if dt > 0 else 0.0:.1f} Hz)", flush=True)
    finally:
        session.close()
    return 0 if n else 1


if __name__ == "__main__":
    sys.exit(main())
