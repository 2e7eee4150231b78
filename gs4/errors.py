"""The project's own exception types.

Every error raised for bad user input is a :class:`GS4Error`; the CLI prints its
message as one line (no traceback) and exits with a non-zero code.
"""


class GS4Error(Exception):
    """Base class of every error GS4 raises for bad input or a failed run."""


class DataError(GS4Error):
    """A dataset folder, file or frame is missing, unreadable or malformed."""


class ConfigError(GS4Error):
    """A configuration file or spec has an unknown key, a wrong type or a bad value."""


class CheckpointError(GS4Error):
    """A checkpoint is missing or does not match the model it is loaded into."""


class TrackingError(GS4Error):
    """The tracker could not estimate a pose (no usable depth, failed odometry, NaN)."""


class RenderInputError(GS4Error, ValueError):
    """An argument to the rasteriser has the wrong shape, dtype or non-finite values."""


class MetricInputError(GS4Error, ValueError):
    """An argument to a metric has the wrong shape, dtype or value."""
