"""The Service of ``sonar-proposald``: receive (Zenoh callback threads), worker (engine), Status.

Zenoh's callback threads only decode a sample (``protocol.client.decode_sample``) and put it in its
sonar's slot (latest frame wins); one worker thread runs the engine and publishes ProposalSets; the
main thread (:mod:`.main`) publishes Status every ``--status-period`` seconds.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol

from ...protocol import MAX_PROPOSALS, MAX_STRING, DecodeError, ProposalSet, Status, sonar_id_from_key
from ..engine import Engine
from ..errors import ImageError
from .config import ServiceConfig
from .logs import BurstLimiter, log_event
from .slots import LatestSlots, PendingFrame, Stats

logger = logging.getLogger(__name__)
REJECT_LOG_BURST = 20  # reject lines logged per status period; the rest are summarised


class Publisher(Protocol):
    def publish(self, msg: Any) -> None: ...


def clip_text(text: str, limit: int = MAX_STRING) -> str:
    """``text`` cut to at most ``limit`` UTF-8 bytes, never inside a character."""
    raw = text.encode("utf-8", "replace")
    return text if len(raw) <= limit else raw[:limit].decode("utf-8", "ignore")


class Service:
    def __init__(self, cfg: ServiceConfig, engine: Engine):
        self.cfg, self.engine = cfg, engine
        self.service_id = cfg.effective_service_id
        self.model_id = clip_text(engine.model_id)
        top_k = cfg.top_k if cfg.top_k is not None or cfg.threshold is None else MAX_PROPOSALS
        self.proposal_config = engine.default_config(
            top_k=top_k, threshold=cfg.threshold, nms_iou=cfg.nms, pre_nms=cfg.pre_nms, rescore=cfg.rescore
        )
        self.stats = Stats()
        self.slots = LatestSlots()
        self.rejects_logged = BurstLimiter(REJECT_LOG_BURST)
        self.stop = threading.Event()
        self.started = time.monotonic()
        self.publish_lock = threading.Lock()
        self.in_hand = False  # the worker holds a frame (guarded by publish_lock)
        self.abandoned = False  # shutdown gave up on the frame in hand: do not publish it
        self.ros: Any = None  # the RosBridge under --ros2 (set by main.run): answers frames from ROS

    # ------------------------------------------------------------------ zenoh side (callback threads)

    def on_sample(self, sample: Any) -> None:
        """Zenoh callback: decode, validate the key, hand the frame over. Never raises, never blocks long."""
        import zenoh

        from ...protocol.client import decode_sample

        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            received = time.monotonic_ns()
            key = str(sample.key_expr)
            with self.stats.lock:
                self.stats.frames_in += 1
            try:
                frame = decode_sample("frame", key, sample.payload.to_bytes(), self.cfg.prefix)
            except DecodeError as exc:
                self.reject(f"malformed frame on {key}: {exc}", key=key, sonar=self._sonar_of(key))
                return
            outcome = self.slots.put(frame.sonar_id, PendingFrame(frame, key, received))
            if outcome is not None:
                with self.stats.lock:
                    self.stats.dropped += 1
                if outcome == "refused" and not self.stop.is_set():
                    log_event(
                        logger, logging.WARNING, "dropped", "too many sonars pending", sonar=frame.sonar_id
                    )
        except Exception as exc:  # noqa: BLE001 - the callback must never raise into Zenoh
            self.reject(f"unexpected error receiving a frame: {exc!r}", exc_info=True)

    def _sonar_of(self, key: str) -> str | None:
        try:
            return sonar_id_from_key(key, self.cfg.prefix)
        except ValueError:
            return None

    def reject(self, message: str, exc_info: bool = False, **fields: Any) -> None:
        with self.stats.lock:
            self.stats.rejected += 1
            self.stats.last_error = clip_text(message)
        if self.rejects_logged.allow():
            level = logging.ERROR if exc_info else logging.WARNING
            log_event(logger, level, "rejected", message, exc_info=exc_info, error=message, **fields)

    # ------------------------------------------------------------------ worker thread

    def worker(self, publisher: Publisher) -> None:
        limit = self.cfg.max_frames
        while limit is None or self.stats.processed < limit:
            item = self.slots.take()
            if item is None:
                return
            with self.publish_lock:
                self.in_hand = True
            try:
                self.process(item, publisher)
            except Exception as exc:  # noqa: BLE001 - e.g. stdout closed under --demo; keep serving
                log_event(logger, logging.ERROR, "error", "worker error", exc_info=True, error=repr(exc))
            finally:
                with self.publish_lock:
                    self.in_hand = False

    def _settle_rejected(self, message: str, exc_info: bool = False, **fields: Any) -> None:
        """Count the frame in hand as rejected, unless shutdown already counted it as dropped."""
        with self.publish_lock:
            if self.abandoned:
                return
            self.in_hand = False
            self.reject(message, exc_info=exc_info, **fields)

    def process(self, item: PendingFrame, publisher: Publisher) -> None:
        f = item.frame
        fields = {"sonar": f.sonar_id, "seq": f.seq, "key": item.key}
        t0 = time.monotonic_ns()
        try:
            props = self.engine.propose(f.image, self.proposal_config)
            boxes, scores = props.boxes[:MAX_PROPOSALS], props.scores[:MAX_PROPOSALS]
            rng, bearing = f.geometry.boxes_range_bearing(boxes) if f.geometry is not None else (None, None)
            ns = time.monotonic_ns() - t0
            pset = ProposalSet(f.seq, f.stamp_ns, f.sonar_id, self.model_id, ns, boxes, scores, rng, bearing)
        except ImageError as exc:
            return self._settle_rejected(f"bad frame {f.sonar_id}#{f.seq}: {exc}", **fields)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the service
            msg = f"error processing {f.sonar_id}#{f.seq}: {exc!r}"
            return self._settle_rejected(msg, exc_info=True, **fields)
        with self.publish_lock:
            if self.abandoned:  # shutdown gave up on this frame and counted it as dropped
                return
            self.in_hand = False
            try:
                publisher.publish(pset)
            except Exception as exc:  # noqa: BLE001 - EncodeError (e.g. a NaN score) or a Zenoh error
                msg = f"cannot publish proposals for {f.sonar_id}#{f.seq}: {exc!r}"
                return self.reject(msg, exc_info=True, **fields)
            self._answer_ros(item, pset, fields)
            latency_ms = (time.monotonic_ns() - item.received_ns) / 1e6
            with self.stats.lock:
                self.stats.processed += 1
                self.stats.latencies.append(latency_ms)
                processed = self.stats.processed
        ms, n = ns / 1e6, len(scores)
        log_event(logger, logging.DEBUG, "proposals", "published proposals", n=n, ms=round(ms, 2), **fields)
        if self.cfg.demo:
            top = f"{float(scores[0]):.3f}" if n else "-"
            print(f"{f.sonar_id} seq={f.seq} proposals={n} top={top} {ms:.1f} ms", flush=True)
        if self.cfg.max_frames is not None and processed >= self.cfg.max_frames:
            self.stop.set()

    def _answer_ros(self, item: PendingFrame, pset: ProposalSet, fields: dict[str, Any]) -> None:
        """--ros2: also publish the Detection2DArray of a frame that came from ROS (runtime/service/ros.py).
        The native answer is out, so a failure here is logged, not counted as a reject."""
        if self.ros is None:
            return
        try:
            self.ros.answer(item, pset)
        except Exception as exc:  # noqa: BLE001 - e.g. a Zenoh error; the native answer went out
            msg = "cannot publish the ROS Detection2DArray"
            log_event(logger, logging.ERROR, "error", msg, exc_info=True, error=repr(exc), **fields)

    # ------------------------------------------------------------------ status (main thread)

    def status(self) -> Status:
        p50, p90, p99 = self.stats.percentiles()
        s = self.stats
        with s.lock:
            counters = (s.frames_in, s.processed, s.dropped, s.rejected)
            last_error = s.last_error
        return Status(
            self.service_id,
            self.model_id,
            time.monotonic() - self.started,
            *counters,
            last_error=last_error,
            latency_p50_ms=p50,
            latency_p90_ms=p90,
            latency_p99_ms=p99,
            stamp_ns=time.time_ns(),
        )

    def publish_status(self, publisher: Publisher) -> Status:
        st = self.status()
        try:
            publisher.publish(st)
        except Exception as exc:  # noqa: BLE001 - a Zenoh error must not stop the status loop
            log_event(logger, logging.WARNING, "status", "cannot publish Status", error=repr(exc))
        if suppressed := self.rejects_logged.reset():
            msg = f"{suppressed} more rejected frames not logged"
            log_event(logger, logging.WARNING, "rejected", msg, n=suppressed)
        return st
