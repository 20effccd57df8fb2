"""Magnetic sources of a field program: magpylib magnets and coils, still or moving.

:func:`make_source` builds a magpylib object from a plain description (a design file's
``[[program.magnets]]`` entry), SI or strings with units:

* ``shape = "cylinder"``: ``diameter``, ``height``, ``polarization`` (T, J = mu0 M) along
  ``axis`` (default z);
* ``shape = "cuboid"``: ``size`` (3 lengths), ``polarization``, ``axis``;
* ``shape = "sphere"``: ``diameter``, ``polarization``, ``axis``;
* ``shape = "loop"``: a circular current loop, ``diameter``, ``current`` (A), normal ``axis``;

all with ``position`` (m, 3) and an optional ``path`` = {``t``: times (s), ``position``: one
position per time}: the source moves along the path (linear interpolation, held before the
first and after the last time).

magpylib's own convention: a magnet's polarization is along its local z, so ``axis`` orients
the object (a rotation taking z to ``axis``).
"""
from __future__ import annotations

import numpy as np

from ..errors import MissingDependencyError
from ..units import to_si, vector_to_si
from ..validate import array, fail, unit_vector

SHAPES = ("cylinder", "cuboid", "sphere", "loop")


def _magpylib():
    try:
        import magpylib
    except ImportError:
        raise MissingDependencyError("magpylib", "magpy", "magnet sources") from None
    return magpylib


def _length(spec, key, name):
    if key not in spec:
        fail(f"{name}.{key}", "given (a length, e.g. '5 mm')", None)
    v = float(to_si(spec[key], "length", f"{name}.{key}"))
    if not v > 0:
        fail(f"{name}.{key}", "a positive length", spec[key])
    return v


def _orientation(axis):
    """The scipy Rotation taking z to ``axis`` (the shortest one)."""
    from scipy.spatial.transform import Rotation

    a = unit_vector(axis, "axis")
    z = np.array([0.0, 0.0, 1.0])
    c = np.cross(z, a)
    s = float(np.linalg.norm(c))
    if s < 1e-12:
        return Rotation.identity() if a[2] > 0 else Rotation.from_rotvec([np.pi, 0.0, 0.0])
    return Rotation.from_rotvec(c / s * np.arctan2(s, float(a @ z)))


def make_source(spec: dict, name: str = "magnet"):
    """A :class:`MovingSource` from a plain description (module docstring)."""
    magpy = _magpylib()
    if not isinstance(spec, dict):
        fail(name, "a table with shape, position and the shape's sizes", spec)
    known = {"shape", "position", "path", "axis", "diameter", "height", "size",
             "polarization", "current"}
    unknown = sorted(set(spec) - known)
    if unknown:
        fail(f"{name}", f"keys among {sorted(known)}", f"unknown keys {unknown}")
    shape = spec.get("shape")
    if shape not in SHAPES:
        fail(f"{name}.shape", f"one of {', '.join(SHAPES)}", shape)
    pos = vector_to_si(spec.get("position", (0, 0, 0)), "length", f"{name}.position")
    rot = _orientation(spec.get("axis", (0.0, 0.0, 1.0)))
    if shape == "loop":
        if "current" not in spec:
            fail(f"{name}.current", "given (a current in A, e.g. '2 A')", None)
        I = float(to_si(spec["current"], "current", f"{name}.current"))
        src = magpy.current.Circle(diameter=_length(spec, "diameter", name), current=I,
                                   position=pos, orientation=rot)
    else:
        if "polarization" not in spec:
            fail(f"{name}.polarization", "given (the magnet's polarization J = mu0 M, e.g. "
                 "'1.3 T')", None)
        J = float(to_si(spec["polarization"], "magnetic_flux_density", f"{name}.polarization"))
        pol = (0.0, 0.0, J)
        if shape == "cylinder":
            dim = (_length(spec, "diameter", name), _length(spec, "height", name))
            src = magpy.magnet.Cylinder(dimension=dim, polarization=pol, position=pos, orientation=rot)
        elif shape == "sphere":
            src = magpy.magnet.Sphere(diameter=_length(spec, "diameter", name), polarization=pol,
                                      position=pos, orientation=rot)
        else:
            size = spec.get("size")
            if not isinstance(size, (list, tuple)) or len(size) != 3:
                fail(f"{name}.size", "three lengths (x, y, z)", size)
            dim = tuple(_length({"s": s}, "s", f"{name}.size[{i}]") for i, s in enumerate(size))
            src = magpy.magnet.Cuboid(dimension=dim, polarization=pol, position=pos, orientation=rot)
    path = spec.get("path")
    if path is None:
        return MovingSource(src)
    if not isinstance(path, dict) or set(path) != {"t", "position"}:
        fail(f"{name}.path", "a table with t (times) and position (one position per time)", path)
    times = [to_si(t, "time", f"{name}.path.t[{i}]") for i, t in enumerate(path["t"])]
    positions = [vector_to_si(p, "length", f"{name}.path.position[{i}]") for i, p in enumerate(path["position"])]
    return MovingSource(src, times, positions)


class MovingSource:
    """A magpylib source, still (``times=None``) or moving through ``positions`` (m, (M, 3))
    at ``times`` (s, increasing): ``at(t)`` is a copy of the source at its position at t."""

    def __init__(self, source, times=None, positions=None):
        self.source = source
        if times is None:
            if positions is not None:
                fail("positions", "given with times", positions)
            self.times = self.positions = None
            return
        self.times = array(times, "times", (-1,))
        self.positions = array(positions, "positions", (self.times.size, 3))
        if self.times.size < 1 or np.any(np.diff(self.times) <= 0):
            fail("times", "at least one time, strictly increasing", self.times.tolist())

    def position(self, t):
        if self.times is None:
            return np.asarray(self.source.position, float).reshape(-1, 3)[-1]
        return np.array([np.interp(t, self.times, self.positions[:, k]) for k in range(3)])

    def at(self, t):
        if self.times is None:
            return self.source
        return self.source.copy(position=self.position(t))

    def __repr__(self):
        kind = type(self.source).__name__
        return f"MovingSource({kind}, moving)" if self.times is not None else f"MovingSource({kind})"
