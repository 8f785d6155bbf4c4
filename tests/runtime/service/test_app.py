"""Service.process and the reject path (runtime/service/app.py), driven without Zenoh."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry, Frame, encode_frame
from sonar_proposals.runtime.service.app import LOG_BURST, Service, clip_text
from sonar_proposals.runtime.service.checks import max_range_m
from sonar_proposals.runtime.service.config import ServiceConfig
from sonar_proposals.runtime.service.slots import PendingFrame


class _StubEngine:
    """Stands in for the Engine (not for Zenoh) to drive Service.process's error paths."""

    model_id = "stub-model"

    def __init__(self, outcome):
        self.outcome = outcome

    def default_config(self, **overrides):
        from sonar_proposals.runtime.engine import ProposalConfig

        return ProposalConfig(**{k: v for k, v in overrides.items() if v is not None})

    def stream(self):
        from sonar_proposals.runtime.normalize import IntensityStream

        return IntensityStream(1)

    def propose(self, image, config, geometry=None, stream=None):
        if isinstance(self.outcome, Exception):
            raise self.outcome
        return self.outcome


class _ListPublisher(list):
    publish = list.append


def test_process_counts_rejections_and_publishes(caplog):
    from sonar_proposals.runtime.engine import Proposals
    from sonar_proposals.runtime.errors import ImageError

    geom = FanGeometry(10.0, 50.0, 0.1)
    out = _ListPublisher()

    def taken(svc):  # a frame in hand, as a worker holds it
        svc.slots.put(
            "s1", PendingFrame(Frame(3, 99, "s1", np.zeros((20, 20), np.uint8), geom), "sonar/s1/frame", 0)
        )
        return svc.slots.take(0)

    for outcome in (RuntimeError("boom"), ImageError("frame contains NaN")):
        svc = Service(ServiceConfig(service_id="t"), _StubEngine(outcome))
        svc.process(taken(svc), out)
        assert svc.slots.in_hand.count() == 0
        assert svc.stats.rejected == 1 and svc.stats.processed == 0 and not out
        assert str(outcome) in svc.stats.last_error and "s1#3" in svc.stats.last_error
    assert "Traceback" in caplog.text and "boom" in caplog.text  # the unexpected one is logged with traceback
    boxes = np.array([[0, 0, 4, 4], [2, 2, 8, 6]], np.float32)
    svc = Service(
        ServiceConfig(service_id="t"), _StubEngine(Proposals(boxes, np.array([0.9, 0.5], np.float32)))
    )
    svc.process(taken(svc), out)
    assert svc.stats.processed == 1 and len(out) == 1 and svc.slots.in_hand.count() == 0
    p = out[0]
    assert (p.seq, p.stamp_ns, p.sonar_id, p.model_id) == (3, 99, "s1", "stub-model")
    np.testing.assert_allclose(p.range_m, geom.boxes_range_bearing(boxes)[0])


def test_reject_counts_all_logs_a_burst_per_kind_then_a_summary(caplog):
    svc = Service(ServiceConfig(service_id="t"), _StubEngine(RuntimeError("unused")))
    for i in range(LOG_BURST + 5):
        svc.reject(f"bad frame {i}", "malformed")
    svc.reject("another kind", "unusable")  # its own burst: logged
    assert svc.stats.rejected == LOG_BURST + 6 and svc.stats.last_error == "another kind"
    assert caplog.text.count("bad frame") == LOG_BURST and "another kind" in caplog.text
    out = _ListPublisher()
    st = svc.publish_status(out)
    assert out == [st] and st.rejected == 16 and st.service_id == "t" and st.model_id == "stub-model"
    assert "5 more malformed frames not logged" in caplog.text
    assert caplog.text.count("not logged") == 1


def _frame(image, geometry=None, seq=3, sonar="s1") -> bytes:
    return encode_frame(Frame(seq, 99, sonar, image, geometry))


def test_nan_pixels_are_rejected_on_receipt_never_dropped(caplog):
    svc = Service(ServiceConfig(service_id="t"), _StubEngine(RuntimeError("unused")))
    nan = np.zeros((20, 20), np.float32)
    nan[3, 4] = np.nan
    inf = np.zeros((20, 20), np.float32)
    inf[0, 0] = -np.inf
    good = np.zeros((20, 20), np.float32)
    key = "sonar/s1/frame"
    assert svc.receive(key, _frame(good, seq=1)) == "queued"
    assert svc.receive(key, _frame(nan, seq=2)) == "rejected"  # before the fix: it took the slot
    assert svc.receive(key, _frame(inf, seq=3)) == "rejected"
    s = svc.stats
    assert (s.frames_in, s.rejected, s.dropped) == (3, 2, 0) and "NaN or inf" in s.last_error
    assert "s1#3" in s.last_error and svc.slots.take(0).frame.seq == 1  # the good frame still waits
    assert svc.receive(key, _frame(good, seq=4)) == "queued"
    assert svc.receive(key, _frame(good, seq=5)) == "replaced" and s.dropped == 1
    assert svc.receive(key, b"garbage") == "rejected" and s.rejected == 3
    assert "Traceback" not in caplog.text


def test_geometry_whose_ranges_overflow_float32_is_rejected_on_receipt(caplog):
    from sonar_proposals.runtime.engine import Proposals

    boxes = np.array([[0, 0, 20, 20]], np.float32)
    svc = Service(ServiceConfig(service_id="t"), _StubEngine(Proposals(boxes, np.array([0.9], np.float32))))
    image = np.zeros((20, 20), np.uint8)
    # apex (10, 50), 0.1 m/px: farthest corner dx = 10 px, dy = 50 px -> hypot(1, 5) = 5.0990195 m
    assert max_range_m(Frame(0, 0, "s1", image, FanGeometry(10.0, 50.0, 0.1))) == pytest.approx(5.0990195)
    huge = FanGeometry(10.0, 50.0, 1e37)  # 50.99 px * 1e37 = 5.1e38 m > float32 max 3.4e38
    assert svc.receive("sonar/s1/frame", _frame(image, huge)) == "rejected"
    assert svc.stats.rejected == 1 and "unusable geometry" in svc.stats.last_error
    big = FanGeometry(10.0, 50.0, 6e36)  # 3.06e38 m: fits
    assert svc.receive("sonar/s1/frame", _frame(image, big, seq=4)) == "queued"
    out = _ListPublisher()
    svc.process(svc.slots.take(0), out)
    assert svc.stats.processed == 1 and svc.stats.rejected == 1 and np.isfinite(out[0].range_m).all()
    assert "Traceback" not in caplog.text


def test_clip_text_never_cuts_a_character():
    assert clip_text("abc", 3) == "abc" and clip_text("abcd", 3) == "abc"
    assert clip_text("aé", 2) == "a"  # é is 2 UTF-8 bytes: it does not fit after "a"
    assert len(clip_text("x" * 300).encode()) == 255


class _GatedEngine(_StubEngine):
    """Proposes after its frame's gate opens (seq -> Event; no gate: at once) and notes the finish order."""

    def __init__(self, gates, finished):
        from sonar_proposals.runtime.engine import Proposals

        super().__init__(Proposals(np.array([[0, 0, 4, 4]], np.float32), np.array([0.9], np.float32)))
        self.gates, self.finished = gates, finished

    def propose(self, image, config, geometry=None, stream=None):
        seq = int(image[0, 0])
        if seq in self.gates:
            assert self.gates[seq].wait(10)
        self.finished.append(seq)
        return super().propose(image, config)


def _two_workers(cfg, gates):
    import threading

    finished, out = [], _ListPublisher()
    svc = Service(cfg, [_GatedEngine(gates, finished), _GatedEngine(gates, finished)])
    workers = [threading.Thread(target=svc.worker, args=(out, e), daemon=True) for e in svc.engines]
    for w in workers:
        w.start()
    return svc, workers, finished, out


def _wait(predicate, what, timeout=10.0):
    import time

    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.005)


def _send(svc, sonar, seq):
    image = np.full((20, 20), seq, np.uint8)  # the gated engine reads its seq from the pixels
    assert svc.receive(f"sonar/{sonar}/frame", _frame(image, seq=seq, sonar=sonar)) == "queued"


def test_two_workers_answer_a_sonar_in_order_though_the_later_frame_finishes_first():
    import threading

    gate = threading.Event()
    svc, workers, finished, out = _two_workers(ServiceConfig(service_id="t", threads=2), {1: gate})
    _send(svc, "s1", 1)
    _wait(lambda: svc.slots.in_hand.count() == 1, "frame 1 taken")
    _send(svc, "s1", 2)  # taken by the other worker while frame 1 is in hand
    _wait(lambda: finished == [2], "frame 2 proposed")
    assert out == []  # frame 2 waits for frame 1's answer
    gate.set()
    _wait(lambda: len(out) == 2, "both answers")
    assert finished == [2, 1] and [p.seq for p in out] == [1, 2]
    assert (svc.stats.processed, svc.stats.dropped, svc.slots.in_hand.count()) == (2, 0, 0)
    svc.slots.close()
    for w in workers:
        w.join(5)
        assert not w.is_alive()


def test_abandon_drops_every_frame_in_hand_and_nothing_is_published_after():
    import threading

    gate = threading.Event()
    svc, workers, finished, out = _two_workers(ServiceConfig(service_id="t", threads=2), {1: gate})
    _send(svc, "s1", 1)
    _wait(lambda: svc.slots.in_hand.count() == 1, "frame 1 taken")
    _send(svc, "s1", 2)
    _wait(lambda: finished == [2], "frame 2 waiting for its turn")
    svc.slots.close()
    assert svc.abandon() == 2  # the slow frame and the one waiting behind it
    gate.set()  # the slow frame finishes after shutdown gave up on it
    for w in workers:
        w.join(5)
        assert not w.is_alive()
    assert finished == [2, 1]
    assert out == [] and svc.stats.processed == 0 and svc.stats.rejected == 0
    assert svc.slots.in_hand.count() == 0 and svc.abandon() == 0  # given up once


def test_max_frames_with_two_workers_publishes_exactly_that_many():
    import threading

    gate = threading.Event()
    cfg = ServiceConfig(service_id="t", threads=2, max_frames=1)
    svc, workers, finished, out = _two_workers(cfg, {1: gate, 2: gate})
    _send(svc, "a", 1)
    _send(svc, "b", 2)
    _wait(lambda: svc.slots.in_hand.count() == 2, "both frames taken")
    gate.set()
    for w in workers:
        w.join(5)
        assert not w.is_alive()
    assert len(out) == 1 and svc.stats.processed == 1 and svc.stats.dropped == 1 and svc.stop.is_set()


def test_each_sonar_has_its_own_intensity_stream(aris_sample, stream_model, monkeypatch):
    """A model normalising by its stream's last 3 frames: frames of two sonars interleaved (s1 the
    sample's frames in order, s2 the same frames backwards) are each proposed in their own sonar's
    stream, as an engine given each sonar's frames alone in one stream proposes them; at most
    MAX_STREAMS sonars are kept, the least recently seen forgotten."""
    from sonar_proposals.runtime import loader
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.service.app import MAX_STREAMS
    from sonar_proposals.runtime.sources.frames import ArisFrames

    # both engines on the blocked kernels: a timed trial picks per load, the others round differently
    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)
    engine = Engine(stream_model(3))
    svc, out = Service(ServiceConfig(service_id="t"), engine), _ListPublisher()
    ref = Engine(stream_model(3))
    frames = list(ArisFrames(aris_sample))
    order = {"s1": frames, "s2": frames[::-1]}
    streams = {sonar: ref.stream() for sonar in order}
    for i in range(len(frames)):
        for sonar, fs in order.items():
            f = fs[i]
            svc.slots.put(
                sonar, PendingFrame(Frame(i, 1, sonar, f.image, f.geometry), f"sonar/{sonar}/frame", 0)
            )
            svc.process(svc.slots.take(0), out)
            want = ref.propose(f.image, svc.proposal_config, f.geometry, stream=streams[sonar])
            np.testing.assert_allclose(out[-1].boxes, want.boxes, atol=1e-4)
            np.testing.assert_allclose(out[-1].scores, want.scores, atol=1e-6)
    assert svc.stats.processed == 2 * len(frames) and set(svc.streams) == {"s1", "s2"}
    first = svc.stream("s1")
    assert svc.stream("s1") is first and len(first) == 3
    for k in range(MAX_STREAMS):
        svc.stream(f"x{k}")
    assert len(svc.streams) == MAX_STREAMS and "s1" not in svc.streams and svc.stream("s1") is not first


def test_two_workers_give_a_sonars_frames_the_stream_of_one(aris_sample, stream_model, monkeypatch):
    """Frames of one sonar in hand at once (--threads 2): the later frame's worker starts first, and
    still its frame is normalised by the window holding the earlier one (its turn was taken when it
    was taken), so the answers are those of one engine given the frames in order; a frame that fails
    (here one with NaN pixels after its turn) closes its turn, and the next one goes on."""
    import threading
    import time

    from sonar_proposals.runtime import loader
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.sources.frames import ArisFrames

    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)
    engines = [Engine(stream_model(3)), Engine(stream_model(3))]
    svc, out = Service(ServiceConfig(service_id="t"), engines), _ListPublisher()
    ref = Engine(stream_model(3))
    frames = list(ArisFrames(aris_sample))
    stream = ref.stream()
    want = [ref.propose(f.image, svc.proposal_config, f.geometry, stream=stream) for f in frames]

    def taken(i):
        f = frames[i]
        svc.slots.put("s1", PendingFrame(Frame(i, 1, "s1", f.image, f.geometry), "sonar/s1/frame", 0))
        return svc.slots.take(0)

    for i in range(0, len(frames), 2):
        first, second = taken(i), taken(i + 1)
        later = threading.Thread(target=svc.process, args=(second, out, engines[1]))
        later.start()
        time.sleep(0.3)  # the later frame's worker is well under way (a proposal takes ~10 ms)
        svc.process(first, out, engines[0])
        later.join(10)
        assert not later.is_alive()
    assert [p.seq for p in out] == list(range(len(frames)))
    for got, w in zip(out, want):
        np.testing.assert_allclose(got.boxes, w.boxes, atol=1e-4)
        np.testing.assert_allclose(got.scores, w.scores, atol=1e-6)
    bad = taken(0)
    bad.frame = Frame(9, 1, "s1", np.full((8, 8), np.nan, np.float32), None)
    nxt = taken(1)
    after = threading.Thread(target=svc.process, args=(nxt, out, engines[1]))
    after.start()
    svc.process(bad, out, engines[0])
    after.join(10)
    assert not after.is_alive() and svc.stats.rejected == 1 and out[-1].seq == 1
