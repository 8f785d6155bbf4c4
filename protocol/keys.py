"""Zenoh key-expression scheme of sonar-proposals (pure Python, never imports zenoh).

With the default prefix ``sonar``::

    sonar/{sonar_id}/frame                 Frame messages of one sonar
    sonar/{sonar_id}/proposals             ProposalSet messages computed from that sonar's frames
    sonar/service/{service_id}/status      Status messages of one proposal service
    sonar/service/{service_id}/share       liveliness token of a service sharing sonars (--share)

A service subscribes to every sonar with ``sonar/*/frame`` and reads the sonar id back from the
key's second-to-last chunk (:func:`sonar_id_from_key`). Status keys have one chunk more than
frame and proposal keys, so the per-sonar wildcards never match them, whatever a sonar is called.

The prefix is one or more ``/``-separated chunks (e.g. ``lab/tank2/sonar``) without wildcards.
Ids (sonar ids, service ids) are single key chunks: 1..255 UTF-8 bytes, none of ``/ * $ ? #``,
no whitespace or control characters, and not starting with ``@`` (a Zenoh verbatim chunk, which
wildcards would not match).

Every function takes what it works on (an id, or a key) first, then ``prefix``:
``frame_key(sonar_id, prefix)``, ``proposals_wildcard(sonar_id="*", prefix)``,
``sonar_id_from_key(key, prefix)``.
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_PREFIX",
    "MAX_ID_BYTES",
    "validate_id",
    "validate_prefix",
    "frame_key",
    "proposals_key",
    "status_key",
    "frames_wildcard",
    "proposals_wildcard",
    "status_wildcard",
    "sonar_id_from_key",
    "service_id_from_key",
    "share_token_key",
    "share_wildcard",
    "service_id_from_share_key",
]

DEFAULT_PREFIX = "sonar"
"""Default first chunk(s) of every key."""

MAX_ID_BYTES = 255
"""Longest id in UTF-8 bytes (equal to the wire format's MAX_STRING)."""

_FORBIDDEN = frozenset("/*$?#")
FRAME_SUFFIX = "frame"
PROPOSALS_SUFFIX = "proposals"
STATUS_SUFFIX = "status"
SERVICE_CHUNK = "service"


def _chunk_problem(chunk: str) -> str | None:
    if not chunk:
        return "is empty"
    if len(chunk.encode("utf-8", "surrogatepass")) > MAX_ID_BYTES:
        return f"is longer than {MAX_ID_BYTES} UTF-8 bytes"
    bad = sorted({c for c in chunk if c in _FORBIDDEN or c.isspace() or not c.isprintable()})
    if bad:
        return f"contains forbidden character(s) {''.join(bad)!r}"
    if chunk.startswith("@"):
        return "starts with '@' (a Zenoh verbatim chunk)"
    return None


def validate_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a valid sonar/service id, else raise ``ValueError``."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a str, not {type(value).__name__}")
    problem = _chunk_problem(value)
    if problem:
        raise ValueError(f"invalid {what} {value!r}: {problem}")
    return value


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is one or more valid chunks separated by ``/``, else raise ``ValueError``."""
    if not isinstance(prefix, str) or not prefix:
        raise ValueError(f"invalid key prefix {prefix!r}: must be a non-empty str")
    for chunk in prefix.split("/"):
        problem = _chunk_problem(chunk)
        if problem:
            raise ValueError(f"invalid key prefix {prefix!r}: chunk {chunk!r} {problem}")
    return prefix


def frame_key(sonar_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key on which frames of ``sonar_id`` are published: ``{prefix}/{sonar_id}/frame``."""
    return f"{validate_prefix(prefix)}/{validate_id(sonar_id, 'sonar id')}/{FRAME_SUFFIX}"


def proposals_key(sonar_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key on which proposals for ``sonar_id`` are published: ``{prefix}/{sonar_id}/proposals``."""
    return f"{validate_prefix(prefix)}/{validate_id(sonar_id, 'sonar id')}/{PROPOSALS_SUFFIX}"


def status_key(service_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of a service's status: ``{prefix}/service/{service_id}/status``."""
    return (
        f"{validate_prefix(prefix)}/{SERVICE_CHUNK}/{validate_id(service_id, 'service id')}/{STATUS_SUFFIX}"
    )


def _sonar_or_wildcard(sonar_id: str) -> str:
    return "*" if sonar_id == "*" else validate_id(sonar_id, "sonar id")


def frames_wildcard(prefix: str = DEFAULT_PREFIX) -> str:
    """Key expression matching the frames of every sonar: ``{prefix}/*/frame``."""
    return f"{validate_prefix(prefix)}/*/{FRAME_SUFFIX}"


def proposals_wildcard(sonar_id: str = "*", prefix: str = DEFAULT_PREFIX) -> str:
    """``{prefix}/*/proposals`` (every sonar), or one sonar's proposals key when ``sonar_id`` is given."""
    return f"{validate_prefix(prefix)}/{_sonar_or_wildcard(sonar_id)}/{PROPOSALS_SUFFIX}"


def status_wildcard(service_id: str = "*", prefix: str = DEFAULT_PREFIX) -> str:
    """``{prefix}/service/*/status`` (every service), or one service's status key."""
    sid = "*" if service_id == "*" else validate_id(service_id, "service id")
    return f"{validate_prefix(prefix)}/{SERVICE_CHUNK}/{sid}/{STATUS_SUFFIX}"


def _split(key: object, prefix: str) -> list[str]:
    text = str(key)
    validate_prefix(prefix)
    if not text.startswith(prefix + "/"):
        raise ValueError(f"key {text!r} does not start with prefix {prefix + '/'!r}")
    return text[len(prefix) + 1 :].split("/")


def sonar_id_from_key(key: object, prefix: str = DEFAULT_PREFIX) -> str:
    """Sonar id of a frame or proposals key (``str`` or ``zenoh.KeyExpr``); ``ValueError`` otherwise."""
    rest = _split(key, prefix)
    if len(rest) != 2 or rest[1] not in (FRAME_SUFFIX, PROPOSALS_SUFFIX):
        raise ValueError(f"key {str(key)!r} is not '{prefix}/<sonar_id>/frame' or '.../proposals'")
    return validate_id(rest[0], "sonar id")


def service_id_from_key(key: object, prefix: str = DEFAULT_PREFIX) -> str:
    """Service id of a status key; ``ValueError`` if ``key`` is not ``{prefix}/service/<id>/status``."""
    rest = _split(key, prefix)
    if len(rest) != 3 or rest[0] != SERVICE_CHUNK or rest[2] != STATUS_SUFFIX:
        raise ValueError(f"key {str(key)!r} is not '{prefix}/service/<service_id>/status'")
    return validate_id(rest[1], "service id")


SHARE_SUFFIX = "share"


def share_token_key(service_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Liveliness token of a service sharing sonars (``--share``): ``{prefix}/service/{service_id}/share``."""
    return f"{validate_prefix(prefix)}/{SERVICE_CHUNK}/{validate_id(service_id, 'service id')}/{SHARE_SUFFIX}"


def share_wildcard(prefix: str = DEFAULT_PREFIX) -> str:
    """Key expression matching every sharing service's liveliness token: ``{prefix}/service/*/share``."""
    return f"{validate_prefix(prefix)}/{SERVICE_CHUNK}/*/{SHARE_SUFFIX}"


def service_id_from_share_key(key: object, prefix: str = DEFAULT_PREFIX) -> str:
    """Service id of a share token key; ``ValueError`` if ``key`` is not ``{prefix}/service/<id>/share``."""
    rest = _split(key, prefix)
    if len(rest) != 3 or rest[0] != SERVICE_CHUNK or rest[2] != SHARE_SUFFIX:
        raise ValueError(f"key {str(key)!r} is not '{prefix}/service/<service_id>/share'")
    return validate_id(rest[1], "service id")
