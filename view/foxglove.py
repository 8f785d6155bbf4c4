"""Foxglove channels (foxglove-sdk): what the Foxglove server and the MCAP recording carry.

All channels live in one ``foxglove.Context``; its sinks are the WebSocket server (``--foxglove``)
and the MCAP writer of record.py (``--record``): one ``log`` reaches both. Topics mirror the Zenoh
keys, under ``/{prefix}``:

- ``/sonar/<id>/image``: ``foxglove.RawImage``, the frame as received (``mono8``, ``mono16``
  little-endian, ``32FC1``), ``timestamp`` = the frame's stamp, ``frame_id`` = the sonar id;
- ``/sonar/<id>/geometry``: JSON ``{"seq", "stamp_ns", "geometry": {apex_x, apex_y,
  metres_per_pixel, orientation_deg} or null}``, logged just before each image with the same log time;
- ``/sonar/<id>/proposals``: ``foxglove.ImageAnnotations``, the best ``--show`` boxes, each a
  LINE_LOOP of its 4 corners (x1,y1 x2,y1 x2,y2 x1,y2, the image's pixels) and a text
  ``"<rank> <score>"`` at its top-left corner, ``timestamp`` = the frame's stamp (so Foxglove's Image
  panel draws them over the image of that stamp), metadata ``seq``, ``model_id``, ``count``;
- ``/sonar/service/<service id>/status``: JSON, the Status fields (as the Zenoh key ``sonar/service/<id>/status``).

Log times are the viewer's receipt times (ns since the epoch).
"""

from __future__ import annotations

import json
import math
import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from ..protocol import Frame, ProposalSet, Status
from .config import MAX_SONARS

ENCODINGS = {np.dtype("uint8"): "mono8", np.dtype("<u2"): "mono16", np.dtype("<f4"): "32FC1"}
BOX_COLOR = (0.1, 1.0, 0.3, 1.0)
TEXT_COLOR = (1.0, 1.0, 1.0, 1.0)
TEXT_BACKGROUND = (0.0, 0.0, 0.0, 0.6)


def _timestamp(stamp_ns: int) -> Any:
    from foxglove.messages import Timestamp

    return Timestamp(sec=int(stamp_ns // 1_000_000_000), nsec=int(stamp_ns % 1_000_000_000))


def _color(rgba: tuple[float, float, float, float]) -> Any:
    from foxglove.messages import Color

    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def raw_image(frame: Frame) -> Any:
    """The frame as a ``foxglove.RawImage`` (its pixels as received, little-endian)."""
    from foxglove.messages import RawImage

    img = frame.image
    dtype = img.dtype.newbyteorder("<") if img.dtype.itemsize > 1 else img.dtype
    data = np.ascontiguousarray(img, dtype).tobytes()
    return RawImage(
        timestamp=_timestamp(frame.stamp_ns),
        frame_id=frame.sonar_id,
        width=frame.width,
        height=frame.height,
        encoding=ENCODINGS[np.dtype(dtype)],
        step=frame.width * dtype.itemsize,
        data=data,
    )


def annotations(ps: ProposalSet, show: int) -> Any:
    """The best ``show`` proposals of ``ps`` as ``foxglove.ImageAnnotations``."""
    from foxglove.messages import (
        ImageAnnotations,
        KeyValuePair,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        TextAnnotation,
    )

    stamp = _timestamp(ps.stamp_ns)
    points, texts = [], []
    for rank, (box, score) in enumerate(zip(ps.boxes[:show], ps.scores[:show]), start=1):
        x1, y1, x2, y2 = (float(v) for v in box)
        corners = [Point2(x=x1, y=y1), Point2(x=x2, y=y1), Point2(x=x2, y=y2), Point2(x=x1, y=y2)]
        points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineLoop,
                points=corners,
                outline_color=_color(BOX_COLOR),
                thickness=2.0,
            )
        )
        texts.append(
            TextAnnotation(
                timestamp=stamp,
                position=Point2(x=x1, y=y1),
                text=f"{rank} {float(score):.2f}",
                font_size=12.0,
                text_color=_color(TEXT_COLOR),
                background_color=_color(TEXT_BACKGROUND),
            )
        )
    meta = {"seq": str(ps.seq), "model_id": ps.model_id, "count": str(len(ps))}
    return ImageAnnotations(
        timestamp=stamp,
        points=points,
        texts=texts,
        metadata=[KeyValuePair(key=k, value=v) for k, v in meta.items()],
    )


def geometry_json(frame: Frame) -> dict[str, Any]:
    g = frame.geometry
    geo = None
    if g is not None:
        geo = {
            "apex_x": g.apex_x,
            "apex_y": g.apex_y,
            "metres_per_pixel": g.metres_per_pixel,
            "orientation_deg": g.orientation_deg,
        }
    return {"seq": int(frame.seq), "stamp_ns": int(frame.stamp_ns), "geometry": geo}


def status_json(s: Status) -> dict[str, Any]:
    def num(v: float) -> float | None:
        return None if math.isnan(v) else v

    return {
        "service_id": s.service_id,
        "model_id": s.model_id,
        "uptime_s": s.uptime_s,
        "frames_in": s.frames_in,
        "processed": s.processed,
        "dropped": s.dropped,
        "rejected": s.rejected,
        "last_error": s.last_error,
        "latency_p50_ms": num(s.latency_p50_ms),
        "latency_p90_ms": num(s.latency_p90_ms),
        "latency_p99_ms": num(s.latency_p99_ms),
        "stamp_ns": s.stamp_ns,
    }


class FoxgloveChannels:
    """The channels of every sonar and service heard from, in one foxglove Context (thread-safe).

    ``after_frame`` (record.py's rotation check) runs under the same lock after each frame is logged.
    """

    def __init__(self, prefix: str, show: int) -> None:
        import foxglove

        self.context = foxglove.Context()
        self._prefix, self._show = prefix, show
        self._sonars: OrderedDict[str, tuple[Any, Any, Any]] = OrderedDict()
        self._status: OrderedDict[str, Any] = OrderedDict()
        self.lock = threading.Lock()
        self.after_frame: Any = None
        self.logged = 0

    def _channels(self, sonar: str) -> tuple[Any, Any, Any]:
        ch = self._sonars.get(sonar)
        if ch is not None:
            self._sonars.move_to_end(sonar)
            return ch
        from foxglove import Channel
        from foxglove.channels import ImageAnnotationsChannel, RawImageChannel

        base = f"/{self._prefix}/{sonar}"
        ch = (
            RawImageChannel(f"{base}/image", context=self.context),
            Channel(f"{base}/geometry", context=self.context),
            ImageAnnotationsChannel(f"{base}/proposals", context=self.context),
        )
        self._sonars[sonar] = ch
        if len(self._sonars) > MAX_SONARS:
            for old in self._sonars.popitem(last=False)[1]:
                old.close()
        return ch

    def log_frame(self, frame: Frame, log_time: int) -> None:
        msg = raw_image(frame)
        with self.lock:
            image, geometry, _ = self._channels(frame.sonar_id)
            geometry.log(geometry_json(frame), log_time=log_time)
            image.log(msg, log_time=log_time)
            self.logged += 2
            if self.after_frame is not None:
                self.after_frame()

    def log_proposals(self, ps: ProposalSet, log_time: int) -> None:
        msg = annotations(ps, self._show)
        with self.lock:
            self._channels(ps.sonar_id)[2].log(msg, log_time=log_time)
            self.logged += 1

    def log_status(self, s: Status, log_time: int) -> None:
        from foxglove import Channel

        with self.lock:
            ch = self._status.get(s.service_id)
            if ch is None:
                topic = f"/{self._prefix}/service/{s.service_id}/status"
                ch = self._status[s.service_id] = Channel(topic, context=self.context)
                if len(self._status) > MAX_SONARS:
                    self._status.popitem(last=False)[1].close()
            ch.log(json.dumps(status_json(s)), log_time=log_time)
            self.logged += 1
