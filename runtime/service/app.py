"""The Service of ``sonar-proposald``: receive (Zenoh callback threads), workers (engines), Status.

Zenoh's callback threads only decode a sample (``protocol.client.decode_sample``) and put it in its
sonar's slot (latest frame wins); ``--threads N`` worker threads, each with its own engine (one
onnxruntime thread, runtime/pool.py says why), take frames and publish ProposalSets, a sonar's answers
in the order its frames were taken (slots.InHand); the main thread (:mod:`.main`) publishes Status
every ``--status-period`` seconds.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from ...protocol import MAX_PROPOSALS, MAX_STRING, DecodeError, ProposalSet, Status, sonar_id_from_key
from ..engine import Engine
from ..errors import ImageError
from ..normalize import IntensityStream
from .checks import frame_problem
from .config import ServiceConfig
from .logs import KindLimiter, log_event
from .notify import HEARTBEAT_S, Heartbeat
from .share import Sharing
from .slots import LatestSlots, PendingFrame, Stats

logger = logging.getLogger(__name__)
LOG_BURST = 10  # lines of one kind of warning logged per LOG_WINDOW_S; the rest are counted and summarised
LOG_WINDOW_S = 10.0
MAX_STREAMS = 64  # sonars whose intensity streams are kept (a stream: 16 frames' two floats)
LOG_KINDS = {  # limiter kind -> (log event, what the summary line counts)
    "malformed": ("rejected", "malformed frames"),
    "unusable": ("rejected", "unusable frames (NaN/inf pixels, geometry)"),
    "error": ("rejected", "frames whose processing failed"),
    "refused": ("dropped", "frames refused: too many sonars pending"),
}


@dataclass(frozen=True)
class Failed:
    """A frame whose processing failed: the reject's message, its LOG_KINDS kind, the unexpected error."""

    message: str
    kind: str
    exc: BaseException | None = None


class Publisher(Protocol):
    def publish(self, msg: Any) -> None: ...


def clip_text(text: str, limit: int = MAX_STRING) -> str:
    """``text`` cut to at most ``limit`` UTF-8 bytes, never inside a character."""
    raw = text.encode("utf-8", "replace")
    return text if len(raw) <= limit else raw[:limit].decode("utf-8", "ignore")


class Service:
    def __init__(self, cfg: ServiceConfig, engines: Engine | Sequence[Engine]):
        """``engines``: one per worker (``--threads``); the first one's model and defaults serve all."""
        self.engines = list(engines) if isinstance(engines, Sequence) else [engines]
        if not self.engines:
            raise ValueError("Service needs at least one engine")
        self.cfg, self.engine = cfg, self.engines[0]
        engine = self.engine
        self.service_id = cfg.effective_service_id
        self.model_id = clip_text(engine.model_id)
        top_k = cfg.top_k if cfg.top_k is not None or cfg.threshold is None else MAX_PROPOSALS
        self.proposal_config = engine.default_config(
            top_k=top_k,
            threshold=cfg.threshold,
            nms_iou=cfg.nms,
            pre_nms=cfg.pre_nms,
            rescore=cfg.rescore,
            max_side=cfg.max_side,
            min_side=cfg.min_side,
            fan_only=cfg.fan_only,
        )
        self.stats = Stats()
        ordered = engine.stream().ordered  # a stream normalisation: a frame takes its turn as taken
        self.slots = LatestSlots(on_take=self._stream_turn if ordered else None)
        self.logs_limited = KindLimiter(LOG_BURST, LOG_WINDOW_S)
        self.sharing = Sharing(self.service_id) if cfg.share else None
        self.stop = threading.Event()
        self.hurry = threading.Event()  # a third signal: shutdown stops waiting for the frames in hand
        self.started = time.monotonic()
        self.publish_lock = threading.Lock()  # one answer published (and counted) at a time
        self.ros: Any = None  # the RosBridge under --ros2 (set by main.run): answers frames from ROS
        self.heartbeat = Heartbeat()  # the workers' liveness, for systemd's watchdog (notify.py)
        # each sonar's intensity stream (runtime/normalize.py), the least recently seen forgotten
        self.streams: OrderedDict[str, IntensityStream] = OrderedDict()
        self.streams_lock = threading.Lock()

    # ------------------------------------------------------------------ zenoh side (callback threads)

    def on_sample(self, sample: Any) -> None:
        """Zenoh callback: skip other services' sonars, else :meth:`receive`. Never raises, never blocks long."""
        import zenoh

        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            key = str(sample.key_expr)
            if self.skips(key):
                return
            self.receive(key, sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - the callback must never raise into Zenoh
            self.reject(f"unexpected error receiving a frame: {exc!r}", "error", exc_info=True)

    def skips(self, key: str) -> bool:
        """True (and counted in ``stats.skipped``) if, under ``--share``, another live service owns the sonar."""
        if self.sharing is None or (sonar := self._sonar_of(key)) is None or self.sharing.owns(sonar):
            return False
        with self.stats.lock:
            self.stats.skipped += 1
        return True

    def receive(self, key: str, payload: bytes) -> str:
        """Count, decode and check one frame sample, then put it in its sonar's slot.

        Returns what became of it: ``"queued"``, ``"rejected"`` (malformed or unusable: counted and
        logged now, it never takes a slot), ``"replaced"`` (queued, overtaking an older frame, which
        is counted as dropped) or ``"refused"`` (dropped: too many sonars pending).
        """
        from ...protocol.client import decode_sample

        received = time.monotonic_ns()
        with self.stats.lock:
            self.stats.frames_in += 1
        try:
            frame = decode_sample("frame", key, payload, self.cfg.prefix)
        except DecodeError as exc:
            self.reject(f"malformed frame on {key}: {exc}", "malformed", key=key, sonar=self._sonar_of(key))
            return "rejected"
        if problem := frame_problem(frame):
            msg = f"bad frame {frame.sonar_id}#{frame.seq}: {problem}"
            self.reject(msg, "unusable", key=key, sonar=frame.sonar_id, seq=frame.seq)
            return "rejected"
        outcome = self.slots.put(frame.sonar_id, PendingFrame(frame, key, received))
        if outcome is None:
            return "queued"
        with self.stats.lock:
            self.stats.dropped += 1
        if outcome == "refused" and not self.stop.is_set() and self.logs_limited.allow("refused"):
            log_event(logger, logging.WARNING, "dropped", "too many sonars pending", sonar=frame.sonar_id)
        return outcome

    def _sonar_of(self, key: str) -> str | None:
        try:
            return sonar_id_from_key(key, self.cfg.prefix)
        except ValueError:
            return None

    def reject(
        self, message: str, kind: str = "error", exc_info: bool | BaseException = False, **fields: Any
    ) -> None:
        """Count a rejected frame; log it unless ``kind`` (a key of :data:`LOG_KINDS`) is over its rate."""
        with self.stats.lock:
            self.stats.rejected += 1
            self.stats.last_error = clip_text(message)
        if self.logs_limited.allow(kind):
            level = logging.ERROR if exc_info else logging.WARNING
            log_event(logger, level, "rejected", message, exc_info=exc_info, error=message, **fields)

    # ------------------------------------------------------------------ worker threads

    def worker(self, publisher: Publisher, engine: Engine | None = None) -> None:
        """Take frames and answer them with ``engine`` (default: the first) until stopped or closed."""
        limit = self.cfg.max_frames
        while limit is None or self.stats.processed < limit:
            self.heartbeat.beat()  # alive: it has taken a frame, or waited HEARTBEAT_S for one (notify.py)
            item = self.slots.take(HEARTBEAT_S)  # in hand (slots.InHand) before shutdown can close the slots
            if item is None:
                if self.slots.closed:
                    return
                continue
            try:
                self.process(item, publisher, engine)
            except Exception as exc:  # noqa: BLE001 - e.g. stdout closed under --demo; keep serving
                log_event(logger, logging.ERROR, "error", "worker error", exc_info=True, error=repr(exc))

    def abandon(self) -> int:
        """Shutdown gives up on the frames in hand: none of them is published or counted from now on;
        returns how many there were (the caller counts them as dropped)."""
        return self.slots.in_hand.abandon()

    def process(self, item: PendingFrame, publisher: Publisher, engine: Engine | None = None) -> None:
        """Propose for one frame taken from the slots, then, in its sonar's turn, publish the answer or
        count the reject; the frame leaves the hand either way, then the published answer is logged."""
        outcome = self._propose(item, engine or self.engine)  # never raises: a failure is a Failed
        with self.slots.in_hand.answering(item) as wanted:
            if not wanted:  # shutdown abandoned it: counted as dropped there
                return
            processed = self._settle(item, outcome, publisher)
        if processed is not None and isinstance(outcome, ProposalSet):
            self._report(item, outcome, processed)

    def _propose(self, item: PendingFrame, engine: Engine) -> ProposalSet | Failed:
        """The frame's ProposalSet, or why it failed (for :meth:`reject`, once it is the frame's turn)."""
        f = item.frame
        t0 = time.monotonic_ns()
        try:
            stream = item.stream_turn or self.stream(f.sonar_id)
            props = engine.propose(f.image, self.proposal_config, f.geometry, stream=stream)
            boxes, scores = props.boxes[:MAX_PROPOSALS], props.scores[:MAX_PROPOSALS]
            rng, bearing = f.geometry.boxes_range_bearing(boxes) if f.geometry is not None else (None, None)
            ns = time.monotonic_ns() - t0
            return ProposalSet(f.seq, f.stamp_ns, f.sonar_id, self.model_id, ns, boxes, scores, rng, bearing)
        except ImageError as exc:
            return Failed(f"bad frame {f.sonar_id}#{f.seq}: {exc}", "unusable")
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the service
            return Failed(f"error processing {f.sonar_id}#{f.seq}: {exc!r}", "error", exc)
        finally:
            if item.stream_turn is not None:
                item.stream_turn.close()  # the sonar's later frames go on, whatever became of this one

    def _stream_turn(self, item: PendingFrame) -> None:
        """LatestSlots' ``on_take``: the frame's turn in its sonar's stream, in the order of taking."""
        item.stream_turn = self.stream(item.frame.sonar_id).turn()

    def stream(self, sonar: str) -> IntensityStream:
        """``sonar``'s intensity stream: the frames of one sonar, in the order they are taken (each
        takes its turn as it is taken, so with several workers a frame's window holds exactly the
        frames taken before it). At most MAX_STREAMS sonars are remembered, the least recently seen
        forgotten."""
        with self.streams_lock:
            s = self.streams.get(sonar)
            if s is None:
                s = self.streams[sonar] = self.engine.stream()
                if len(self.streams) > MAX_STREAMS:
                    self.streams.popitem(last=False)
            self.streams.move_to_end(sonar)
            return s

    def _settle(self, item: PendingFrame, outcome: ProposalSet | Failed, publisher: Publisher) -> int | None:
        """Publish and count the answer, or count the reject; returns the processed count once published."""
        f = item.frame
        fields = {"sonar": f.sonar_id, "seq": f.seq, "key": item.key}
        with self.publish_lock:
            limit = self.cfg.max_frames
            if limit is not None and self.stats.processed >= limit:  # another worker answered the last
                with self.stats.lock:
                    self.stats.dropped += 1
                return None
            if isinstance(outcome, Failed):
                exc_info = outcome.exc if outcome.exc is not None else False
                self.reject(outcome.message, outcome.kind, exc_info=exc_info, **fields)
                return None
            try:
                publisher.publish(outcome)
            except Exception as exc:  # noqa: BLE001 - EncodeError (e.g. a NaN score) or a Zenoh error
                self.reject(
                    f"cannot publish proposals for {f.sonar_id}#{f.seq}: {exc!r}", "error", True, **fields
                )
                return None
            self._answer_ros(item, outcome, fields)
            latency_ms = (time.monotonic_ns() - item.received_ns) / 1e6
            with self.stats.lock:
                self.stats.processed += 1
                self.stats.latencies.append(latency_ms)
                return self.stats.processed

    def _report(self, item: PendingFrame, pset: ProposalSet, processed: int) -> None:
        """The published answer's DEBUG line (and --demo's stdout line); ``--max-frames`` reached: stop."""
        f = item.frame
        ms, n = pset.processing_ns / 1e6, len(pset.scores)
        fields = {"sonar": f.sonar_id, "seq": f.seq, "key": item.key}
        log_event(logger, logging.DEBUG, "proposals", "published proposals", n=n, ms=round(ms, 2), **fields)
        if self.cfg.demo:
            top = f"{float(pset.scores[0]):.3f}" if n else "-"
            print(f"{f.sonar_id} seq={f.seq} proposals={n} top={top} {ms:.1f} ms", flush=True)
        limit = self.cfg.max_frames
        if limit is not None and processed >= limit:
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
        for kind, n in sorted(self.logs_limited.take_held().items()):
            event, what = LOG_KINDS.get(kind, ("rejected", kind))
            log_event(logger, logging.WARNING, event, f"{n} more {what} not logged", n=n, kind=kind)
        return st
