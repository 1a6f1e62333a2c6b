"""One small error hierarchy. Messages read "expected X, got Y"."""


class StereofasError(Exception):
    """Base class of every error the project raises on purpose."""


class CalibrationError(StereofasError):
    """A camera model, extrinsics or calibration file is invalid or missing."""


class ImageFormatError(StereofasError):
    """An image has the wrong encoding, size, step or dtype."""


class DeviceError(StereofasError):
    """A camera source cannot be opened or stopped delivering frames."""


class SessionError(StereofasError):
    """Session metadata or a session folder is invalid."""


class BagError(StereofasError):
    """A bag cannot be written or read."""


class ConfigError(StereofasError):
    """A parameter or configuration value is out of range."""
