"""A spring-network matrix: the simplest model with a known pull-in field.

Particles are joined by geometrically nonlinear central springs (force k (d - d0)
along the pair axis); ``fixed`` particles do not move.  With two particles, one fixed,
and a point-dipole force law this is the textbook pull-in problem: equilibrium
k (d0 - d) = c B^2 / d^4 has a limit point at d = 4 d0 / 5,
B_pi^2 = k d0^5 4^4 / (5^5 c).
"""
from __future__ import annotations

import numpy as np

from ..validate import fail
from .base import MechanicsModel


class SpringModel(MechanicsModel):
    def __init__(self, particles, stiffness, pairs=None, fixed=(0,), axes=None):
        """``axes``: directions the free particles may move along (default x, y, z);
        a single straight spring has no transverse stiffness, so a model problem on a
        line uses ``axes=[direction]``."""
        N = len(particles)
        self.particles = particles
        X0 = particles.positions
        if pairs is None:  # nearest neighbours along the order given
            pairs = [(i, i + 1) for i in range(N - 1)]
        self.pairs = [(int(i), int(j)) for i, j in pairs]
        k = np.broadcast_to(np.asarray(stiffness, dtype=float), (len(self.pairs),)).copy()
        if np.any(k <= 0) or not np.all(np.isfinite(k)):
            fail("stiffness", "positive spring constants (N/m)", stiffness)
        self.k = k
        self.d0 = np.array([np.linalg.norm(X0[i] - X0[j]) for i, j in self.pairs])
        self.fixed = set(int(f) for f in fixed)
        self.free = [i for i in range(N) if i not in self.fixed]
        if not self.free:
            fail("fixed", "at least one particle left free", fixed)
        self.X0 = X0.copy()
        A = np.eye(3) if axes is None else np.array([np.asarray(a, float) / np.linalg.norm(a) for a in axes])
        na = A.shape[0]
        self.n = na * len(self.free)
        self.q0 = np.zeros(self.n)
        P = np.zeros((3 * N, self.n))
        for a, i in enumerate(self.free):
            P[3 * i:3 * i + 3, na * a:na * a + na] = A.T
        self._P = P

    def particle_positions(self, q):
        return self.X0 + (self._P @ np.asarray(q)).reshape(-1, 3)

    def particle_jacobian(self, q):
        return self._P

    def internal(self, q, tangent=True):
        X = self.particle_positions(q)
        N = X.shape[0]
        f = np.zeros(3 * N)
        K = np.zeros((3 * N, 3 * N))
        for (i, j), k, d0 in zip(self.pairs, self.k, self.d0):
            r = X[i] - X[j]
            d = np.linalg.norm(r)
            e = r / d
            fi = k * (d - d0) * e                      # dPi/dX_i
            Kb = k * np.outer(e, e) + k * (d - d0) / d * (np.eye(3) - np.outer(e, e))
            f[3 * i:3 * i + 3] += fi
            f[3 * j:3 * j + 3] -= fi
            for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                K[3 * a:3 * a + 3, 3 * b:3 * b + 3] += s * Kb
        P = self._P
        return P.T @ f, P.T @ K @ P

    def observables(self, q):
        X = self.particle_positions(q)
        d = np.array([np.linalg.norm(X[i] - X[j]) for i, j in self.pairs])
        return {"length_change": float(np.sum(d - self.d0)), "min_spring_stretch": float(np.min(d / self.d0))}
