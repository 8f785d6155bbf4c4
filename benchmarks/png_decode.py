"""Milliseconds per file of runtime/png.py's reader, before (main's decoder) and after, on one core.

    python benchmarks/png_decode.py [--data DIR] [--frames 50] [--repeats 3] [--old-ref main]

Files: the first ``--frames`` watertank frames of ``splits/val.txt`` (320x480 8-bit gray, Sub-filtered),
and two synthetic 2048x2048 8-bit gray files written here with every row Paeth- or Average-filtered.
Each is decoded with ``read_png`` (best of ``--repeats``; the old decoder once on the large files: it
takes seconds) and with the decoder of ``git show REF:runtime/png.py``, loaded into a temporary module;
both results must be identical. The process is pinned to one CPU core.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np
from sonar_proposals.runtime.png import read_png
from sonar_proposals.trainer.data import default_root, read_split

REPO = Path(__file__).resolve().parents[1]


def pin_one_core() -> str:
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to CPU {core}"
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return "not pinned"


def load_old(ref: str, folder: Path):
    """main's runtime/png.py as a module (its one relative import made absolute)."""
    cmd = ["git", "-C", str(REPO), "show", f"{ref}:runtime/png.py"]
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    text = text.replace("from .errors import", "from sonar_proposals.runtime.errors import")
    path = folder / "old_png.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("old_png", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def filtered_png(img: np.ndarray, ftype: int) -> bytes:
    """8-bit gray PNG bytes with every row Average (3) or Paeth (4) filtered."""
    x = img.astype(np.int16)
    a = np.pad(x, ((0, 0), (1, 0)))[:, :-1]  # left
    b = np.pad(x, ((1, 0), (0, 0)))[:-1]  # above
    c = np.pad(x, ((1, 0), (1, 0)))[:-1, :-1]  # above left
    if ftype == 3:
        pred = (a + b) >> 1
    else:
        pa, pb, pc = np.abs(b - c), np.abs(a - c), np.abs(a + b - 2 * c)
        pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
    rows = ((x - pred) & 0xFF).astype(np.uint8)
    raw = np.concatenate([np.full((img.shape[0], 1), ftype, np.uint8), rows], axis=1).tobytes()

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", img.shape[1], img.shape[0], 8, 0, 0, 0, 0)
    idat = zlib.compress(raw, 6)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def best_ms(fn, paths, repeats: int) -> tuple[float, list[np.ndarray]]:
    """Best over ``repeats`` of the mean ms per file, and the decoded images."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        images = [fn(p) for p in paths]
        best = min(best, (time.perf_counter() - start) * 1000 / len(paths))
    return best, images


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old-ref", default="main", help="git revision of the old decoder (default: main)")
    args = ap.parse_args(argv)
    print(pin_one_core())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = load_old(args.old_ref, tmp)
        cases = []
        root = Path(args.data) if args.data else default_root()
        if root is not None and (root / "images").is_dir():
            names = read_split(root, "val")[: args.frames]
            cases.append(
                (f"watertank val, first {len(names)}", [root / "images" / f"{n}.png" for n in names], True)
            )
        else:
            print("no watertank data: real frames skipped")
        yy, xx = np.mgrid[0:2048, 0:2048]
        noise = np.random.default_rng(0).integers(0, 24, (2048, 2048))
        img = ((xx // 8 + yy // 5 + noise) % 256).astype(np.uint8)
        for ftype, label in ((4, "Paeth"), (3, "Average")):
            path = tmp / f"{label}.png"
            path.write_bytes(filtered_png(img, ftype))
            np.testing.assert_array_equal(read_png(path), img)
            cases.append((f"2048x2048 gray, all rows {label}", [path], False))
        print(f"{'files':<34} {'old ms':>9} {'new ms':>9} {'speed-up':>9}")
        for label, paths, real in cases:
            new_ms, new = best_ms(read_png, paths, args.repeats)
            old_ms, before = best_ms(old.read_png, paths, args.repeats if real else 1)
            for p, a, b in zip(paths, new, before):
                if not np.array_equal(a, b):
                    raise SystemExit(f"{p}: old and new decoders differ")
            print(f"{label:<34} {old_ms:9.2f} {new_ms:9.2f} {old_ms / new_ms:8.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
