"""Proposals -> vision_msgs/msg/Detection2DArray CDR, read back with rosbags; values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sonar_proposals.runtime.ros2.detections import CLASS_ID, encode_detections
from sonar_proposals.runtime.ros2.messages import Header
from sonar_proposals.runtime.ros2.msgtypes import DETECTION2D_ARRAY, typestore

HEADER = Header(12, 345, "fls_link")


def _read(raw: bytes):
    return typestore().deserialize_cdr(raw, DETECTION2D_ARRAY)


def test_boxes_scores_range_bearing():
    boxes = np.array([[10, 20, 30, 60], [0.5, 1.5, 2.5, 4.5]], dtype=np.float32)
    msg = _read(encode_detections(HEADER, boxes, [0.9, 0.25], range_m=[5.0, 2.0], bearing_deg=[30.0, -90.0]))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (12, 345, "fls_link")
    assert len(msg.detections) == 2
    first, second = msg.detections
    assert first.header.frame_id == "fls_link" and first.header.stamp.nanosec == 345 and first.id == ""
    b = first.bbox
    assert (b.center.position.x, b.center.position.y, b.center.theta, b.size_x, b.size_y) == (
        20,
        40,
        0,
        20,
        40,
    )
    b = second.bbox
    assert (b.center.position.x, b.center.position.y, b.size_x, b.size_y) == (1.5, 3.0, 2.0, 3.0)
    assert len(first.results) == 1
    hyp = first.results[0]
    assert hyp.hypothesis.class_id == CLASS_ID == "object"
    assert hyp.hypothesis.score == pytest.approx(0.9)
    p = hyp.pose.pose.position
    # 5 m at 30 deg to starboard: forward 5 cos 30 = 4.3301 m, port -5 sin 30 = -2.5 m
    assert (p.x, p.y, p.z) == (pytest.approx(4.330127018922194), pytest.approx(-2.5), 0.0)
    q = hyp.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    assert hyp.pose.covariance.tolist() == [0.0] * 36
    p = second.results[0].pose.pose.position
    assert (p.x, p.y) == (pytest.approx(0.0, abs=1e-12), pytest.approx(2.0))  # 90 deg to port
    assert second.results[0].hypothesis.score == 0.25


def test_without_geometry_marks_the_pose_unknown():
    msg = _read(encode_detections(HEADER, [[0, 0, 4, 4]], [0.5]))
    hyp = msg.detections[0].results[0]
    p = hyp.pose.pose.position
    assert (p.x, p.y, p.z) == (0.0, 0.0, 0.0)
    assert hyp.pose.covariance[0] == -1.0 and hyp.pose.covariance[1:].tolist() == [0.0] * 35


def test_empty_array_and_class_id():
    msg = _read(encode_detections(HEADER, np.zeros((0, 4), np.float32), np.zeros(0, np.float32)))
    assert msg.detections == [] and msg.header.frame_id == "fls_link"
    msg = _read(encode_detections(HEADER, [[1, 2, 3, 4]], [1.0], class_id="proposal"))
    assert msg.detections[0].results[0].hypothesis.class_id == "proposal"


@pytest.mark.parametrize(
    "args, match",
    [
        (([[0, 0, 1]], [0.5]), "must be \\(N, 4\\)"),
        (([[0, 0, 1, 1]], [0.5, 0.2]), "must be \\(N, 4\\)"),
        (([[0, 0, 1, 1]], [0.5], [1.0], None), "both be given or both None"),
        (([[0, 0, 1, 1]], [0.5], [1.0, 2.0], [0.0, 0.0]), "must be \\(N,\\)"),
    ],
)
def test_bad_arrays(args, match):
    with pytest.raises(ValueError, match=match):
        encode_detections(HEADER, *args)


def test_bearing_sign_matches_rep103():
    """Starboard (positive bearing) is negative y in a REP 103 body frame (x forward, y left)."""
    msg = _read(encode_detections(HEADER, [[0, 0, 1, 1]], [1.0], [10.0], [45.0]))
    p = msg.detections[0].results[0].pose.pose.position
    assert p.x == pytest.approx(10 / math.sqrt(2)) and p.y == pytest.approx(-10 / math.sqrt(2))
