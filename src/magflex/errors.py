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
    """A solver could not produce a result.  Public solvers report non-convergence in
    their result object instead of raising; inside a solver, the failures it expects and
    handles are :class:`ConvergenceError` and its subclasses."""


class ConvergenceError(SolverError):
    """An iteration did not converge (caught by the solver that called it: a shorter step,
    a restart, or a result flagged ``converged=False``)."""


class MechanicsConvergenceError(ConvergenceError):
    """Newton's method for the matrix equilibrium did not converge, or found only a state
    outside the material law's admissible range."""


class MissingDependencyError(ImportError):
    """An optional dependency is not installed; the message names the extra to install
    (``pip install "magflex[fem]"``)."""

    def __init__(self, package: str, extra: str, purpose: str):
        self.package, self.extra = package, extra
        super().__init__(f"{purpose} needs {package}, which is not installed: "
                         f'pip install "magflex[{extra}]"')


def numerical_breakdowns() -> tuple:
    """The exception types that mean a numerical solve broke down (a singular or overflowing
    step, a solver giving up, NGSolve's own error when it is installed) -- a result to
    report as not converged.  Input errors and bugs are not among them and propagate."""
    import numpy as np
    types = (SolverError, ArithmeticError, np.linalg.LinAlgError)
    try:
        from netgen.libngpy._meshing import NgException
    except ImportError:  # NGSolve is optional
        return types
    return types + (NgException,)
