"""``sonar-proposald``'s life: load the model, open the session (retrying), serve, stop within bounds.

SIGTERM/SIGINT set the Service's stop event; shutdown stops accepting frames, waits at most
``STOP_GRACE_S`` for the frames in hand, publishes a last Status and closes the session. The handlers
stay installed until shutdown ends, then the signals are ignored until the process has exited, so a
second signal during shutdown changes nothing (exit 0); a third cuts the wait for the frames in hand short.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from ...protocol import ProtocolError, frame_key, frames_wildcard
from ..engine import Engine, ProposalConfig
from ..errors import ModelError, SonarRuntimeError
from ..pool import EnginePool
from .app import Service
from .config import ServiceConfig, parse_config
from .demo import demo_loop
from .logs import log_event, setup_logging
from .notify import Notifier, StatusNotifying, Watchdog, watchdog_interval
from .ros import RosBridge, RosOptions

logger = logging.getLogger(__name__)
STOP_GRACE_S = 0.5  # how long shutdown waits for the frames in hand before dropping them
RETRY_LOG_EVERY = 30  # while the session cannot open: log the 1st attempt, then every 30th
ROS_LOG_PERIOD_S = (
    30.0  # under --ros2: a "ros" status line with the counts, at most this often, if they changed
)


def zenoh_config(cfg: ServiceConfig) -> Any:
    """The session's ``zenoh.Config``: the flags plus the service's reconnection back-off."""
    from ...protocol.session import DEFAULT_CONNECT_RETRY, config_from_args

    return config_from_args(cfg, DEFAULT_CONNECT_RETRY)


def open_session_retrying(cfg: ServiceConfig, stop: threading.Event) -> Any:
    """Open the Zenoh session, trying again every second until it opens (returned) or ``stop`` (None)."""
    import zenoh

    zenoh.try_init_log_from_env()  # Zenoh's own log (stderr, plain text) only if RUST_LOG is set
    attempt = 0
    while not stop.is_set():
        try:
            return zenoh.open(zenoh_config(cfg))
        except zenoh.ZError as exc:  # e.g. a client that cannot reach its router yet
            attempt += 1
            if attempt == 1 or attempt % RETRY_LOG_EVERY == 0:
                msg = "cannot open the Zenoh session; retrying"
                log_event(logger, logging.WARNING, "link", msg, error=str(exc), n=attempt)
            stop.wait(1.0)
    return None


def _link_state(session: Any) -> tuple[int, int]:
    try:
        return len(list(session.info.routers_zid())), len(list(session.info.peers_zid()))
    except Exception:  # noqa: BLE001 - only logged; a closed session reads as (-1, -1)
        return -1, -1


def install_signal_handlers(svc: Service) -> None:
    """SIGTERM/SIGINT stop ``svc``; from the third on, shutdown also stops waiting for the frames in hand.

    The handlers are not restored when serving ends (:func:`run` then ignores the signals): a signal
    arriving while the session closes or the interpreter exits must not turn into KeyboardInterrupt
    (exit 130) or a default SIGTERM death.
    """
    received = [0]

    def on_signal(signum: int, frame: Any) -> None:
        received[0] += 1
        svc.stop.set()
        if received[0] >= 3:
            svc.hurry.set()

    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, on_signal)


def run(svc: Service) -> int:
    """Serve until SIGTERM/SIGINT (or ``--max-frames``); returns the exit status (0)."""
    from ...protocol.client import ProposalPublisher, StatusPublisher

    cfg = svc.cfg
    install_signal_handlers(svc)
    try:
        session = open_session_retrying(cfg, svc.stop)
        if session is None:
            log_event(logger, logging.INFO, "stop", "stopped before the Zenoh session opened")
            return 0
        proposals = ProposalPublisher(session, cfg.prefix, svc.service_id)  # attachment: who answered
        notifier, interval = Notifier.from_env(), watchdog_interval()  # systemd (notify.py)
        watchdog = Watchdog(notifier, svc.heartbeat, interval) if notifier.enabled and interval else None
        statuses = StatusNotifying(StatusPublisher(session, cfg.prefix), notifier, watchdog)
        share = start_sharing(svc, session)
        workers = [
            threading.Thread(
                target=svc.worker, args=(proposals, e), name=f"proposald-worker-{i}", daemon=True
            )
            for i, e in enumerate(svc.engines)
        ]
        for w in workers:
            w.start()
        keys = [frame_key(s, cfg.prefix) for s in cfg.sonars] or [frames_wildcard(cfg.prefix)]
        subs = [session.declare_subscriber(k, svc.on_sample) for k in keys]
        ros = start_ros(svc, session)
        demo = None
        if cfg.demo:
            demo = threading.Thread(
                target=demo_loop,
                args=(session, cfg.prefix, cfg.demo_rate, svc.stop),
                name="proposald-demo",
                daemon=True,
            )
            demo.start()
        msg = f"serving {', '.join(keys)} with model {svc.model_id}"
        log_event(
            logger,
            logging.INFO,
            "start",
            msg,
            service=svc.service_id,
            model=svc.model_id,
            workers=len(svc.engines),
            precision=svc.engines[0].info.precision,
            zid=str(session.zid()),
        )
        notifier.ready(msg)
        if watchdog is not None:
            watchdog.start()
        status_loop(svc, session, statuses)
        notifier.stopping()
        if watchdog is not None:
            watchdog.stop()  # systemd stops watching once the unit stops
        return shutdown(svc, session, subs + share, workers, statuses, proposals, demo, ros)
    finally:
        svc.stop.set()  # however run ends, the demo thread stops (the workers are daemon threads)
        # Served: from here the process only exits. Python's finalization (with Zenoh's threads, 0.1 s and
        # more) resets a Python-level handler to the default, so a late SIGINT would end it with 130;
        # an ignored signal is left ignored.
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, signal.SIG_IGN)


def start_sharing(svc: Service, session: Any) -> list[Any]:
    """Under ``--share``: declare this service's liveliness token and follow the others' (history
    included); returns the token and the subscriber, for shutdown to undeclare. Else ``[]``."""
    import zenoh

    from ...protocol.keys import service_id_from_share_key, share_token_key, share_wildcard

    sharing, prefix = svc.sharing, svc.cfg.prefix
    if sharing is None:
        return []

    def on_token(sample: Any) -> None:
        try:
            other = service_id_from_share_key(str(sample.key_expr), prefix)
        except ValueError:
            return
        if sharing.update(other, sample.kind == zenoh.SampleKind.PUT):
            live = sharing.live()
            msg = f"sharing sonars among {len(live)} live services"
            log_event(logger, logging.INFO, "share", msg, n=len(live), services=",".join(live))

    token = session.liveliness().declare_token(share_token_key(svc.service_id, prefix))
    sub = session.liveliness().declare_subscriber(share_wildcard(prefix), on_token, history=True)
    return [sub, token]


def status_loop(svc: Service, session: Any, statuses: Any) -> None:
    """Publish Status now and every ``status_period`` s until stopped; log changes of the Zenoh links."""
    period = svc.cfg.status_period
    link = _link_state(session)
    svc.publish_status(statuses)
    next_status = time.monotonic() + period
    ros_logged: dict[str, Any] = {}
    next_ros_log = time.monotonic() + min(period, ROS_LOG_PERIOD_S)
    while not svc.stop.wait(max(0.0, min(next_status - time.monotonic(), period))):
        if time.monotonic() < next_status:
            continue
        svc.publish_status(statuses)
        if svc.ros is not None and time.monotonic() >= next_ros_log:
            counts = svc.ros.counts()
            if counts != ros_logged:
                log_event(logger, logging.INFO, "ros", "ROS 2 frames counted", **counts)
                ros_logged = counts
            next_ros_log = time.monotonic() + ROS_LOG_PERIOD_S
        next_status += period
        if next_status < time.monotonic():
            next_status = time.monotonic() + period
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


def shutdown(
    svc: Service,
    session: Any,
    subs: list[Any],
    workers: list[threading.Thread],
    statuses: Any,
    proposals: Any,
    demo: threading.Thread | None,
    ros: RosBridge | None = None,
) -> int:
    """Stop accepting, finish (or drop) the frames in hand, publish a last Status, close the session."""
    import zenoh

    for sub in subs:
        try:
            sub.undeclare()
        except zenoh.ZError:  # already gone with the session
            pass
    if ros is not None:
        ros.close_input()
    pending = svc.slots.close()
    deadline = time.monotonic() + STOP_GRACE_S
    for w in workers:
        while w.is_alive() and not svc.hurry.is_set() and time.monotonic() < deadline:
            w.join(0.02)
    if any(w.is_alive() for w in workers):
        pending += svc.abandon()
    with svc.stats.lock:
        svc.stats.dropped += pending
    if demo is not None:
        demo.join(0.2)
    st = svc.publish_status(statuses)
    proposals.close()
    statuses.close()
    if ros is not None:
        ros.close()
        log_event(logger, logging.INFO, "ros", "ROS 2 node closed", **ros.counts())
    time.sleep(0.05)  # let the last Status leave before the session goes
    session.close()
    counts = {f: getattr(st, f) for f in ("frames_in", "processed", "dropped", "rejected")}
    skipped = svc.stats.skipped if svc.sharing is not None else None
    log_event(logger, logging.INFO, "stop", "stopped", **counts, skipped=skipped)
    return 0


def start_ros(svc: Service, session: Any) -> RosBridge | None:
    """--ros2: declare the ROS node, its subscriber and publisher (runtime/service/ros.py); else None."""
    if not svc.cfg.ros2:
        return None
    ros = RosBridge(svc, session, RosOptions.from_config(svc.cfg))
    svc.ros = ros
    log_event(logger, logging.INFO, "ros", ros.describe(), token=ros.node.token)
    return ros


def load_engines(cfg: ServiceConfig) -> list[Engine]:
    """One engine per worker (``--threads``, runtime/pool.py), the first tried by one test inference;
    ModelError (one line) if the model is unusable."""
    engines = EnginePool(cfg.model, workers=cfg.threads, precision=cfg.precision).engines
    engine = engines[0]
    try:
        h, w = engine.min_size()
        engine.propose(np.zeros((h, w), np.uint8), ProposalConfig(top_k=1))
    except Exception as exc:  # noqa: BLE001 - a model that loads but cannot run is incompatible
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ModelError(f"{engine.info.path}: test inference failed ({first[:200]})") from None
    return engines


def main(argv: list[str] | None = None) -> int:
    import zenoh

    try:
        cfg = parse_config(argv)
    except SonarRuntimeError as exc:  # a bad --config-file (argparse itself exits 2 on bad flags)
        print(f"sonar-proposald: error: {exc}", file=sys.stderr)
        return 2
    setup_logging(cfg.log_format, cfg.log_level)
    try:
        zenoh_config(cfg)  # reject a bad --cfg / --config before anything else
    except (ProtocolError, zenoh.ZError, OSError) as exc:
        print(f"sonar-proposald: error: bad Zenoh configuration: {exc}", file=sys.stderr)
        return 2
    try:
        if cfg.ros2:
            RosOptions.from_config(cfg)  # a bad $ROS_DOMAIN_ID or a missing ros2 extra: one line, exit 2
        svc = Service(cfg, load_engines(cfg))
    except SonarRuntimeError as exc:
        print(f"sonar-proposald: error: {exc}", file=sys.stderr)
        return 2
    return run(svc)


if __name__ == "__main__":
    sys.exit(main())
