"""``--demo``: synthetic frames published on sonar ``demo`` through the protocol's FramePublisher."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from ...protocol import FanGeometry
from ..synth import synth_frame
from .config import DEMO_SONAR
from .logs import log_event

logger = logging.getLogger(__name__)
DEMO_SEEDS = 8  # synthetic frames made once and cycled


def demo_loop(session: Any, prefix: str, rate: float, stop: threading.Event) -> None:
    """Publish the synthetic frames (seeds 0..7, cycled) on sonar ``demo`` at ``rate`` Hz until ``stop``."""
    from ...protocol.client import FramePublisher

    frames = [synth_frame(seed) for seed in range(DEMO_SEEDS)]
    period, seq, t_next = 1.0 / rate, 0, time.monotonic()
    try:
        with FramePublisher(session, DEMO_SONAR, prefix) as pub:
            while not stop.is_set():
                sf = frames[seq % len(frames)]
                pub.publish(
                    sf.image, seq=seq, geometry=FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel)
                )
                seq += 1
                t_next = max(t_next + period, time.monotonic() - period)  # no catch-up burst
                stop.wait(max(0.0, t_next - time.monotonic()))
    except Exception as exc:  # noqa: BLE001 - e.g. the session closed under us
        if not stop.is_set():
            log_event(logger, logging.ERROR, "demo", "demo publisher stopped", error=repr(exc))
