"""Rigid objects a robot touches, and their in-plane signed distance.

The robots are planar (the rod network lies in z = 0); an object enters the contact model
through its section by that plane:

* ``disc`` / ``sphere`` / ``cylinder`` (axis along z): a circle of the object's radius,
* ``box``: a rectangle (``size`` x, y; the z size only enters the mass), turned by ``angle``,

centred on ``center`` (m).  ``mass`` (kg; default ``density`` x volume, with a density of
2000 kg/m^3, a plastic or glass bead: give the real one for real cargo) and ``friction``
(the Coulomb coefficient between the object and the robot's matrix, default 0.5) enter the
hold force and the transporter's floor balance.

:func:`signed_distance` returns d (M,), its gradient n (M, 2) (the outward normal at the
nearest surface point) and its Hessian (M, 2, 2) at points (M, 2): pure array functions.
"""
from __future__ import annotations

import numpy as np

from ..units import to_si, vector_to_si
from ..validate import fail

SHAPES = ("disc", "sphere", "cylinder", "box")


class RigidObject:
    """A rigid object (module docstring).  ``radius`` for disc / sphere / cylinder, ``size``
    (3 lengths) for a box; ``height`` (cylinder, along z) and the box's z size give the
    volume."""

    def __init__(self, shape, center, radius=None, size=None, height=None, angle=0.0,
                 mass=None, density="2000 kg/m^3", friction=0.5, name="object"):
        if shape not in SHAPES:
            fail(f"{name}.shape", f"one of {', '.join(SHAPES)}", shape)
        self.shape, self.name = shape, name
        c = vector_to_si(center, "length", f"{name}.center", size=len(center) if
                         isinstance(center, (list, tuple, np.ndarray)) and len(center) in (2, 3) else 3)
        self.center = np.asarray(c[:2], float)
        self.angle = float(to_si(angle, "dimensionless", f"{name}.angle"))
        if shape == "box":
            if size is None:
                fail(f"{name}.size", "three lengths (x, y, z) for a box", size)
            s = vector_to_si(size, "length", f"{name}.size")
            if not np.all(s > 0):
                fail(f"{name}.size", "positive lengths", size)
            self.half = s[:2] / 2
            volume = float(np.prod(s))
            self.radius = None
        else:
            if radius is None:
                fail(f"{name}.radius", f"a length for a {shape}", radius)
            self.radius = float(to_si(radius, "length", f"{name}.radius"))
            if not self.radius > 0:
                fail(f"{name}.radius", "a positive length", radius)
            r = self.radius
            if shape == "cylinder":
                h = float(to_si(height, "length", f"{name}.height")) if height is not None else 2 * r
                volume = np.pi * r * r * h
            elif shape == "disc":
                h = float(to_si(height, "length", f"{name}.height")) if height is not None else 2 * r
                volume = np.pi * r * r * h
            else:
                volume = 4.0 / 3.0 * np.pi * r ** 3
        self.volume = float(volume)
        rho = float(to_si(density, "density", f"{name}.density"))
        self.mass = float(to_si(mass, "mass", f"{name}.mass")) if mass is not None else rho * self.volume
        self.friction = float(friction)
        if not (np.isfinite(self.friction) and self.friction >= 0):
            fail(f"{name}.friction", "a friction coefficient >= 0", friction)

    def signed_distance(self, pts):
        if self.radius is not None:
            return disc_distance(pts, self.center, self.radius)
        return box_distance(pts, self.center, self.half, self.angle)

    def outline(self, n=96):
        """The section's outline (M, 2), m, closed."""
        if self.radius is not None:
            t = np.linspace(0, 2 * np.pi, n + 1)
            return self.center + self.radius * np.column_stack([np.cos(t), np.sin(t)])
        a, b = self.half
        c, s = np.cos(self.angle), np.sin(self.angle)
        P = np.array([[-a, -b], [a, -b], [a, b], [-a, b], [-a, -b]])
        return self.center + P @ np.array([[c, s], [-s, c]])

    def to_dict(self):
        return {"name": self.name, "shape": self.shape, "center_m": self.center.tolist(),
                "radius_m": self.radius, "half_size_m": None if self.radius else self.half.tolist(),
                "angle_rad": self.angle, "mass_kg": self.mass, "friction": self.friction}

    def __repr__(self):
        return f"RigidObject({self.shape}, center={self.center.tolist()} m)"


def disc_distance(pts, center, radius):
    """(d, n, H) of the circle |x - c| = radius at points (M, 2)."""
    v = np.asarray(pts, float) - center
    r = np.linalg.norm(v, axis=1)
    r = np.maximum(r, 1e-300)
    n = v / r[:, None]
    H = (np.eye(2)[None] - n[:, :, None] * n[:, None, :]) / r[:, None, None]
    return r - radius, n, H


def box_distance(pts, center, half, angle):
    """(d, n, H) of the rectangle of half sizes ``half`` turned by ``angle``: exact signed
    distance (outside: to the nearest face or corner; inside: minus the distance to the
    nearest face)."""
    c, s = np.cos(angle), np.sin(angle)
    Rm = np.array([[c, -s], [s, c]])
    p = (np.asarray(pts, float) - center) @ Rm            # local coordinates
    sg = np.where(p >= 0, 1.0, -1.0)
    q = np.abs(p) - half
    M = p.shape[0]
    d = np.empty(M)
    nl = np.zeros((M, 2))
    Hl = np.zeros((M, 2, 2))
    corner = (q[:, 0] > 0) & (q[:, 1] > 0)
    if np.any(corner):
        qc = q[corner]
        r = np.linalg.norm(qc, axis=1)
        e = qc / r[:, None]
        d[corner] = r
        nl[corner] = e * sg[corner]
        Hl[corner] = (np.eye(2)[None] - e[:, :, None] * e[:, None, :]) / r[:, None, None]
    face = ~corner
    ax = np.where(q[:, 0] >= q[:, 1], 0, 1)
    idx = np.nonzero(face)[0]
    d[idx] = q[idx, ax[idx]]
    nl[idx, ax[idx]] = sg[idx, ax[idx]]
    n = nl @ Rm.T
    H = np.einsum("ij,mjk,lk->mil", Rm, Hl, Rm)
    return d, n, H
