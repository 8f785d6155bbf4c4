"""``sonar-replay``: publish sonar frames over Zenoh: PNG files, synthetic frames, ARIS recordings, ROS bags.

    sonar-replay --images DIR [--list FILE] [--rate HZ] [--loop] [--sonar ID] [--prefix P] [zenoh flags]
    sonar-replay --synthetic N [--size WxH] ...
    sonar-replay --aris FILE.aris [--rate HZ] ...
    sonar-replay --bag PATH --topic TOPIC [--rate HZ] ...
    sonar-replay --mcap FILE.mcap [--topic /sonar/ID/image] ...   # a sonar-view recording

Frames come from runtime/sources/frames.py. PNG files are taken sorted by name (or in the order of
the stems in ``--list``) and decoded with runtime/png.py, all before the first frame is sent
(``--lazy``: each just before it is sent); a file that cannot be decoded is reported by name and
skipped. Synthetic frames carry the fan geometry of runtime/synth.py, ARIS frames and
ProjectedSonarImage messages the geometry of their fan; ``--geometry`` sets (or overrides) the
geometry sent with every frame. ARIS frames and bag messages are sent with their recorded stamps,
at the recorded timing (gaps longer than 10 s shortened to 10 s) unless ``--rate`` is given; PNG and
synthetic frames at 5 Hz by default. A truncated or corrupt recording: the good frames before the
bad one are sent, then one error line naming the frame, exit 1.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from ..protocol import EncodeError, keys
from ..protocol.session import DEFAULT_CONNECT_RETRY, add_zenoh_arguments, cli_config, stop_on_signals
from . import argtypes
from .errors import SonarRuntimeError, SourceError
from .listfile import read_stems
from .sources.frames import (
    ArisFrames,
    BagFrames,
    FrameSource,
    PngFrames,
    SourceFrame,
    SyntheticFrames,
    synth_config,
)

__all__ = ["build_parser", "main", "open_source", "png_source", "publish", "synth_config"]

DEFAULT_RATE = 5.0
"""Frames per second of sources without recorded timing (PNG, synthetic) when --rate is not given."""
MAX_GAP_S = 10.0
"""Longest wait between two recorded frames."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sonar-replay", description="Publish sonar frames over Zenoh.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", metavar="DIR", type=Path, help="folder of PNG frames (sorted by name)")
    src.add_argument(
        "--synthetic", metavar="N", type=argtypes.positive_int, help="publish N synthetic frames"
    )
    src.add_argument("--aris", metavar="FILE", type=Path, help="ARIS recording (.aris)")
    src.add_argument(
        "--bag", metavar="PATH", type=Path, help="ROS 1 .bag, ROS 2 bag folder, .db3 or .mcap (with --topic)"
    )
    src.add_argument("--mcap", metavar="FILE", type=Path, help="a sonar-view recording (.mcap)")
    p.add_argument(
        "--topic", help="with --bag: the topic (Image or ProjectedSonarImage); with --mcap: the image topic"
    )
    p.add_argument("--list", metavar="FILE", type=Path, help="with --images: only these stems, in this order")
    p.add_argument("--lazy", action="store_true", help="decode each PNG just before sending it")
    p.add_argument(
        "--size", type=argtypes.frame_size, default=(320, 480), metavar="WxH", help="synthetic frame size"
    )
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed (frame i uses seed + i)")
    p.add_argument(
        "--rate",
        type=argtypes.rate,
        metavar="HZ",
        help=f"frames per second (0: flood; default: the recorded timing of --aris/--bag, else {DEFAULT_RATE:g})",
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


def png_source(folder: Path, list_file: Path | None, lazy: bool, say: Callable[[str], None]) -> PngFrames:
    """The PNG files of ``folder`` (or those ``list_file`` names, in its order) as a frame source.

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
    return PngFrames(paths, preload=not lazy)


def open_source(args: argparse.Namespace) -> FrameSource:
    """The frame source the flags name (SourceError / ConfigError when it cannot be opened)."""
    if args.synthetic is not None:
        return SyntheticFrames(args.synthetic, args.size, args.seed)
    if args.aris is not None:
        return ArisFrames(args.aris)
    if args.bag is not None:
        return BagFrames(args.bag, args.topic)
    if args.mcap is not None:
        from .sources.mcap import McapFrames

        return McapFrames(args.mcap, args.topic)
    return png_source(args.images, args.list, args.lazy, _warn)


class Failed:
    """Set when a source ended with a fatal error (the replay then exits 1)."""

    error: str | None = None


def _frames(
    source: FrameSource | Iterable[SourceFrame], loop: bool, stop: threading.Event, failed: Failed
) -> Iterator[SourceFrame]:
    """The readable frames of ``source`` (looped); unreadable ones reported once and skipped."""
    bad: set[str] = set()
    while not stop.is_set():
        sent = 0
        for frame in source:
            if stop.is_set():
                return
            if frame.image is None:
                if frame.fatal:
                    failed.error = frame.error
                    return
                if frame.name not in bad:
                    bad.add(frame.name)
                    _warn(f"skipping {frame.name}: {frame.error}")
                continue
            sent += 1
            yield frame
        if not loop or sent == 0:
            return


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list is not None and args.images is None:
        parser.error("--list needs --images")
    if (
        args.bag is not None
        and args.topic is None
        or args.topic is not None
        and args.bag is args.mcap is None
    ):
        parser.error("--bag and --topic go together")
    say = (lambda _m: None) if args.quiet else (lambda m: print(m, flush=True))
    try:
        source = open_source(args)
    except SonarRuntimeError as exc:
        print(f"sonar-replay: error: {exc}", file=sys.stderr)
        return 1
    if isinstance(source, PngFrames) and not source.paths:
        print("sonar-replay: error: no frames to publish", file=sys.stderr)
        return 1

    import zenoh

    conf = cli_config(args, "sonar-replay", DEFAULT_CONNECT_RETRY)
    if conf is None:
        return 2
    stop = stop_on_signals()
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"sonar-replay: error: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    try:
        n, error = publish(session, args, source, stop, say)
    finally:
        session.close()
    if error is not None:
        print(f"sonar-replay: error: {error}", file=sys.stderr)
        return 1
    if n == 0:
        print("sonar-replay: error: no frames to publish", file=sys.stderr)
        return 1
    return 0


def _warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _gaps(
    frames: Iterable[SourceFrame], rate: float | None, recorded: bool
) -> Iterator[tuple[SourceFrame, float]]:
    """Each frame with the seconds to wait after the previous one: ``1 / rate``, or the recorded gap
    between the stamps (clamped to 0..MAX_GAP_S; a step back, as when a loop starts again, repeats the
    last gap), or 0 (flood)."""
    if rate is None and not recorded:
        rate = DEFAULT_RATE
    prev: int | None = None
    last_gap = 0.0
    for i, frame in enumerate(frames):
        if rate is not None:
            gap = 1.0 / rate if rate > 0 and i > 0 else 0.0
        elif prev is None or frame.stamp_ns is None:
            gap = 0.0 if prev is None else last_gap
        else:
            step = (frame.stamp_ns - prev) / 1e9
            gap = min(step, MAX_GAP_S) if step > 0 else last_gap
        if frame.stamp_ns is not None:
            prev = frame.stamp_ns
        last_gap = gap
        yield frame, gap


def publish(
    session: Any,
    args: argparse.Namespace,
    source: FrameSource | Iterable[SourceFrame],
    stop: threading.Event,
    say: Callable[[str], None],
) -> tuple[int, str | None]:
    """Send the frames through the protocol's FramePublisher, paced as described above.

    Each frame goes with its own geometry (``--geometry`` overrides it) and its recorded stamp (none:
    the time of sending). Returns how many frames were sent, and the error that ended the source
    early, if one did.
    """
    import zenoh

    from ..protocol.client import FramePublisher

    failed = Failed()
    recorded = bool(getattr(source, "recorded", False))
    # BLOCK: a recording is sent whole; when the link's queue is full, replay waits instead of dropping.
    block = zenoh.CongestionControl.BLOCK
    with FramePublisher(session, args.sonar, args.prefix, congestion_control=block) as pub:
        if not pub.wait_for_subscriber(args.wait_subscriber, stop) and args.wait_subscriber > 0:
            _warn(f"no subscriber on {pub.key} after {args.wait_subscriber:g} s; publishing anyway")
        n, seq, t0 = 0, args.start_seq, time.monotonic()
        t_next, last_print = t0, t0
        for frame, gap in _gaps(_frames(source, args.loop, stop, failed), args.rate, recorded):
            if gap:
                t_next = max(t_next + gap, time.monotonic() - gap)  # no catch-up burst
                stop.wait(max(0.0, t_next - time.monotonic()))
            if stop.is_set():
                break
            geometry = args.geometry or frame.geometry
            try:
                pub.publish(frame.image, seq=seq, stamp_ns=frame.stamp_ns, geometry=geometry)
            except EncodeError as exc:
                _warn(f"skipping {frame.name}: {exc}")
                continue
            n, seq = n + 1, seq + 1
            now = time.monotonic()
            if now - last_print >= 1.0:
                rate = n / (now - t0)
                say(f"published {n} frames on {pub.key} ({rate:.1f} Hz), last {frame.name} seq={seq - 1}")
                last_print = now
            if args.max_frames is not None and n >= args.max_frames:
                break
        dt = time.monotonic() - t0
        time.sleep(0.25)  # let the last frames leave before the session closes
        rate = n / dt if dt > 0 else 0.0
        print(f"published {n} frames on {pub.key} in {dt:.2f} s ({rate:.1f} Hz)", flush=True)
    return n, failed.error


if __name__ == "__main__":
    sys.exit(main())
