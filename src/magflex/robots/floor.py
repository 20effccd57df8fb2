"""Coulomb friction of points on a horizontal floor, regularised for an implicit integrator.

A point pressed on the floor with the normal force N (its submerged weight) moving at the
in-plane velocity v feels

    f = -N mu(s) tanh(s / v_stick) v / s,   s = |v|,   mu(s) = mu_k + (mu_s - mu_k) exp(-s / v_s),

a Coulomb law with a static coefficient mu_s up to the Stribeck speed v_s (default
10 v_stick) and a kinetic mu_k beyond it, regularised below ``v_stick`` (default 1 um/s): a
point whose driving force is below mu_s N *sticks*, creeping at s = v_stick atanh(F / (mu_s
N)) (the price of the regularisation; 1 um/s against the robots' mm/s), and one pushed
harder slides with the kinetic force.  The velocity Jacobian is exact (C1 at v = 0: the
limit N mu_s / v_stick times the identity).  The regularised law and its stick/slip speeds
follow the usual practice of rod codes (dismech-python's friction, PyElastica's
anisotropic friction plane).

Points with N <= 0 (lighter than the fluid) do not touch the floor.  ``events`` reports
``floor_stick`` (every loaded point slower than 10 v_stick) or ``floor_slip`` (the number of
sliding points).
"""
from __future__ import annotations

import numpy as np

from ..units import to_si
from ..validate import fail


class FloorFriction:
    """Regularised Coulomb friction (module docstring); speeds in m/s or strings."""

    def __init__(self, mu_s=0.5, mu_k=None, v_stick="1 um/s", v_stribeck=None):
        self.mu_s = float(mu_s)
        self.mu_k = self.mu_s if mu_k is None else float(mu_k)
        if not (np.isfinite(self.mu_s) and self.mu_s >= 0):
            fail("environment.friction", "a static friction coefficient >= 0", mu_s)
        if not (np.isfinite(self.mu_k) and 0 <= self.mu_k <= self.mu_s):
            fail("environment.friction_kinetic", f"a kinetic coefficient in [0, {self.mu_s:g}] "
                 "(at most the static one)", mu_k)
        self.v_eps = float(to_si(v_stick, "velocity", "environment.v_stick"))
        if not self.v_eps > 0:
            fail("environment.v_stick", "a positive speed (m/s)", v_stick)
        self.v_s = 10.0 * self.v_eps if v_stribeck is None else float(to_si(v_stribeck, "velocity",
                                                                            "environment.v_stribeck"))
        if not self.v_s > 0:
            fail("environment.v_stribeck", "a positive speed (m/s)", v_stribeck)

    def magnitude(self, s, N):
        """(phi(s), phi'(s)): the friction force's magnitude and its derivative in s."""
        e = np.exp(-s / self.v_s)
        mu = self.mu_k + (self.mu_s - self.mu_k) * e
        dmu = -(self.mu_s - self.mu_k) * e / self.v_s
        th = np.tanh(s / self.v_eps)
        dth = (1.0 - th * th) / self.v_eps
        return N * mu * th, N * (dmu * th + mu * dth)

    def forces(self, V, N):
        """(f (P, d), df/dV (P, d, d)) for velocities V (P, d) and normal forces N (P,)."""
        V = np.asarray(V, float)
        N = np.maximum(np.asarray(N, float), 0.0)
        d = V.shape[1]
        s = np.linalg.norm(V, axis=1)
        phi, dphi = self.magnitude(s, N)
        small = s < 1e-9 * self.v_eps
        safe = np.where(small, 1.0, s)
        u = V / safe[:, None]
        ratio = np.where(small, N * self.mu_s / self.v_eps, phi / safe)     # phi(s)/s -> phi'(0)
        f = -ratio[:, None] * V
        uu = u[:, :, None] * u[:, None, :]
        I = np.eye(d)[None]
        D = -(ratio[:, None, None] * (I - uu) + np.where(small, ratio, dphi)[:, None, None] * uu)
        return f, D

    def step_limit(self, V, dV, N):
        """The fraction alpha in (0, 1] of a Newton update dV (P, d) of the velocities V to
        take: a loaded point sliding faster than v_stick whose update reverses its direction
        (V . (V + dV) < 0) stops where the update passes closest to rest, alpha = -V.dV/|dV|^2
        (the smallest over the points).  Newton on the regularised law otherwise jumps across
        the stick band, where the tangent it used (~0 while sliding) is wrong by mu N /
        v_stick, and cycles between the two directions; from rest the tangent is the stick
        band's and Newton converges (the transition-aware step of Castro et al., 2019,
        Drake's TAMSI solver).  Changes the iteration, not the solution."""
        V = np.asarray(V, float)
        dV = np.asarray(dV, float)
        loaded = (np.asarray(N) > 0) & (self.mu_s > 0)
        s = np.linalg.norm(V, axis=1)
        vd = np.sum(V * dV, axis=1)
        dd = np.sum(dV * dV, axis=1)
        rev = loaded & (s > self.v_eps) & (s * s + vd < 0)      # V . (V + dV) < 0
        if not rev.any():
            return 1.0
        return float(np.clip(np.min(-vd[rev] / dd[rev]), 0.0, 1.0))

    def events(self, V, N):
        s = np.linalg.norm(np.asarray(V, float), axis=1)
        loaded = np.asarray(N) > 0
        sliding = int(np.sum(loaded & (s > 10.0 * self.v_eps)))
        if not loaded.any():
            return []
        return [{"kind": "floor_slip", "sliding_points": sliding}] if sliding else [{"kind": "floor_stick"}]

    def to_dict(self):
        return {"mu_s": self.mu_s, "mu_k": self.mu_k, "v_stick_m_per_s": self.v_eps,
                "v_stribeck_m_per_s": self.v_s}
