"""The interface between a mechanics model and the solvers that use it.

A model has generalized degrees of freedom q (n,), SI units (m, rad), with the reference
state ``q0``.  It gives

* ``internal(q, tangent=True)`` -> (f_int (n,), K (n, n) or None): the elastic force
  f_int = dPi/dq that holds the particles at q, and its tangent;
* ``particle_positions(q)`` (N, 3) m and ``particle_jacobian(q)`` P = dX/dq (3N, n);
* ``generalized_load(q, F, T)``: the work-conjugate load of particle forces F (N, 3) N and
  torques T (N, 3) N m (P^T F plus the torque terms), and ``load_geometric_stiffness(q, F)``
  = d(P^T F)/dq at fixed F (zero when X is linear in q);
* ``mass_matrix(q)`` (n, n) kg (kg m^2 on rotations): T = 1/2 dq^T M(q) dq;
* ``rigid_modes(q)`` (n, m): the rigid-body motions the supports leave free (m = 0 for a
  supported body; 3 for an unsupported planar rod, ``bc="none"``);
* ``observables(q)`` -> dict (``length_change`` m, ``bending_angle`` deg, ...), ``check(q)``
  -> events (e.g. the matrix leaves its law's stable stretch range);
* ``outline(q)`` -> list of polylines (M, 2) m for pictures, ``export_vtu(q, path)`` -> the
  path of a ParaView file of the deformed matrix.

Boundary conditions mean the same in every model (:data:`BOUNDARY_CONDITIONS`); a model
that cannot represent one refuses it by name.
"""
from __future__ import annotations

import numpy as np

#: the supports of a strip (x_min / x_max: its end faces), the same word in every model
BOUNDARY_CONDITIONS = {
    "clamped": "the x_min end is clamped (no displacement, no rotation); the rest is free",
    "clamped-both": "both ends are clamped",
    "sliding": "the x_min end is clamped; the x_max end moves along x only (no transverse "
               "motion; its rotation is free)",
    "free": "no support; the rigid-body motion is removed by holding one point and one "
            "direction of the body (rod: the x_min end and its tangent; FEM: particle 0). "
            "Under a load with no net force and torque (a uniform field along a row) the "
            "holding carries nothing; a net load is reported (event `unbalanced_load`)",
    "none": "no support at all: the body keeps its rigid-body modes (dynamics only; a "
            "quasi-static solve needs a support)",
}


class MechanicsModel:
    n: int
    q0: np.ndarray
    particles = None  # magflex Particles in the reference configuration
    bc: str = "clamped"

    def internal(self, q, tangent=True):
        """(f_int (n,), K (n, n) or None) at q."""
        raise NotImplementedError

    def particle_positions(self, q) -> np.ndarray:
        raise NotImplementedError

    def particle_jacobian(self, q) -> np.ndarray:
        raise NotImplementedError

    def generalized_load(self, q, F, T) -> np.ndarray:
        """Work-conjugate load of particle forces F (N, 3) and torques T (N, 3)."""
        return self.particle_jacobian(q).T @ np.asarray(F, float).ravel()

    def load_geometric_stiffness(self, q, F) -> np.ndarray:
        """d(P^T F)/dq at fixed F (zero when X is linear in q)."""
        return np.zeros((self.n, self.n))

    def mass_matrix(self, q) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} has no mass matrix")

    def rigid_modes(self, q) -> np.ndarray:
        """Rigid-body motions left free by the supports, (n, m); none by default."""
        return np.zeros((self.n, 0))

    def observables(self, q) -> dict:
        """Scalars for the output table (length change, bending angle, ...)."""
        return {}

    def check(self, q) -> list[dict]:
        """Events the model detects at q (e.g. the matrix leaves its stable stretch range)."""
        return []

    def outline(self, q) -> list:
        raise NotImplementedError(f"{type(self).__name__} has no outline")

    def export_vtu(self, q, path):
        raise NotImplementedError(f"{type(self).__name__} writes no VTU file")
