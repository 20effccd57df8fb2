"""The interface between a mechanics model and the coupled solver.

A model has generalized degrees of freedom q (n,), SI units (m, rad).  It gives the
internal (elastic) force f_int(q) = dPi/dq and its tangent K(q), and maps q to the
particle centres X(q) (N, 3) with the Jacobian P = dX/dq (3N, n).  Magnetic forces F on
the particles act on q as P^T F; when X depends nonlinearly on q (particles offset from
a rod's centreline) the model adds the geometric term sum_i F_i . d2X_i/dq2.
"""
from __future__ import annotations

import numpy as np


class MechanicsModel:
    n: int
    q0: np.ndarray
    particles = None  # magflex Particles in the reference configuration

    def internal(self, q):
        """(f_int (n,), K (n, n)) at q."""
        raise NotImplementedError

    def particle_positions(self, q) -> np.ndarray:
        raise NotImplementedError

    def particle_jacobian(self, q) -> np.ndarray:
        raise NotImplementedError

    def generalized_load(self, q, F, T) -> np.ndarray:
        """Work-conjugate load of particle forces F (N, 3) and torques T (N, 3)."""
        return self.particle_jacobian(q).T @ F.ravel()

    def load_geometric_stiffness(self, q, F) -> np.ndarray:
        """d(P^T F)/dq at fixed F (zero when X is linear in q)."""
        return np.zeros((self.n, self.n))

    def observables(self, q) -> dict:
        """Scalars for the output table (length change, bending angle, ...)."""
        return {}

    def check(self, q) -> list[dict]:
        """Events the model detects at q (e.g. the matrix leaves its stable stretch range)."""
        return []
