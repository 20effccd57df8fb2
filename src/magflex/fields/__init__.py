"""Applied fields: what the particles would see without each other.

All fields expose ``H(points) -> (N, 3)`` in A/m and ``grad_H(points) -> (N, 3, 3)``
with ``grad_H[n, i, j] = dH_i/dx_j`` in A/m^2, at points in metres.  The matrix is
non-magnetic (mu_r = 1), so ``B = mu0 H`` there; users give B ("100 mT").

The magnetic solvers represent the applied field around each particle by its value
and gradient at the centre (a degree-2 local expansion).  That is exact for uniform
and uniform-gradient fields; for magpylib sources it neglects curvature of the source
field over one particle, which is small when the source is many radii away.
"""
from __future__ import annotations

import numpy as np

from ..errors import MagflexInputError
from ..units import MU0, to_si
from ..validate import array, fail, unit_vector


class AppliedField:
    uniform: bool = False

    def H(self, points) -> np.ndarray:
        raise NotImplementedError

    def grad_H(self, points) -> np.ndarray:
        raise NotImplementedError

    def B(self, points) -> np.ndarray:
        """Flux density (T) in the non-magnetic matrix."""
        return MU0 * self.H(points)


def _points(points):
    return array(points, "points", (-1, 3))


class UniformField(AppliedField):
    """Uniform field of flux density ``B`` (T or "100 mT") along ``direction``.

    Give either ``B`` or ``H`` ("80 kA/m").  A zero magnitude is allowed (a sweep may
    start at 0); a zero direction vector is not.
    """

    uniform = True

    def __init__(self, B=None, direction=(1.0, 0.0, 0.0), H=None):
        if (B is None) == (H is None):
            raise MagflexInputError("UniformField needs exactly one of B (e.g. '100 mT') or H "
                                    "(e.g. '80 kA/m')")
        self.direction = unit_vector(direction, "direction")
        if B is not None:
            Bm = to_si(B, "magnetic_flux_density", "B")
        else:
            Bm = MU0 * to_si(H, "magnetic_field_strength", "H")
        if Bm < 0:  # a negative magnitude means the opposite direction
            Bm, self.direction = -Bm, -self.direction
        self.B0 = float(Bm)
        self.H0 = self.B0 / MU0 * self.direction

    def H(self, points):
        p = _points(points)
        return np.broadcast_to(self.H0, p.shape).copy()

    def grad_H(self, points):
        p = _points(points)
        return np.zeros((p.shape[0], 3, 3))

    def __repr__(self):
        return f"UniformField(B={self.B0:.6g} T, direction={self.direction.tolist()})"


class GradientField(AppliedField):
    """B(x) = B0*direction + G (x - origin), with G the constant gradient dB_i/dx_j (T/m).

    In the current-free matrix G must be symmetric (curl B = 0) and traceless
    (div B = 0); anything else is rejected.  ``GradientField.axial`` builds the usual
    axisymmetric case (dBz/dz = g, dBx/dx = dBy/dy = -g/2 about ``axis``).
    """

    def __init__(self, B, direction=(1.0, 0.0, 0.0), gradient=None, origin=(0.0, 0.0, 0.0)):
        self.B0 = float(to_si(B, "magnetic_flux_density", "B"))
        self.direction = unit_vector(direction, "direction")
        if isinstance(gradient, str):
            fail("gradient", "a 3x3 tensor dB_i/dx_j (T/m, numbers or strings with units)", gradient)
        G = np.array([[to_si(g, "field_gradient", f"gradient[{i}][{j}]") for j, g in enumerate(row)]
                      for i, row in enumerate(np.asarray(gradient, dtype=object))], dtype=float)
        G = array(G, "gradient", (3, 3))
        scale = max(np.abs(G).max(), 1e-300)
        if np.abs(G - G.T).max() > 1e-9 * scale:
            fail("gradient", "symmetric (a current-free field has curl B = 0)", G.tolist())
        if abs(np.trace(G)) > 1e-9 * scale:
            fail("gradient", "traceless (div B = 0)", f"trace {np.trace(G):.6g} T/m")
        self.G = G
        self.origin = array(origin, "origin", (3,))

    @classmethod
    def axial(cls, B, direction=(1.0, 0.0, 0.0), gradient="1 T/m", axis=(1.0, 0.0, 0.0),
              origin=(0.0, 0.0, 0.0)):
        g = float(to_si(gradient, "field_gradient", "gradient"))
        a = unit_vector(axis, "axis")
        G = g * (1.5 * np.outer(a, a) - 0.5 * np.eye(3))
        return cls(B, direction, G, origin)

    def H(self, points):
        p = _points(points)
        return (self.B0 * self.direction + (p - self.origin) @ self.G.T) / MU0

    def grad_H(self, points):
        p = _points(points)
        return np.broadcast_to(self.G / MU0, (p.shape[0], 3, 3)).copy()

    def __repr__(self):
        return f"GradientField(B0={self.B0:.6g} T, direction={self.direction.tolist()}, G={self.G.tolist()} T/m)"


class MagpylibField(AppliedField):
    """Field of magpylib sources (magnets, coils, ...) placed by the user, in SI units.

    ``H`` comes from ``magpylib.getH``; the gradient from central differences with
    step ``step`` (m, default 1 um: small against a 180 um particle and large enough
    that round-off stays below 1e-8 relative for sources millimetres away).
    """

    def __init__(self, sources, step="1 um"):
        try:
            import magpylib  # optional dependency, imported on use
        except ImportError:
            from ..errors import MissingDependencyError

            raise MissingDependencyError("magpylib", "magpy", "MagpylibField") from None

        self._magpy = magpylib
        self.sources = sources if isinstance(sources, (list, tuple)) else [sources]
        if not self.sources:
            fail("sources", "at least one magpylib source", sources)
        self.step = float(to_si(step, "length", "step"))

    def H(self, points):
        p = _points(points)
        H = np.asarray(self._magpy.getH(self.sources, p, sumup=True), dtype=float)
        return H.reshape(p.shape)

    def grad_H(self, points):
        p = _points(points)
        h = self.step
        offs = np.concatenate([np.eye(3), -np.eye(3)]) * h  # (6, 3)
        pts = (p[:, None, :] + offs[None]).reshape(-1, 3)
        Hs = self.H(pts).reshape(p.shape[0], 6, 3)
        # grad[n, i, j] = (H_i(x + h e_j) - H_i(x - h e_j)) / 2h
        return np.transpose(Hs[:, :3, :] - Hs[:, 3:, :], (0, 2, 1)) / (2 * h)

    def __repr__(self):
        return f"MagpylibField({len(self.sources)} sources)"


def as_field(field) -> AppliedField:
    if isinstance(field, AppliedField):
        return field
    if isinstance(field, str):  # "100 mT" -> along x
        return UniformField(B=field)
    fail("field", "an AppliedField or a flux density string like '100 mT'", field)
