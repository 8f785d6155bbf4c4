"""Errors of sonar-batch. The command line prints each as one line and exits 2 (nothing was sent to
the cluster); frames and recordings that cannot be read are rows of the datasets instead (exit 1)."""


class BatchError(Exception):
    """Base class of sonar-batch's errors."""


class InputError(BatchError):
    """An INPUT does not exist or is not a recording, a bag or a folder; a bag without --topic."""


class SettingsError(BatchError):
    """The output folder holds results made with other settings (batch.json), or cannot be used."""


class ClusterError(BatchError):
    """The scheduler cannot be reached, or the cluster cannot be started."""
