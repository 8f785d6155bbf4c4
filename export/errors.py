"""Errors raised by checkpoint loading and export.

Neither subclasses ValueError (a real ValueError is a bug and shows its traceback); the command lines
catch these, the runtime's :class:`~sonar_proposals.runtime.errors.SonarRuntimeError` and OSError.
"""


class CheckpointError(Exception):
    """A checkpoint is missing, truncated, inconsistent, or not a sonar-proposals checkpoint."""


class ExportError(Exception):
    """The exported model failed a check or could not be written."""
