"""The ROS 2 side of ``sonar-proposald --ros2``: one rmw_zenoh node on the service's own Zenoh session.

:class:`RosBridge` declares a ROS node (``--ros-node`` in ``--ros-namespace``, domain ``--ros-domain``
or ``$ROS_DOMAIN_ID``), a subscriber of ``--ros-input`` (``sensor_msgs/msg/Image`` or
``marine_acoustic_msgs/msg/ProjectedSonarImage``, ``--ros-input-type``) and a publisher of
``vision_msgs/msg/Detection2DArray`` on ``--ros-output``, with their liveliness tokens, so ROS tools
list and echo them (:mod:`..ros2.node`). How a ROS sample maps onto the native pipeline:

- a decoded sample becomes a native :class:`~sonar_proposals.protocol.Frame` in the same
  latest-frame-wins slots as native frames: sonar id ``--ros-sonar-id`` (default: the input topic
  without its leading ``/``, ``/`` written ``.``: ``/sonar/image`` -> ``sonar.image``), ``seq`` a
  counter of the ROS frames decoded (from 0), ``stamp_ns`` the header's stamp (the receive time
  where that is before the epoch: a native Frame's stamp is unsigned);
- Image samples keep their dtype (mono8/8UC1 uint8, mono16/16UC1 uint16, 32FC1 float32; no
  rescaling) and get ``--ros-geometry`` if given; ProjectedSonarImage samples become a fan image with
  its geometry (:func:`~sonar_proposals.runtime.sources.projected.projected_fan`, 480 rows);
- the worker answers such a frame twice: the native ProposalSet on ``{prefix}/<sonar id>/proposals``
  as for any frame, then a Detection2DArray with the input's header (:meth:`RosBridge.answer`,
  :func:`~sonar_proposals.runtime.ros2.detections.encode_detections`);
- every ROS sample counts in Status ``frames_in``; a bad one (no or malformed attachment, a type hash
  that is neither the RIHS01 constant nor Humble's ``TypeHashNotSupported``, malformed or truncated
  CDR, an unsupported encoding, a sonar image that makes no fan) counts in ``rejected`` with its
  reason in ``last_error`` and a ``rejected`` log line with ``reason=``; it never stops the service.

The Zenoh callback only decodes (bounded: sizes are checked before arrays are built, the fan map is
cached per geometry); the engine runs on the worker.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from ...protocol import FanGeometry, Frame, ProposalSet
from ..errors import ConfigError, ImageError, SourceError
from ..ros2.detections import encode_detections
from ..ros2.messages import Header, decode_image, decode_sonar_image
from ..ros2.msgtypes import DETECTION2D_ARRAY, HUMBLE_HASH, IMAGE, PROJECTED_SONAR_IMAGE, TYPE_HASHES
from ..ros2.names import BEST_EFFORT, Qos, domain_from_env, validate_domain
from ..ros2.node import Received, RosParticipant
from ..sources.projected import projected_fan
from .checks import frame_problem
from .config import ServiceConfig
from .logs import log_event
from .slots import PendingFrame

__all__ = [
    "INPUT_TYPES",
    "INPUT_QOS",
    "OUTPUT_QOS",
    "RosOptions",
    "RosPendingFrame",
    "RosBridge",
    "sonar_id_of_topic",
]

logger = logging.getLogger(__name__)

INPUT_TYPES = {"image": IMAGE, "projected": PROJECTED_SONAR_IMAGE}
"""``--ros-input-type`` choices and the ROS message type of each."""

INPUT_QOS = Qos(reliability=BEST_EFFORT, depth=5)
"""The subscriber's QoS (ROS's sensor-data profile): best effort matches reliable and best-effort publishers."""

OUTPUT_QOS = Qos()
"""The publisher's QoS: the ROS default (reliable, volatile, keep last 10), which every subscriber matches."""


def sonar_id_of_topic(topic: str) -> str:
    """The default sonar id of a ROS input topic: ``/sonar/image`` -> ``sonar.image``."""
    return topic.strip("/").replace("/", ".")


@dataclass(frozen=True)
class RosOptions:
    """The ROS side of a ServiceConfig, resolved (the domain read from ``$ROS_DOMAIN_ID`` if not given)."""

    domain: int
    node: str
    namespace: str
    input_topic: str
    input_type: str  # a ROS message type, a value of INPUT_TYPES
    output_topic: str
    sonar_id: str
    geometry: FanGeometry | None

    @classmethod
    def from_config(cls, cfg: ServiceConfig) -> RosOptions:
        """ConfigError (one line) if ``$ROS_DOMAIN_ID`` is bad or the ``ros2`` extra is not installed."""
        try:
            import rosbags.serde  # noqa: F401 - only checks that the extra is installed
            import xxhash  # noqa: F401
        except ImportError as exc:
            raise ConfigError(
                f"--ros2 needs the ros2 extra (pip install 'sonar-proposals[ros2]'): {exc}"
            ) from None
        domain = domain_from_env() if cfg.ros_domain is None else validate_domain(cfg.ros_domain)
        return cls(
            domain=domain,
            node=cfg.ros_node,
            namespace=cfg.ros_namespace,
            input_topic=cfg.ros_input,
            input_type=INPUT_TYPES[cfg.ros_input_type],
            output_topic=cfg.ros_output,
            sonar_id=cfg.ros_sonar_id or sonar_id_of_topic(cfg.ros_input),
            geometry=cfg.ros_geometry,
        )


@dataclass
class RosPendingFrame(PendingFrame):
    """A frame that came from ROS: ``header`` is its input's, for the Detection2DArray answer."""

    header: Header | None = field(default=None, kw_only=True)


class _Rejected(Exception):
    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class RosBridge:
    """The service's ROS node: input subscriber -> the Service's slots; :meth:`answer` -> Detection2DArray.

    ``svc`` is the :class:`~.app.Service` (its ``stats``, ``slots``, ``reject`` and ``stop``);
    ``session`` an open Zenoh session. :meth:`close` undeclares everything (idempotent).
    """

    def __init__(self, svc: Any, session: Any, opts: RosOptions):
        self.svc, self.opts = svc, opts
        self.hashes = (TYPE_HASHES[opts.input_type], HUMBLE_HASH)
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self.frames = 0  # ROS samples received
        self.rejects: Counter[str] = Counter()  # by reason
        self.node = RosParticipant(session, opts.node, opts.namespace, opts.domain)
        try:
            self.output = self.node.publisher(opts.output_topic, DETECTION2D_ARRAY, OUTPUT_QOS)
            self.input = self.node.subscriber(opts.input_topic, opts.input_type, self.on_sample, INPUT_QOS)
        except BaseException:
            self.node.close()
            raise

    def describe(self) -> str:
        o = self.opts
        node = o.namespace.rstrip("/") + "/" + o.node
        return (
            f"ROS 2 node {node} (domain {o.domain}): {o.input_topic} [{o.input_type}] -> sonar {o.sonar_id}, "
            f"{o.output_topic} [{DETECTION2D_ARRAY}]"
        )

    # ------------------------------------------------------------------ zenoh side (callback threads)

    def on_sample(self, rx: Received) -> None:
        """Subscriber callback: check, decode, hand the frame to the worker. Never raises."""
        svc = self.svc
        try:
            received = time.monotonic_ns()
            with svc.stats.lock:
                svc.stats.frames_in += 1
            with self._lock:
                self.frames += 1
            try:
                frame, header = self._frame(rx)
            except _Rejected as exc:
                with self._lock:
                    self.rejects[exc.reason] += 1
                svc.reject(str(exc), "malformed", key=rx.key, sonar=self.opts.sonar_id, reason=exc.reason)
                return
            if problem := frame_problem(frame):
                with self._lock:
                    self.rejects["unusable"] += 1
                msg = f"ROS {self.opts.input_topic}: bad frame {frame.sonar_id}#{frame.seq}: {problem}"
                svc.reject(msg, "unusable", key=rx.key, sonar=frame.sonar_id, reason="unusable")
                return
            outcome = svc.slots.put(frame.sonar_id, RosPendingFrame(frame, rx.key, received, header=header))
            if outcome is not None:
                with svc.stats.lock:
                    svc.stats.dropped += 1
                if outcome == "refused" and not svc.stop.is_set() and svc.logs_limited.allow("refused"):
                    log_event(
                        logger, logging.WARNING, "dropped", "too many sonars pending", sonar=frame.sonar_id
                    )
        except Exception as exc:  # noqa: BLE001 - the callback must never raise into Zenoh
            svc.reject(f"unexpected error receiving a ROS frame: {exc!r}", "error", exc_info=True)

    def _frame(self, rx: Received) -> tuple[Frame, Header]:
        where = f"ROS {self.opts.input_topic}"
        if rx.error is not None:
            raise _Rejected("attachment", f"{where}: {rx.error}")
        if rx.type_hash not in self.hashes:
            raise _Rejected(
                "type_hash", f"{where}: type hash {rx.type_hash[:80]!r} is not {self.hashes[0]} (or Humble's)"
            )
        try:
            if self.opts.input_type == IMAGE:
                img = decode_image(rx.payload)
                header, image, geometry = img.header, img.image, self.opts.geometry
            else:
                polar = decode_sonar_image(rx.payload)
                header = polar.header
                image, geometry = projected_fan(polar.samples, polar.beam_directions, polar.ranges)
        except (SourceError, ImageError) as exc:
            raise _Rejected("message", f"{where}: {exc}") from None
        with self._lock:
            seq = next(self._seq)
        # A stamp before the epoch (a sender's clock not set) cannot travel in a native Frame (u64):
        # the native side takes the receive time; the ROS answer still echoes the input's header.
        stamp = header.stamp_ns if header.stamp_ns >= 0 else time.time_ns()
        return Frame(seq, stamp, self.opts.sonar_id, image, geometry), header

    # ------------------------------------------------------------------ worker thread

    def answer(self, item: PendingFrame, pset: ProposalSet) -> bool:
        """Publish the Detection2DArray of ``pset`` if ``item`` came from ROS (True), else nothing (False)."""
        if not isinstance(item, RosPendingFrame) or item.header is None:
            return False
        cdr = encode_detections(item.header, pset.boxes, pset.scores, pset.range_m, pset.bearing_deg)
        self.output.put(cdr)
        return True

    # ------------------------------------------------------------------ main thread

    def counts(self) -> dict[str, Any]:
        """``{'ros_frames': N, 'ros_rejected': M, 'ros_rejected_<reason>': ...}`` for the log."""
        with self._lock:
            out: dict[str, Any] = {"ros_frames": self.frames, "ros_rejected": sum(self.rejects.values())}
            out.update({f"ros_rejected_{k}": v for k, v in sorted(self.rejects.items())})
        return out

    def close_input(self) -> None:
        """Stop receiving ROS frames (the subscriber and its token go; the publisher stays)."""
        self.input.close()

    def close(self) -> None:
        """Undeclare the endpoints and the node token (idempotent)."""
        self.node.close()
