"""Errors of sonar-view: the command line prints one line naming what was wrong, exit 2."""


class ViewError(Exception):
    """Base class of sonar-view's errors."""


class ViewConfigError(ViewError):
    """A flag's value cannot be used (a port, a size, the recording's path)."""


class RecordError(ViewError):
    """The MCAP recording cannot be written (the folder, an existing file)."""


class MissingExtraError(ViewError):
    """A package of the ``view`` extra is not installed."""
