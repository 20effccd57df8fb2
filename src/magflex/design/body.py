"""The matrix body: its planar outline, extruded through its thickness.

* :class:`Outline` -- a simple polygon in the x-y plane (m), extruded over
  z in [-thickness/2, thickness/2].  Its edges on x = x_min and x = x_max are the *end faces*
  (``xmin``/``xmax``) that boundary conditions name.
* :class:`Strip` -- the box x in [-L/2, L/2], y in [-W/2, W/2] (centred on the origin, like
  :meth:`magflex.Particles.row`); ``width`` is in plane (y), ``thickness`` out of plane (z).

Lengths are metres or strings with units (``"3 mm"``).
"""
from __future__ import annotations

import numpy as np

from ..geometry import check_simple_polygon
from ..units import to_si
from ..validate import fail


def positive_length(value, name):
    v = to_si(value, "length", name)
    if not (np.ndim(v) == 0 and np.isfinite(v) and v > 0):
        fail(name, "a positive length (m or a string with units, e.g. '2 mm')", value)
    return float(v)


class Outline:
    """A simple polygon (M, 2) in the x-y plane extruded over z in [-T/2, T/2].

    ``polygon_xy``: vertices in metres (or in ``unit``); orientation is normalised to
    counter-clockwise.  ``thickness``: m or a string with units.
    """

    def __init__(self, polygon_xy, thickness, unit: str | None = None):
        scale = to_si(f"1 {unit}", "length", "unit") if unit is not None else 1.0
        try:
            P = np.asarray(polygon_xy, dtype=float) * scale
        except (TypeError, ValueError):
            fail("polygon_xy", "an (M, 2) array of vertex coordinates (m)", polygon_xy)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3 or not np.all(np.isfinite(P)):
            fail("polygon_xy", "an (M, 2) array of at least 3 finite vertices (m)", polygon_xy)
        if np.linalg.norm(P[0] - P[-1]) == 0:
            P = P[:-1]
        area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
        if not abs(area) > 0:
            fail("polygon_xy", "a polygon with positive area", polygon_xy)
        if area < 0:
            P = P[::-1].copy()
        check_simple_polygon(P)
        self.polygon = P
        self.thickness = positive_length(thickness, "thickness")

    @property
    def bbox(self):
        return self.polygon.min(axis=0), self.polygon.max(axis=0)

    def __repr__(self):
        return f"Outline({self.polygon.shape[0]} vertices, thickness={self.thickness:g} m)"


class Strip(Outline):
    """Box x in [-L/2, L/2], y in [-W/2, W/2], z in [-T/2, T/2] (centred on the origin)."""

    def __init__(self, length, width, thickness):
        L, W = positive_length(length, "length"), positive_length(width, "width")
        super().__init__([(-L / 2, -W / 2), (L / 2, -W / 2), (L / 2, W / 2), (-L / 2, W / 2)],
                         thickness)
        self.length, self.width = L, W

    def __repr__(self):
        return f"Strip(length={self.length:g}, width={self.width:g}, thickness={self.thickness:g}) m"


def as_body(geometry):
    if not isinstance(geometry, Outline):
        fail("geometry", "a Strip or an Outline", geometry)
    return geometry
