"""What the service checks on receipt, after ``decode_sample``, before a frame takes its sonar's slot.

A decoded Frame is valid on the wire but may still be unusable: NaN/inf float32 pixels (the engine
would refuse them later), or a fan geometry whose ranges do not fit a float32 ProposalSet (e.g.
``metres_per_pixel`` 1e38). Both are rejected here, so an unusable frame is counted as rejected
once, with its reason, and never overtakes (or is overtaken by) a good frame in the slot.
"""

from __future__ import annotations

import numpy as np

from ...protocol import Frame

FLOAT32_MAX = float(np.finfo(np.float32).max)


def max_range_m(frame: Frame) -> float:
    """The largest range (m) of any point of the image under its geometry (float64; inf if it overflows)."""
    g = frame.geometry
    if g is None:
        return 0.0
    m = float(g.metres_per_pixel)
    dx = max(abs(float(g.apex_x)), abs(frame.width - float(g.apex_x))) * m
    dy = max(abs(float(g.apex_y)), abs(frame.height - float(g.apex_y))) * m
    with np.errstate(over="ignore"):
        return float(np.hypot(dx, dy))


def frame_problem(frame: Frame) -> str | None:
    """Why the service cannot answer ``frame``, or None. Image checks first, then the geometry."""
    image = frame.image
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        return "frame contains NaN or inf pixels"
    if frame.geometry is not None and not max_range_m(frame) <= FLOAT32_MAX:
        return (
            f"unusable geometry: ranges up to {max_range_m(frame):.3g} m do not fit float32 "
            f"(metres_per_pixel {frame.geometry.metres_per_pixel!r})"
        )
    return None
