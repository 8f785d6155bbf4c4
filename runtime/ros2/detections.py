"""Proposals as a ``vision_msgs/msg/Detection2DArray`` (vision_msgs 4.x) CDR payload.

One ``Detection2D`` per proposal, best first, each with the input frame's header (the array's too,
so ROS time synchronisers pair it with its image):

- ``bbox``: centre ``((x1 + x2) / 2, (y1 + y2) / 2)``, ``theta`` 0, ``size_x = x2 - x1``,
  ``size_y = y2 - y1``, in the input image's pixels (continuous coordinates, the left/top edge of
  pixel column/row ``c`` is ``c``; the same convention as the service's own ProposalSet);
- ``results``: exactly one ``ObjectHypothesisWithPose`` with ``class_id`` :data:`CLASS_ID` (the
  proposals are class-independent) and ``score`` the objectness in [0, 1];
- ``id``: empty (proposals are not tracked across frames).

Range and bearing travel in ``results[0].pose.pose.position``. Why there, and not in a second
``geometry_msgs/msg/PoseArray`` topic: the position stays attached to its box and score in one
message, so a ROS user needs no second subscription, no time synchroniser and no index pairing
between two topics, and the pose of an ObjectHypothesisWithPose is the field vision_msgs defines for
"where this hypothesis is". The position is in metres in the frame named by ``header.frame_id``,
read as a REP 103 body frame centred on the sonar's acoustic centre: ``x = range * cos(bearing)``
forward along the boresight, ``y = -range * sin(bearing)`` to port (the service's bearing is positive
to starboard), ``z = 0`` (a 2-D sonar has no elevation). The orientation is the identity quaternion.
The covariance is all zeros when range and bearing are known; without geometry (a plain image
with no fan geometry configured) the position is (0, 0, 0) and ``covariance[0]`` is -1, the ROS
convention (as in ``sensor_msgs/msg/Imu``) for "this estimate is not available".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .messages import Header, ros_header, serialize
from .msgtypes import DETECTION2D_ARRAY, typestore

__all__ = ["CLASS_ID", "encode_detections"]

CLASS_ID = "object"
"""``hypothesis.class_id`` of every detection: a class-independent object proposal."""

_NO_COVARIANCE = np.zeros(36, dtype=np.float64)
_UNKNOWN_COVARIANCE = np.zeros(36, dtype=np.float64)
_UNKNOWN_COVARIANCE[0] = -1.0


def _arrays(
    boxes: Any, scores: Any, range_m: Any, bearing_deg: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    b = np.asarray(boxes, dtype=np.float64)
    s = np.asarray(scores, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 4 or s.shape != (b.shape[0],):
        raise ValueError(f"{DETECTION2D_ARRAY}: boxes {b.shape} must be (N, 4) and scores {s.shape} (N,)")
    if (range_m is None) != (bearing_deg is None):
        raise ValueError(f"{DETECTION2D_ARRAY}: range_m and bearing_deg must both be given or both None")
    if range_m is None:
        return b, s, None, None
    r = np.asarray(range_m, dtype=np.float64)
    g = np.asarray(bearing_deg, dtype=np.float64)
    if r.shape != s.shape or g.shape != s.shape:
        raise ValueError(f"{DETECTION2D_ARRAY}: range_m {r.shape} and bearing_deg {g.shape} must be (N,)")
    return b, s, r, g


def encode_detections(
    header: Header,
    boxes: Any,
    scores: Any,
    range_m: Any | None = None,
    bearing_deg: Any | None = None,
    class_id: str = CLASS_ID,
) -> bytes:
    """Detection2DArray CDR bytes of ranked proposals: ``boxes`` (N, 4) xyxy pixels, ``scores`` (N,),
    ``range_m`` / ``bearing_deg`` (N,) box-centre range (m) and bearing (deg, positive to starboard)
    or both None. ``header`` is the input frame's. N may be 0 (an empty array is still published)."""
    b, s, r, g = _arrays(boxes, scores, range_m, bearing_deg)
    types = typestore().types
    hdr = ros_header(header)
    point2d, pose2d = types["vision_msgs/msg/Point2D"], types["vision_msgs/msg/Pose2D"]
    bbox_t, hyp_t = types["vision_msgs/msg/BoundingBox2D"], types["vision_msgs/msg/ObjectHypothesis"]
    hyp_pose_t, det_t = (
        types["vision_msgs/msg/ObjectHypothesisWithPose"],
        types["vision_msgs/msg/Detection2D"],
    )
    pwc_t, pose_t = types["geometry_msgs/msg/PoseWithCovariance"], types["geometry_msgs/msg/Pose"]
    point_t, quat_t = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    identity = quat_t(x=0.0, y=0.0, z=0.0, w=1.0)
    detections = []
    for i in range(b.shape[0]):
        x1, y1, x2, y2 = (float(v) for v in b[i])
        if r is None or g is None:
            position, covariance = point_t(x=0.0, y=0.0, z=0.0), _UNKNOWN_COVARIANCE
        else:
            rng, bearing = float(r[i]), math.radians(float(g[i]))
            position = point_t(x=rng * math.cos(bearing), y=-rng * math.sin(bearing), z=0.0)
            covariance = _NO_COVARIANCE
        hypothesis = hyp_pose_t(
            hypothesis=hyp_t(class_id=class_id, score=float(s[i])),
            pose=pwc_t(pose=pose_t(position=position, orientation=identity), covariance=covariance),
        )
        bbox = bbox_t(
            center=pose2d(position=point2d(x=(x1 + x2) / 2.0, y=(y1 + y2) / 2.0), theta=0.0),
            size_x=x2 - x1,
            size_y=y2 - y1,
        )
        detections.append(det_t(header=hdr, results=[hypothesis], bbox=bbox, id=""))
    return serialize(types[DETECTION2D_ARRAY](header=hdr, detections=detections), DETECTION2D_ARRAY)
