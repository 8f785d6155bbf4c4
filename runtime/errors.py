"""Errors raised by the runtime (engine, model loading, image reading)."""


class RuntimeErrorBase(Exception):
    """Base class of the runtime's errors."""


class ModelError(RuntimeErrorBase):
    """A model file is missing, unreadable, or not an exported sonar-proposals model."""


class ImageError(RuntimeErrorBase, ValueError):
    """An image (file or array) cannot be used: wrong shape, dtype, size, or a corrupt file."""
