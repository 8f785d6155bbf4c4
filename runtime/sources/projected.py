"""Beamformed sonar data given as beam direction vectors (marine_acoustic_msgs/ProjectedSonarImage) as a fan.

A ProjectedSonarImage carries one unit vector per beam in the sonar frame of that message: Z forward
(the centre of the fan), X up, and so, the frame being right-handed, Y = Z x X to starboard. A beam's
bearing in the product's convention (clockwise-positive seen from above, positive to starboard,
PROTOCOL.md section 4) is therefore ``atan2(y, z)``; the elevation (x) is dropped, the fan being the
projection of the beams on the Y-Z plane. Samples are ``(n_ranges, n_beams)`` (the message's data is
row-major with ``beam_count`` samples a row, range by range) and ``ranges`` the centre of each range
bin in metres; both go through the same conversion as ARIS recordings (:mod:`.fan`).

The sign convention is derived from the message definition (../shared/ref/ros2/msg/marine_acoustic_msgs
in the reference material), not checked against a real sonar driver.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError, ImageError, SourceError
from .fan import fan_map

__all__ = ["SAMPLE_DTYPES", "beam_bearings_deg", "projected_fan"]

SAMPLE_DTYPES: dict[np.dtype, np.dtype] = {
    np.dtype(np.uint8): np.dtype(np.uint8),
    np.dtype(np.uint16): np.dtype(np.uint16),
    np.dtype(np.float32): np.dtype(np.float32),
    np.dtype(np.float64): np.dtype(np.float32),
}
"""Sample dtypes accepted, and the dtype of the fan image made from each (other integer types have no
known full scale, so they are refused rather than guessed)."""


def beam_bearings_deg(beam_directions: Any) -> np.ndarray:
    """Bearings (degrees, positive to starboard) of beam direction vectors ``(n_beams, 3)`` (x up, y
    starboard, z forward): ``degrees(atan2(y, z))``. SourceError for vectors that point nowhere or
    backwards, or bearings that are not strictly monotonic along the beams."""
    d = np.asarray(beam_directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] < 1:
        raise SourceError(f"beam_directions must be (n_beams, 3) vectors, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise SourceError("beam_directions contain NaN or infinite values")
    y, z = d[:, 1], d[:, 2]
    if ((y == 0) & (z == 0)).any() or (z <= 0).any():
        bad = int(np.flatnonzero((z <= 0) | ((y == 0) & (z == 0)))[0])
        raise SourceError(f"beam {bad} direction {d[bad].tolist()} does not point forward (z must be > 0)")
    bearings = np.degrees(np.arctan2(y, z))
    steps = np.diff(bearings)
    if bearings.size > 1 and not ((steps > 0).all() or (steps < 0).all()):
        raise SourceError("beam bearings are not strictly monotonic along the beams (not a 1-D fan)")
    return bearings


def projected_fan(
    samples: Any,
    beam_directions: Any,
    ranges: Any,
    *,
    metres_per_pixel: float | None = None,
    height: int | None = None,
    width: int | None = None,
):
    """The fan image and its FanGeometry for polar ``samples`` ``(n_ranges, n_beams)``, beam direction
    vectors ``(n_beams, 3)`` and range-bin centres ``(n_ranges,)`` metres; resolution as for
    :func:`.fan.fan_map` (default: the fan fills 480 rows). Returns ``(image, geometry)``."""
    a = np.asarray(samples)
    if a.ndim != 2:
        raise SourceError(f"samples must be 2-D (n_ranges, n_beams), got shape {a.shape}")
    out_dtype = SAMPLE_DTYPES.get(a.dtype.newbyteorder("="))
    if out_dtype is None:
        raise SourceError(f"sample dtype {a.dtype} not supported (uint8, uint16, float32, float64)")
    bearings = beam_bearings_deg(beam_directions)
    if bearings.shape[0] != a.shape[1]:
        raise SourceError(f"{bearings.shape[0]} beam directions for {a.shape[1]} beam columns")
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    if r.shape[0] != a.shape[0]:
        raise SourceError(f"{r.shape[0]} ranges for {a.shape[0]} range rows")
    if not np.isfinite(r).all() or (r < 0).any():
        raise SourceError("ranges must be finite and >= 0 metres")
    with np.errstate(over="ignore"):  # float64 beyond float32's range becomes inf: refused next
        data = np.ascontiguousarray(a, dtype=out_dtype)
    if data.dtype.kind == "f" and not np.isfinite(data).all():  # one pass over the samples kept
        if not np.isfinite(a).all():  # only now: which of the two it is
            raise SourceError("samples contain NaN or infinite values")
        raise SourceError(f"samples beyond the range of {np.dtype(out_dtype).name} (|x| > 3.4e38)")
    try:
        fmap = fan_map(
            bearings,
            unit="deg",
            ranges=r,
            metres_per_pixel=metres_per_pixel,
            height=height,
            width=width,
        )
    except (ConfigError, ImageError) as exc:
        raise SourceError(f"cannot make a fan of this sonar image: {exc}") from None
    return fmap.convert(data), fmap.geometry
