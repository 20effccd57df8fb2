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
        """Local-compliance offsets u_p (N, 2) in the frames of the particles' sections."""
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
        """Centres (N, 3) m: X_p = A_p + (e_p + u_n) n(c) + u_t t(c), with A_p = r_k + xi e_k
        the attachment point on the centreline, c the chord of the particle's section (the
        nodes bounding the edges it covers) and t = c/|c|, n = J t its frame."""
        r = self.nodes(q)
        k, xi = self.k_p, self.xi_p
        c = r[self.fb_p] - r[self.fa_p]
        ch = c / np.linalg.norm(c, axis=1)[:, None]
        nh = _perp(ch)
        u = self._offsets(q)
        A = r[k] + xi[:, None] * (r[k + 1] - r[k])
        X2 = A + (self.e_p[:, None] + u[:, 1:2]) * nh + u[:, 0:1] * ch
        return np.column_stack([X2, np.zeros(len(k))])

    def particle_jacobian(self, q):
        """dX/dq (3N, n) of :meth:`particle_positions`: the attachment point's (1 - xi, xi) on
        nodes k, k + 1, and the frame terms through the chord c = r_b - r_a, with
        dt/dc = (I - t t^T)/|c|, dn/dc = J dt/dc."""
        r = self.nodes(q)
        N = len(self.k_p)
        u = self._offsets(q)
        J = np.zeros((3 * N, 2 * r.shape[0]))
        Jl = np.zeros((3 * N, self.n - self.nr))
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        for p, (k, xi, ep, ka, kb) in enumerate(zip(self.k_p, self.xi_p, self.e_p, self.fa_p, self.fb_p)):
            c = r[kb] - r[ka]
            lc = np.linalg.norm(c)
            ch = c / lc
            dt = (np.eye(2) - np.outer(ch, ch)) / lc
            dX = (ep + u[p, 1]) * (rot @ dt) + u[p, 0] * dt      # d(frame terms)/dc
            rows = slice(3 * p, 3 * p + 2)
            J[rows, 2 * k:2 * k + 2] += (1 - xi) * np.eye(2)
            J[rows, 2 * k + 2:2 * k + 4] += xi * np.eye(2)
            J[rows, 2 * ka:2 * ka + 2] -= dX
            J[rows, 2 * kb:2 * kb + 2] += dX
            if Jl.shape[1]:
                Jl[rows, 2 * p] = ch
                Jl[rows, 2 * p + 1] = rot @ ch
        return np.hstack([J[:, self.free], Jl])

    def _angle_jacobian(self, q):
        """d theta_p / dq of each particle's section chord (the particle turns with it)."""
        r = self.nodes(q)
        N = len(self.k_p)
        J = np.zeros((N, 2 * r.shape[0]))
        for p, (ka, kb) in enumerate(zip(self.fa_p, self.fb_p)):
            c = r[kb] - r[ka]
            g = _perp(c) / (c @ c)
            J[p, 2 * ka:2 * ka + 2] -= g
            J[p, 2 * kb:2 * kb + 2] += g
        return np.hstack([J[:, self.free], np.zeros((N, self.n - self.nr))])

    def generalized_load(self, q, F, T):
        return self.particle_jacobian(q).T @ F.ravel() + self._angle_jacobian(q).T @ T[:, 2]

    def load_geometric_stiffness(self, q, F):
        """d(P(q)^T F)/dq at fixed F.  The frame terms of X_p are a t(c) + b n(c) with
        a = u_t, b = e_p + u_n; F . t(c) = F . c/|c| and F . n(c) = w . c/|c| (w = J^T F),
        whose c-Hessians are h(v) = -(v c^T + c v^T)/|c|^3 - (v.c)/|c|^3 I
        + 3 (v.c) c c^T/|c|^5; the mixed (c, u) terms are dt/dc^T F and dn/dc^T F.
        (The attachment point is linear in the nodes: no second derivative.)"""
        r = self.nodes(q)
        u = self._offsets(q)
        nfull = r.size
        Kf = np.zeros((nfull + self.n - self.nr,) * 2)
        Jt = np.array([[0.0, 1.0], [-1.0, 0.0]])  # J^T

        def hess(v, e, le):
            ve = float(v @ e)
            return (-(np.outer(v, e) + np.outer(e, v)) / le ** 3 - ve / le ** 3 * np.eye(2)
                    + 3.0 * ve * np.outer(e, e) / le ** 5)

        for p, (ep, ka, kb) in enumerate(zip(self.e_p, self.fa_p, self.fb_p)):
            a, b = float(u[p, 0]), float(ep + u[p, 1])
            if a == 0.0 and b == 0.0 and self.n == self.nr:
                continue
            c = r[kb] - r[ka]
            lc = float(np.linalg.norm(c))
            Fp = F[p, :2]
            H = a * hess(Fp, c, lc) + b * hess(Jt @ Fp, c, lc)
            ia, ib = slice(2 * ka, 2 * ka + 2), slice(2 * kb, 2 * kb + 2)
            Kf[ia, ia] += H
            Kf[ib, ib] += H
            Kf[ia, ib] -= H
            Kf[ib, ia] -= H
            if self.n > self.nr:
                ch = c / lc
                dt = (np.eye(2) - np.outer(ch, ch)) / lc
                # d/dc of (F.t) and (F.n): columns for u_t, u_n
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
        """Mean curvature of each edge (1/m) from the turning angles at its two ends.  With
        an elastic root (``joint_compliance``) the clamp angle is the joint's turn plus the
        material's bend of the half cell: only the latter, its share (h/2)/v_0 of the angle,
        is the first edge's curvature (the joint's turn would read as a kink of the matrix)."""
        c = getattr(self, "joint_compliance", 0.0)
        if c and self.ghost_start:
            phi = np.array(phi, float, copy=True)
            phi[..., 0] *= (self.h / 2) / self._vor()[0]
        return phi @ self._S.T / self.h
