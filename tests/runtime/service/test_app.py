"""Service.process and the reject path (runtime/service/app.py), driven without Zenoh."""

from __future__ import annotations

import numpy as np
from sonar_proposals.protocol import FanGeometry, Frame
from sonar_proposals.runtime.service.app import REJECT_LOG_BURST, Service, clip_text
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

    def propose(self, image, config):
        if isinstance(self.outcome, Exception):
            raise self.outcome
        return self.outcome


class _ListPublisher(list):
    publish = list.append


def test_process_counts_rejections_and_publishes(caplog):
    from sonar_proposals.runtime.engine import Proposals
    from sonar_proposals.runtime.errors import ImageError

    geom = FanGeometry(10.0, 50.0, 0.1)
    item = PendingFrame(Frame(3, 99, "s1", np.zeros((20, 20), np.uint8), geom), "sonar/s1/frame", 0)
    out = _ListPublisher()
    for outcome in (RuntimeError("boom"), ImageError("frame contains NaN")):
        svc = Service(ServiceConfig(service_id="t"), _StubEngine(outcome))
        svc.process(item, out)
        assert svc.stats.rejected == 1 and svc.stats.processed == 0 and not out
        assert str(outcome) in svc.stats.last_error and "s1#3" in svc.stats.last_error
    assert "Traceback" in caplog.text and "boom" in caplog.text  # the unexpected one is logged with traceback
    boxes = np.array([[0, 0, 4, 4], [2, 2, 8, 6]], np.float32)
    svc = Service(
        ServiceConfig(service_id="t"), _StubEngine(Proposals(boxes, np.array([0.9, 0.5], np.float32)))
    )
    svc.process(item, out)
    assert svc.stats.processed == 1 and len(out) == 1
    p = out[0]
    assert (p.seq, p.stamp_ns, p.sonar_id, p.model_id) == (3, 99, "s1", "stub-model")
    np.testing.assert_allclose(p.range_m, geom.boxes_range_bearing(boxes)[0])


def test_reject_counts_all_logs_a_burst_then_a_summary(caplog):
    svc = Service(ServiceConfig(service_id="t"), _StubEngine(RuntimeError("unused")))
    for i in range(REJECT_LOG_BURST + 5):
        svc.reject(f"bad frame {i}")
    assert (
        svc.stats.rejected == REJECT_LOG_BURST + 5
        and svc.stats.last_error == f"bad frame {REJECT_LOG_BURST + 4}"
    )
    assert caplog.text.count("bad frame") == REJECT_LOG_BURST  # 20 lines, the other 5 held back
    out = _ListPublisher()
    st = svc.publish_status(out)
    assert out == [st] and st.rejected == 25 and st.service_id == "t" and st.model_id == "stub-model"
    assert "5 more rejected frames not logged" in caplog.text


def test_clip_text_never_cuts_a_character():
    assert clip_text("abc", 3) == "abc" and clip_text("abcd", 3) == "abc"
    assert clip_text("aé", 2) == "a"  # é is 2 UTF-8 bytes: it does not fit after "a"
    assert len(clip_text("x" * 300).encode()) == 255
