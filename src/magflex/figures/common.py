"""Plotting helpers shared by the figure commands (matplotlib with the Agg backend)."""
from __future__ import annotations


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (files only, no screen)."""
    try:
        import matplotlib
    except ImportError:
        from ..errors import MissingDependencyError

        raise MissingDependencyError("matplotlib", "plot", "plotting") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
