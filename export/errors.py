"""Errors raised by checkpoint loading and export."""


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, or not a sonar-proposals checkpoint."""


class ExportError(RuntimeError):
    """The exported model failed a check or could not be written."""
