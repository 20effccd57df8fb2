"""Exceptions raised by magflex.

Every user-facing error derives from :class:`ValueError` (bad input) or
:class:`RuntimeError` (a computation that could not deliver), so callers can catch
the standard types.  Messages say which input, what was expected and what was
received.
"""


class MagflexInputError(ValueError):
    """An input (argument, design-file entry, unit) is invalid."""


class DesignFileError(MagflexInputError):
    """A design file has an unknown key, a missing key or a bad value.

    ``key_path`` is the dotted path of the offending entry (e.g. ``particles.material``).
    """

    def __init__(self, key_path: str, message: str):
        self.key_path = key_path
        super().__init__(f"design file entry '{key_path}': {message}")


class OverlapError(MagflexInputError):
    """Two particles overlap or touch."""


class SolverError(RuntimeError):
    """A solver could not produce a result (not raised for non-convergence,
    which is reported in the result object instead)."""
