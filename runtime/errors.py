"""Errors raised by the runtime (engine, model loading, frame sources, configuration).

Every one is a :class:`SonarRuntimeError`; a command line catches these (and the protocol's
:class:`~sonar_proposals.protocol.errors.ProtocolError`) and prints one line. Anything else is a bug
and shows its traceback. None of them subclasses ValueError, so a real ValueError is never mistaken
for bad input.
"""


class SonarRuntimeError(Exception):
    """Base class of the runtime's errors."""


class ModelError(SonarRuntimeError):
    """A model file is missing, unreadable, or not an exported sonar-proposals model."""


class ImageError(SonarRuntimeError):
    """An image (file or array) cannot be used: wrong shape, dtype, size, or a corrupt file."""


class ConfigError(SonarRuntimeError):
    """A setting (proposal configuration, window configuration, command-line value) is invalid."""


class SourceError(SonarRuntimeError):
    """A recording (ARIS file, ROS bag) or a message from one cannot be read; the text names it."""


def first_line(exc: BaseException) -> str:
    """An exception as one short line: the first line of its text (libraries' messages run over
    several), at most 200 characters, or its type's name when it has no text."""
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:200]
