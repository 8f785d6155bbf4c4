"""Errors raised by the trainer (data reading). DataError does not subclass ValueError."""

from ..export.errors import CheckpointError  # noqa: F401  (re-exported: the trainer reads checkpoints too)


class DataError(Exception):
    """Training or evaluation data is missing or malformed; the message names the file."""
