"""What the page receives for one ProposalSet: a JSON header (boxes, scores, geometry) and the fan as PNG.

A frame is turned into gray uint8 for the page only (the recording keeps it as received): uint16 and
float32 are scaled from [min(0, lowest), highest] to 0..255 (non-finite pixels black); a frame with a
side longer than ``max_side`` is decimated by the smallest whole factor that fits, and ``scale`` (page
pixels per frame pixel) tells the page how to draw the boxes, which stay in frame pixels.

One binary WebSocket message: a little-endian u32 with the header's length, the UTF-8 JSON header,
then the PNG (nothing when the frame was not received).
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np

from ..runtime.png import encode_png
from .pairing import Paired

PNG_LEVEL = 1  # zlib level of the page's PNG: 9 ms against 13 ms at level 6 for a 320x480 fan, 2 % larger


def display_u8(image: np.ndarray) -> np.ndarray:
    """A gray uint8 copy of a frame's image for display (see the module's text)."""
    if image.dtype == np.uint8:
        return image
    data = image.astype(np.float32)
    finite = np.isfinite(data)
    if not finite.all():
        data = np.where(finite, data, 0.0)
    lo = min(0.0, float(data.min()))
    hi = float(data.max())
    if hi <= lo:
        return np.zeros(image.shape, np.uint8)
    return np.clip((data - lo) * (255.0 / (hi - lo)) + 0.5, 0, 255).astype(np.uint8)


def page_image(image: np.ndarray, max_side: int) -> tuple[np.ndarray, int]:
    """The image for the page and its decimation factor (1: full size)."""
    factor = max(1, math.ceil(max(image.shape) / max_side))
    small = image[::factor, ::factor] if factor > 1 else image
    return display_u8(np.ascontiguousarray(small)), factor


def header(item: Paired, show: int, factor: int, has_image: bool) -> dict:
    """The JSON header of ``item``: the best ``show`` boxes (xyxy, frame pixels), scores and the rest."""
    ps, frame = item.proposals, item.frame
    n = min(show, len(ps))
    head: dict = {
        "type": "frame",
        "sonar": ps.sonar_id,
        "seq": int(ps.seq),
        "stamp_ns": int(ps.stamp_ns),
        "arrived_ms": item.arrived_ns / 1e6,
        "model_id": ps.model_id,
        "processing_ms": ps.processing_ns / 1e6,
        "count": len(ps),
        "boxes": [[float(v) for v in b] for b in ps.boxes[:n]],
        "scores": [float(s) for s in ps.scores[:n]],
        "range_m": None if ps.range_m is None else [float(v) for v in ps.range_m[:n]],
        "bearing_deg": None if ps.bearing_deg is None else [float(v) for v in ps.bearing_deg[:n]],
        "has_frame": frame is not None,
        "has_image": has_image,
        "scale": 1.0 / factor,
        "width": None if frame is None else frame.width,
        "height": None if frame is None else frame.height,
        "pixel_type": None if frame is None else str(frame.image.dtype),
        "geometry": None,
    }
    if frame is not None and frame.geometry is not None:
        g = frame.geometry
        head["geometry"] = {
            "apex_x": g.apex_x,
            "apex_y": g.apex_y,
            "metres_per_pixel": g.metres_per_pixel,
            "orientation_deg": g.orientation_deg,
        }
    return head


def page_message(item: Paired, show: int, max_side: int) -> bytes:
    """The binary WebSocket message for ``item`` (see the module's text)."""
    png, factor = b"", 1
    if item.frame is not None:
        small, factor = page_image(item.frame.image, max_side)
        png = encode_png(small, PNG_LEVEL)
    head = json.dumps(header(item, show, factor, bool(png))).encode()
    return struct.pack("<I", len(head)) + head + png


def split_message(data: bytes) -> tuple[dict, bytes]:
    """The header and the PNG of a page message (what the page's script does; for tests and benchmarks)."""
    (n,) = struct.unpack_from("<I", data)
    return json.loads(data[4 : 4 + n]), data[4 + n :]
