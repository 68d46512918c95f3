"""The exceptions panok_cv raises.

One base, :class:`PanokError`. Errors about what the caller gave (shapes, files, parameters) also subclass
``ValueError``; a fit that cannot converge subclasses ``RuntimeError``. Messages name the argument (or
file, row, column), what was expected and what was received.
"""


class PanokError(Exception):
    """Base of every error panok_cv raises on purpose."""


class InputError(PanokError, ValueError):
    """An argument or input file is not what the function needs."""


class ShapeError(InputError):
    """An array argument has the wrong shape or dtype."""


class FileFormatError(InputError):
    """An input file is missing, unreadable or malformed. ``where`` names file, row and column."""


class ModelFileError(FileFormatError):
    """A model file is corrupt, truncated, or of a format this version cannot read."""


class DegenerateGeometryError(InputError):
    """The points cannot determine the model (too few, coplanar, all at one depth...)."""


class UnknownModelError(InputError):
    """A camera-model name that is not in the registry."""


class CalibrationError(PanokError, RuntimeError):
    """A fit did not converge. ``rms_px`` is the residual it reached."""

    def __init__(self, message, rms_px=float("nan")):
        super().__init__(message)
        self.rms_px = rms_px


class PanokWarning(UserWarning):
    """A result that is usable but suspicious (residuals far above noise, depth-degenerate data...)."""
