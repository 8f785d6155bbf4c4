"""``sonar-proposald``, the proposal service: frames in over Zenoh, ranked proposals and Status out.

One module per job: :mod:`.config` (ServiceConfig and its command line, 1:1), :mod:`.logs` (log
formatters, ``log_event``, a burst limiter), :mod:`.slots` (latest-frame-wins slots, answer order, counters),
:mod:`.app` (the Service: receive, workers, status), :mod:`.ros` (the ``--ros2`` ROS 2 node),
:mod:`.demo` (the ``--demo`` publisher) and
:mod:`.main` (session opening with retry, signals, bounded shutdown, ``main``). Run it with
``sonar-proposald`` or ``python -m sonar_proposals.runtime.service``. See docs/SERVICE.md.
"""
