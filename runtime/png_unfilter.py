"""PNG row unfiltering (filter method 0: None, Sub, Up, Average, Paeth), vectorised in numpy.

None and Sub rows depend on nothing above them: all of them are done at once (Sub is a running sum
over the pixels of a row, per byte of the pixel, modulo 256). Runs of Up rows are a running sum down
the rows from the row above the run. Average and Paeth need the decoded left neighbour and the row
above, so they go as a wavefront: pixel (r, x) depends only on (r, x-1), (r-1, x) and (r-1, x-1), so
every pixel on an anti-diagonal ``r + x = d`` can be decoded at once from the two diagonals before it.
The rows from the first to the last Average/Paeth row are sheared so that each anti-diagonal is one
contiguous row of a scratch array, then decoded in ``W + n - 1`` numpy steps for a block of ``n`` rows
(blocks keep the scratch arrays within ``SCRATCH_BYTES``).
"""

from __future__ import annotations

import numpy as np

from .errors import ImageError

SCRATCH_BYTES = 32 * 2**20
"""Most bytes of one sheared scratch array of the wavefront (two of them are alive at once)."""


def unfilter(
    raw: np.ndarray, height: int, width: int, bpp: int, name: str, scratch_bytes: int = SCRATCH_BYTES
) -> np.ndarray:
    """Undo the PNG filters of ``raw`` (uint8, ``height * (width * bpp + 1)`` bytes) -> (H, W*bpp) uint8."""
    stride = width * bpp
    rows = raw.reshape(height, stride + 1)  # (H, 1 + W*bpp)
    ftype = rows[:, 0]
    bad = np.flatnonzero(ftype > 4)
    if bad.size:
        raise ImageError(f"{name}: unknown PNG filter type {int(ftype[bad[0]])} in row {int(bad[0])}")
    line = rows[:, 1:]  # (H, W*bpp)
    out = np.empty((height, stride), np.uint8)
    none, sub = ftype == 0, ftype == 1
    out[none] = line[none]
    if sub.any():
        columns = np.ascontiguousarray(line[sub].reshape(-1, width, bpp).transpose(1, 0, 2))  # (W, n, bpp)
        acc = np.cumsum(columns, axis=0, dtype=np.uint8)  # down contiguous rows: twice as fast as along them
        out[sub] = acc.transpose(1, 0, 2).reshape(-1, stride)
    wave = np.flatnonzero(ftype >= 3)
    if wave.size:
        first, last = int(wave[0]), int(wave[-1]) + 1
        _up_runs(out, line, ftype, 0, first)
        step = _block_rows(width, bpp, last - first, scratch_bytes)
        for start in range(first, last, step):
            stop = min(start + step, last)
            prev = out[start - 1] if start else np.zeros(stride, np.uint8)
            kinds = np.where(ftype[start:stop] <= 1, 0, ftype[start:stop])  # decoded rows: add nothing
            src = np.where((ftype[start:stop] <= 1)[:, None], out[start:stop], line[start:stop])
            out[start:stop] = _wavefront(src, kinds, prev, width, bpp)
        _up_runs(out, line, ftype, last, height)
    else:
        _up_runs(out, line, ftype, 0, height)
    return out


def _up_runs(out: np.ndarray, line: np.ndarray, ftype: np.ndarray, start: int, stop: int) -> None:
    """Decode the Up rows among rows ``start:stop`` (no Average/Paeth there), in runs."""
    up = np.flatnonzero(ftype[start:stop] == 2) + start
    if not up.size:
        return
    breaks = np.flatnonzero(np.diff(up) > 1) + 1
    for run in np.split(up, breaks):
        a, b = int(run[0]), int(run[-1]) + 1
        acc = np.cumsum(line[a:b], axis=0, dtype=np.uint8)  # (n, W*bpp)
        if a:
            acc += out[a - 1]
        out[a:b] = acc


def _block_rows(width: int, bpp: int, rows: int, scratch_bytes: int) -> int:
    """Rows per wavefront block: all of them, or halved until a sheared array fits ``scratch_bytes``."""
    n = rows
    while n > 1 and (width + n) * (n + 1) * bpp > scratch_bytes:
        n = (n + 1) // 2
    return n


def _wavefront(src: np.ndarray, kinds: np.ndarray, prev: np.ndarray, width: int, bpp: int) -> np.ndarray:
    """Decode ``n`` rows of filter types ``kinds`` (0 None, 2 Up, 3 Average, 4 Paeth) below ``prev``.

    ``src`` (n, W*bpp): filtered bytes. Sheared layout: ``t[d, r*bpp + k]`` is byte k of pixel
    (r, d - r); ``o[d + 2, (r + 1)*bpp + k]`` the decoded one, with ``prev`` as row -1 and zeros left of
    column 0, so step d reads the diagonals d - 1 and d - 2 as plain slices.
    """
    n = src.shape[0]
    diagonals = width + n - 1
    padded = np.zeros((n, width + n, bpp), np.uint8)  # (n, W+n, bpp)
    padded[:, :width] = src.reshape(n, width, bpp)
    # Row r of the flat buffer reshaped to rows of W+n-1 pixels starts r pixels early: a shift right by r.
    sheared = padded.reshape(-1)[: n * diagonals * bpp].reshape(n, diagonals, bpp)
    t = np.ascontiguousarray(sheared.transpose(1, 0, 2)).reshape(diagonals, n * bpp)  # (D, n*bpp)
    o = np.zeros((diagonals + 2, (n + 1) * bpp), np.uint8)  # (D+2, (n+1)*bpp)
    o[1 : width + 1, :bpp] = prev.reshape(width, bpp)  # row -1, pixel x sits on diagonal x - 1
    uniform = int(kinds[0]) if (kinds == kinds[0]).all() else None
    masks = None
    if uniform is None:
        masks = [np.repeat(np.where(kinds == k, 0xFF, 0).astype(np.uint8), bpp) for k in (2, 3, 4)]
    for d in range(diagonals):
        lo, hi = max(0, d - width + 1) * bpp, (min(n - 1, d) + 1) * bpp  # rows on this diagonal
        a = o[d + 1, lo + bpp : hi + bpp]  # (r, x-1)
        b = o[d + 1, lo:hi]  # (r-1, x)
        c = o[d, lo:hi]  # (r-1, x-1)
        if masks is not None:
            pred = (
                (b & masks[0][lo:hi])
                | (_average(a, b) & masks[1][lo:hi])
                | (_paeth(a, b, c) & masks[2][lo:hi])
            )
        elif uniform == 4:
            pred = _paeth(a, b, c)
        elif uniform == 3:
            pred = _average(a, b)
        elif uniform == 2:
            pred = b
        else:
            pred = 0
        np.add(t[d, lo:hi], pred, out=o[d + 2, lo + bpp : hi + bpp], casting="unsafe")
    back = np.ascontiguousarray(o[2:, bpp:].reshape(diagonals, n, bpp).transpose(1, 0, 2))  # (n, D, bpp)
    flat = np.zeros(n * (width + n) * bpp, np.uint8)
    flat[: n * diagonals * bpp] = back.reshape(-1)
    return flat.reshape(n, width + n, bpp)[:, :width].reshape(n, width * bpp)


def _average(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return ((a.astype(np.uint16) + b) >> 1).astype(np.uint8)


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    a16, b16, c16 = a.astype(np.int16), b.astype(np.int16), c.astype(np.int16)
    pa = np.abs(b16 - c16)  # |p - a| with p = a + b - c
    pb = np.abs(a16 - c16)
    pc = np.abs(a16 + b16 - 2 * c16)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
