"""Kinematics of the planar rod (mixed into :class:`~magflex.mechanics.rod.model.RodModel`):
nodes from the generalized coordinates, edges with the clamps' ghost edges, turning
angles, the particle centres carried by their edge's cross-section with the local
offsets, their exact Jacobian, the torque Jacobian and the geometric load stiffness."""
from __future__ import annotations

import numpy as np

from ...validate import fail
from .local import perp as _perp


class KinematicsMixin:
    """Rod kinematics; see the module docstring."""

    def nodes(self, q):
        r = self.nodes0.ravel().copy()
        r[self.free] += np.asarray(q, float)[:self.nr]
        return r.reshape(-1, 2)

    def _offsets(self, q):
        """Local-compliance offsets u_p (N, 2) in the frames of the particles' edges."""
        if self.n == self.nr:
            return np.zeros((len(self.k_p), 2))
        if len(q) != self.n:
            fail("q", f"{self.n} generalized coordinates ({self.nr} rod DOFs and 2 local offsets "
                 "per particle)", f"{len(q)} values")
        return np.asarray(q[self.nr:], float).reshape(-1, 2)

    def _edges(self, r):
        """Edge vectors (..., n [+ ghosts], 2) of node arrays r (..., n + 1, 2)."""
        e = np.diff(r, axis=-2)
        ghost = np.broadcast_to(np.array([self.h, 0.0]), e.shape[:-2] + (1, 2))
        if self.ghost_start:
            e = np.concatenate([ghost, e], axis=-2)
        if self.ghost_end:
            e = np.concatenate([e, ghost], axis=-2)
        return e

    def particle_positions(self, q):
        r = self.nodes(q)
        k, xi = self.k_p, self.xi_p
        e = r[k + 1] - r[k]
        eh = e / np.linalg.norm(e, axis=1)[:, None]
        nh = _perp(eh)
        u = self._offsets(q)
        X2 = r[k] + xi[:, None] * e + (self.e_p[:, None] + u[:, 1:2]) * nh + u[:, 0:1] * eh
        return np.column_stack([X2, np.zeros(len(k))])

    def particle_jacobian(self, q):
        """dX/dq (3N, n): X_p = r_k + xi e + (e_p + u_n) n(e) + u_t t(e), with t = e/|e|,
        n = J t, dt/de = (I - t t^T)/|e|, dn/de = J dt/de."""
        r = self.nodes(q)
        N = len(self.k_p)
        u = self._offsets(q)
        J = np.zeros((3 * N, 2 * r.shape[0]))
        Jl = np.zeros((3 * N, self.n - self.nr))
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        for p, (k, xi, ep) in enumerate(zip(self.k_p, self.xi_p, self.e_p)):
            e = r[k + 1] - r[k]
            le = np.linalg.norm(e)
            eh = e / le
            dt = (np.eye(2) - np.outer(eh, eh)) / le
            dX = (ep + u[p, 1]) * (rot @ dt) + u[p, 0] * dt      # d(offset terms)/de
            J[3 * p:3 * p + 2, 2 * k:2 * k + 2] = (1 - xi) * np.eye(2) - dX
            J[3 * p:3 * p + 2, 2 * k + 2:2 * k + 4] = xi * np.eye(2) + dX
            if Jl.shape[1]:
                Jl[3 * p:3 * p + 2, 2 * p] = eh
                Jl[3 * p:3 * p + 2, 2 * p + 1] = rot @ eh
        return np.hstack([J[:, self.free], Jl])

    def _angle_jacobian(self, q):
        """d theta_k / dq for the edge of each particle (for particle torques)."""
        r = self.nodes(q)
        N = len(self.k_p)
        J = np.zeros((N, 2 * r.shape[0]))
        for p, k in enumerate(self.k_p):
            e = r[k + 1] - r[k]
            g = _perp(e) / (e @ e)
            J[p, 2 * k:2 * k + 2] = -g
            J[p, 2 * k + 2:2 * k + 4] = g
        return np.hstack([J[:, self.free], np.zeros((N, self.n - self.nr))])

    def generalized_load(self, q, F, T):
        return self.particle_jacobian(q).T @ F.ravel() + self._angle_jacobian(q).T @ T[:, 2]

    def load_geometric_stiffness(self, q, F):
        """d(P(q)^T F)/dq at fixed F.  The offset terms of X_p are c . (a t(e) + b n(e))
        with a = u_t, b = e_p + u_n; F . t(e) = F . e/|e| and F . n(e) = w . e/|e|
        (w = J^T F), whose e-Hessians are h(v) = -(v e^T + e v^T)/|e|^3 - (v.e)/|e|^3 I
        + 3 (v.e) e e^T/|e|^5; the mixed (e, u) terms are dt/de^T F and dn/de^T F."""
        r = self.nodes(q)
        u = self._offsets(q)
        nfull = r.size
        Kf = np.zeros((nfull + self.n - self.nr,) * 2)
        Jt = np.array([[0.0, 1.0], [-1.0, 0.0]])  # J^T

        def hess(v, e, le):
            ve = float(v @ e)
            return (-(np.outer(v, e) + np.outer(e, v)) / le ** 3 - ve / le ** 3 * np.eye(2)
                    + 3.0 * ve * np.outer(e, e) / le ** 5)

        for p, (k, ep) in enumerate(zip(self.k_p, self.e_p)):
            a, b = float(u[p, 0]), float(ep + u[p, 1])
            if a == 0.0 and b == 0.0 and self.n == self.nr:
                continue
            e = r[k + 1] - r[k]
            le = float(np.linalg.norm(e))
            Fp = F[p, :2]
            H = a * hess(Fp, e, le) + b * hess(Jt @ Fp, e, le)
            ia, ib = slice(2 * k, 2 * k + 2), slice(2 * k + 2, 2 * k + 4)
            Kf[ia, ia] += H
            Kf[ib, ib] += H
            Kf[ia, ib] -= H
            Kf[ib, ia] -= H
            if self.n > self.nr:
                eh = e / le
                dt = (np.eye(2) - np.outer(eh, eh)) / le
                # d/de of (F.t) and (F.n): columns for u_t, u_n
                g = np.column_stack([dt.T @ Fp, (np.array([[0.0, -1.0], [1.0, 0.0]]) @ dt).T @ Fp])
                iu = slice(nfull + 2 * p, nfull + 2 * p + 2)
                Kf[ib, iu] += g
                Kf[ia, iu] -= g
                Kf[iu, ib] += g.T
                Kf[iu, ia] -= g.T
        keep = np.concatenate([self.free, np.arange(nfull, Kf.shape[0])])
        return Kf[np.ix_(keep, keep)]

    def _turning_angles(self, r, E=None):
        """Turning angle (..., n_ang) at each interior node (and at clamps, against the
        ghost edge) of node arrays r (..., n + 1, 2): phi = theta_(k+1) - theta_k.
        (``E``: the edges of r, if already at hand.)"""
        E = self._edges(r) if E is None else E
        a, b = E[..., :-1, :], E[..., 1:, :]
        return np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], np.sum(a * b, axis=-1))

    def _kappa_edges(self, phi):
        """Mean curvature of each edge (1/m) from the turning angles at its two ends."""
        return phi @ self._S.T / self.h
