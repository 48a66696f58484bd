"""Typed errors. Every message names the thing that failed (file, sensor, address) and the fix."""


class FarmError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(FarmError, ValueError):
    """A configuration file or value is malformed; the message names the file and the key."""


class FrameError(FarmError):
    """A frame could not be read or is unusable."""


class CorruptFrameError(FrameError):
    """An image file on disk could not be decoded."""


class SourceClosedError(FrameError):
    """The frame source has stopped (end of a non-looping replay, or closed)."""


class StaleFrameError(FrameError):
    """No fresh frame: the source is frozen, disconnected or slower than the caller allows."""


class FrameSizeError(FrameError):
    """A frame is not the size the node's frames are (``processing.input_size``, or the first's)."""


class CameraError(FrameError):
    """A camera could not be opened or stopped delivering frames."""


class WeightsError(FarmError):
    """A model weights file is missing, unreadable or does not match the sensor."""


class NoPredictionsError(FarmError):
    """A reading came from a node that runs no model: it carries no forces (not zero forces)."""


class StaleReadingError(FarmError):
    """The latest reading of a sensor node is too old, or its node is unreachable."""


class NodeUnreachableError(FarmError):
    """A sensor node or the name server could not be reached."""


class ImageFormatError(FrameError, ValueError):
    """An image sent to a node has the wrong shape, dtype or byte count for what was asked."""


class BadArgumentError(FarmError, ValueError):
    """A remote call's argument has the wrong type, is not finite or is out of range; the message
    names the method, the argument and the range."""


class AccessDeniedError(FarmError):
    """A state-changing call from a client that is not the controller, or outside its phase."""
