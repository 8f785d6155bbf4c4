"""ROS 2 without a bridge: the pieces of an rmw_zenoh participant (the ``ros2`` extra: rosbags, xxhash).

- :mod:`.names`: data keys, liveliness tokens, name mangling, QoS chunks, ``ROS_DOMAIN_ID``;
- :mod:`.attachment`: the 33-byte sample attachment and the publisher GID (XXH3-128 of its token);
- :mod:`.msgtypes`: the message types, their RIHS01 hashes, a rosbags typestore with the shipped
  vision_msgs 4.1.1 and marine_acoustic_msgs 2.1.0 definitions (``msg/``);
- :mod:`.messages`: sensor_msgs/msg/Image and ProjectedSonarImage CDR <-> arrays;
- :mod:`.detections`: proposals -> vision_msgs/msg/Detection2DArray CDR;
- :mod:`.node`: :class:`~.node.RosParticipant`, a node with publishers and subscribers on a Zenoh session.

Importing this package loads nothing but the standard library; rosbags, xxhash and zenoh are
imported by the functions that need them.
"""
