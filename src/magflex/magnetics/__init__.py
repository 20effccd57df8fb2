"""Magnetic solvers: one entry point, :func:`solve`, with ``method=`` one of
``"multipole"`` (exact for spheres, default), ``"dipole"`` (mutual point dipoles,
fast for many particles; a fast multipole operator for large N) and ``"fem"`` (NGSolve magnetostatics, for validation and
nonlinear B-H)."""
from __future__ import annotations

from functools import lru_cache

from ..errors import MagflexInputError
from ..fields import as_field
from .result import MagneticResult

METHODS = ("multipole", "dipole", "fem")


def solve(particles, field, method: str = "multipole", **options) -> MagneticResult:
    """Moments, forces and torques of ``particles`` in the applied ``field``.

    ``options`` go to the method (e.g. ``rtol``, ``degree`` for multipole); an option
    the method does not know raises an error rather than being ignored.
    """
    field = as_field(field)
    if method == "multipole":
        from .multipole import solve as _solve
    elif method == "dipole":
        from .dipole import solve as _solve
    elif method == "fem":
        from .fem import solve as _solve
    else:
        raise MagflexInputError(f"Input method must be one of {', '.join(METHODS)}; "
                                f"instead received {method!r}")
    allowed = _options_of(_solve)
    unknown = set(options) - allowed
    if unknown:
        raise MagflexInputError(f"Input options {sorted(unknown)} are not understood by "
                                f"method={method!r}; it accepts {sorted(allowed)}")
    return _solve(particles, field, **options)


@lru_cache(maxsize=None)
def _options_of(fn):
    """The keyword options a method's solver accepts (inspected once per solver)."""
    import inspect

    return frozenset(inspect.signature(fn).parameters) - {"particles", "field"}


__all__ = ["solve", "MagneticResult", "METHODS"]
