"""Several services sharing many sonars (``--share``): Zenoh liveliness and rendezvous hashing.

Each sharing service declares the liveliness token ``{prefix}/service/{id}/share`` and watches
``{prefix}/service/*/share``. A sonar is served by the live sharing service with the highest
``rendezvous_score(service_id, sonar)``; the others skip its frames. Every service computes the
same owner from the same set of live ids, so each sonar is served once; when a service's token
goes (its process ended or its link was lost, after Zenoh's lease), its sonars move to the
survivors, and only those.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Iterable


def rendezvous_score(service_id: str, sonar_id: str) -> int:
    """A 64-bit score of the pair, the same in every process (BLAKE2b of ``service_id NUL sonar_id``)."""
    digest = hashlib.blake2b(f"{service_id}\0{sonar_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner_of(sonar_id: str, service_ids: Iterable[str]) -> str:
    """The service (among ``service_ids``, not empty) that serves ``sonar_id``: highest score, then id."""
    return max(service_ids, key=lambda s: (rendezvous_score(s, sonar_id), s))


class Sharing:
    """The set of live sharing services as this one sees it (thread-safe); it always includes itself."""

    def __init__(self, service_id: str) -> None:
        self.service_id = service_id
        self._lock = threading.Lock()
        self._others: set[str] = set()

    def live(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(sorted(self._others | {self.service_id}))

    def owns(self, sonar_id: str) -> bool:
        return owner_of(sonar_id, self.live()) == self.service_id

    def update(self, service_id: str, alive: bool) -> bool:
        """Record a token appearing (``alive``) or going; True if the set of live services changed."""
        if service_id == self.service_id:
            return False
        with self._lock:
            before = len(self._others)
            (self._others.add if alive else self._others.discard)(service_id)
            return len(self._others) != before
