"""``sonar-proposald``: the proposal service. Frames in over Zenoh, ranked proposals and Status out.

Threads: Zenoh's callback threads only decode a sample and put it in a per-sonar slot (latest frame
wins: an unprocessed older frame of the same sonar is replaced and counted as dropped); one worker
thread runs the engine and publishes ProposalSets; the main thread publishes Status every
``--status-period`` seconds and handles SIGTERM/SIGINT. See docs/SERVICE.md.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time

import numpy as np

from ..protocol import (
    MAX_PROPOSALS,
    DecodeError,
    ProposalSet,
    Status,
    decode_frame,
    frame_key,
    frames_wildcard,
    sonar_id_from_key,
)
from .engine import Engine, ProposalConfig
from .errors import ImageError, ModelError
from .service_config import ServiceConfig, log_event, parse_config, setup_logging, zenoh_config_of
from .service_state import LatestSlots, PendingFrame, Stats, clip_text, demo_loop

logger = logging.getLogger(__name__)
REJECT_LOG_BURST = 20  # reject lines logged per status period; the rest are summarised
STOP_GRACE_S = 0.5  # how long shutdown waits for the frame in hand before dropping it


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
        self.stop = threading.Event()
        self.started = time.monotonic()
        self._publish_lock = threading.Lock()
        self._in_hand = False  # the worker holds a frame (guarded by _publish_lock)
        self._abandoned = False  # shutdown gave up on the frame in hand: do not publish it
        self.session = None
        self._subs: list = []

    # ------------------------------------------------------------------ zenoh side (callback threads)

    def on_sample(self, sample) -> None:
        """Zenoh callback: decode, validate the key, hand the frame over. Never raises, never blocks long."""
        import zenoh

        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            received = time.monotonic_ns()
            key = str(sample.key_expr)
            with self.stats.lock:
                self.stats.frames_in += 1
            try:
                key_sonar = sonar_id_from_key(key, self.cfg.prefix)
            except ValueError:
                key_sonar = None
            try:
                frame = decode_frame(sample.payload.to_bytes())
                if frame.sonar_id != key_sonar:
                    raise DecodeError(f"sonar id {frame.sonar_id!r} in the payload differs from the key's")
            except DecodeError as exc:
                self.reject(f"malformed frame on {key}: {exc}", key=key, sonar=key_sonar)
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

    def reject(self, message: str, exc_info: bool = False, **fields) -> None:
        with self.stats.lock:
            self.stats.rejected += 1
            self.stats.last_error = clip_text(message)
            log_it = self.stats.reject_logged < REJECT_LOG_BURST
            if log_it:
                self.stats.reject_logged += 1
            else:
                self.stats.reject_suppressed += 1
        if log_it:
            level = logging.ERROR if exc_info else logging.WARNING
            log_event(logger, level, "rejected", message, exc_info=exc_info, error=message, **fields)

    # ------------------------------------------------------------------ worker thread

    def worker(self, publisher) -> None:
        limit = self.cfg.max_frames
        while limit is None or self.stats.processed < limit:
            item = self.slots.take()
            if item is None:
                return
            with self._publish_lock:
                self._in_hand = True
            try:
                self.process(item, publisher)
            except Exception as exc:  # noqa: BLE001 - e.g. stdout closed under --demo; keep serving
                log_event(logger, logging.ERROR, "error", "worker error", exc_info=True, error=repr(exc))
            finally:
                with self._publish_lock:
                    self._in_hand = False

    def _settle_rejected(self, message: str, exc_info: bool = False, **fields) -> None:
        """Count the frame in hand as rejected, unless shutdown already counted it as dropped."""
        with self._publish_lock:
            if self._abandoned:
                return
            self._in_hand = False
            self.reject(message, exc_info=exc_info, **fields)

    def process(self, item: PendingFrame, publisher) -> None:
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
        with self._publish_lock:
            if self._abandoned:  # shutdown gave up on this frame and counted it as dropped
                return
            self._in_hand = False
            try:
                publisher.publish(pset)
            except Exception as exc:  # noqa: BLE001 - EncodeError (e.g. a NaN score) or a Zenoh error
                msg = f"cannot publish proposals for {f.sonar_id}#{f.seq}: {exc!r}"
                return self.reject(msg, exc_info=True, **fields)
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

    def publish_status(self, publisher) -> Status:
        st = self.status()
        try:
            publisher.publish(st)
        except Exception as exc:  # noqa: BLE001
            log_event(logger, logging.WARNING, "status", "cannot publish Status", error=repr(exc))
        with self.stats.lock:
            suppressed, self.stats.reject_suppressed, self.stats.reject_logged = (
                self.stats.reject_suppressed,
                0,
                0,
            )
        if suppressed:
            log_event(
                logger,
                logging.WARNING,
                "rejected",
                f"{suppressed} more rejected frames not logged",
                n=suppressed,
            )
        return st


def open_session(cfg: ServiceConfig, stop: threading.Event):
    """Open the Zenoh session; a client that cannot reach a router yet retries until stopped."""
    import zenoh

    zenoh.try_init_log_from_env()  # Zenoh's own log (stderr, plain text) only if RUST_LOG is set
    conf_error = None
    attempt = 0
    while not stop.is_set():
        try:
            return zenoh.open(zenoh_config_of(cfg))
        except zenoh.ZError as exc:
            conf_error = exc
            attempt += 1
            if attempt == 1 or attempt % 30 == 0:
                log_event(
                    logger, logging.WARNING, "link", "cannot open the Zenoh session; retrying", error=str(exc)
                )
            stop.wait(1.0)
    raise ConnectionError(f"stopped before the Zenoh session opened ({conf_error})")


def _link_state(session) -> tuple[int, int]:
    try:
        return len(list(session.info.routers_zid())), len(list(session.info.peers_zid()))
    except Exception:  # noqa: BLE001
        return -1, -1


def run(cfg: ServiceConfig, engine: Engine) -> int:
    from ..protocol import ProposalPublisher, StatusPublisher

    svc = Service(cfg, engine)
    prev = {s: signal.signal(s, lambda *_: svc.stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            session = open_session(cfg, svc.stop)
        except ConnectionError as exc:
            log_event(logger, logging.INFO, "stop", "stopped before the Zenoh session opened", error=str(exc))
            return 0
        svc.session = session
        proposals, statuses = ProposalPublisher(session, cfg.prefix), StatusPublisher(session, cfg.prefix)
        worker = threading.Thread(target=svc.worker, args=(proposals,), name="proposald-worker", daemon=True)
        worker.start()
        keys = [frame_key(s, cfg.prefix) for s in cfg.sonars] or [frames_wildcard(cfg.prefix)]
        svc._subs = [session.declare_subscriber(k, svc.on_sample) for k in keys]
        demo = None
        if cfg.demo:
            demo = threading.Thread(
                target=demo_loop,
                args=(session, cfg.prefix, cfg.demo_rate, svc.stop),
                name="proposald-demo",
                daemon=True,
            )
            demo.start()
        log_event(
            logger,
            logging.INFO,
            "start",
            f"serving {', '.join(keys)} with model {svc.model_id}",
            service=svc.service_id,
            model=svc.model_id,
            zid=str(session.zid()),
        )
        link = _link_state(session)
        svc.publish_status(statuses)
        next_status = time.monotonic() + cfg.status_period
        while not svc.stop.wait(max(0.0, min(next_status - time.monotonic(), cfg.status_period))):
            if time.monotonic() >= next_status:
                svc.publish_status(statuses)
                next_status += cfg.status_period
                if next_status < time.monotonic():
                    next_status = time.monotonic() + cfg.status_period
                now_link = _link_state(session)
                if now_link != link:
                    log_event(
                        logger,
                        logging.INFO,
                        "link",
                        "Zenoh connections changed",
                        routers=now_link[0],
                        peers=now_link[1],
                    )
                    link = now_link
        return shutdown(svc, session, worker, statuses, proposals, demo)
    finally:
        for s, h in prev.items():
            signal.signal(s, h)


def shutdown(svc: Service, session, worker, statuses, proposals, demo) -> int:
    """Stop accepting, finish (or drop) the frame in hand, publish a last Status, close the session."""
    for sub in svc._subs:
        try:
            sub.undeclare()
        except Exception:  # noqa: BLE001
            pass
    pending = svc.slots.close()
    worker.join(STOP_GRACE_S)
    with svc._publish_lock:
        if worker.is_alive() and svc._in_hand:
            svc._abandoned = True
            pending += 1
    with svc.stats.lock:
        svc.stats.dropped += pending
    if demo is not None:
        demo.join(0.2)
    st = svc.publish_status(statuses)
    proposals.close()
    statuses.close()
    time.sleep(0.05)  # let the last Status leave before the session goes
    session.close()
    log_event(
        logger,
        logging.INFO,
        "stop",
        "stopped",
        frames_in=st.frames_in,
        processed=st.processed,
        dropped=st.dropped,
        rejected=st.rejected,
    )
    return 0


def load_engine(cfg: ServiceConfig) -> Engine:
    """Load the model and run one test inference; ModelError (one line) if it is unusable."""
    engine = Engine(cfg.model, threads=cfg.threads)
    try:
        h, w = engine.min_size()
        engine.propose(np.zeros((h, w), np.uint8), ProposalConfig(top_k=1))
    except Exception as exc:  # noqa: BLE001 - a model that loads but cannot run is incompatible
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ModelError(f"{engine.info.path}: test inference failed ({first[:200]})") from None
    return engine


def main(argv: list[str] | None = None) -> int:
    cfg = parse_config(argv)
    setup_logging(cfg.log_format, cfg.log_level)
    try:
        zenoh_config_of(cfg)  # reject a bad --cfg / --config before anything else
    except Exception as exc:  # noqa: BLE001 - ValueError or zenoh.ZError
        print(f"sonar-proposald: error: bad Zenoh configuration: {exc}", file=sys.stderr)
        return 2
    try:
        engine = load_engine(cfg)
    except (ModelError, ValueError) as exc:
        print(f"sonar-proposald: error: {exc}", file=sys.stderr)
        return 2
    return run(cfg, engine)


if __name__ == "__main__":
    sys.exit(main())
