"""The exception hierarchy shared by every layer.

`InputError` means the user gave something unusable (a file, an argument, a config):
the command line prints its message on one line and exits with status 2.
Any other `FieldwatchError` is a failure at run time and exits with status 1.
"""


class FieldwatchError(Exception):
    """Base of every error fieldwatch raises on purpose."""


class InputError(FieldwatchError):
    """Bad input from the user: missing file, malformed argument, invalid config."""


class FieldNotFoundError(InputError):
    """No field boundary could be found in an aerial image."""


class PlanError(InputError):
    """No plan: start or goal off the grid, on soil, or unreachable."""


class CalibrationError(InputError):
    """A calibration could not be fitted or a profile is invalid."""


class ConfigError(InputError):
    """A configuration file has a wrong key or value."""


class DeviceError(FieldwatchError):
    """A device misbehaved at run time: link lost, no acknowledgement, no frame."""
