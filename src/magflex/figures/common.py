"""Plotting helpers shared by the figure commands (see :mod:`magflex.io.plot`)."""
from ..io.plot import pyplot, save_figure

__all__ = ["pyplot", "save_figure"]
