"""One exception family per input kind; every message names the file, row, field or parameter."""


class BusdoorError(Exception):
    """Base of every error the CLI turns into one line and a non-zero exit code."""


class RecordingError(BusdoorError, ValueError):
    """A recording (CSV or bag) cannot be read or fails validation."""


class BagError(RecordingError):
    """A bag is corrupt, truncated or holds no sensor_msgs/msg/Imu topic."""


class ParameterError(BusdoorError, ValueError):
    """A model, node or CLI parameter is out of range or inconsistent."""
