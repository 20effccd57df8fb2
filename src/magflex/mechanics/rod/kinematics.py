"""Kinematics of the planar rod (mixed into :class:`~magflex.mechanics.rod.model.RodModel`):
nodes from the generalized coordinates, edges with the clamps' ghost edges, turning
angles, the particle centres carried by their edge's cross-section with the local
offsets, their exact Jacobian, the torque Jacobian and the geometric load stiffness."""
from __future__ import annotations

import numpy as np

from ...validate import fail
from .local import perp as _perp


_ROT = np.array([[0.0, -1.0], [1.0, 0.0]])   # +90 degrees: n = _ROT t


def _chord_hessian(v, c, lc):
    """(N, 2, 2) c-Hessians of v . c/|c| per row (v, c (N, 2); lc = |c|)."""
    ve = np.einsum("pa,pa->p", v, c)
    outer = v[:, :, None] * c[:, None, :]
    return (-(outer + outer.transpose(0, 2, 1)) / lc[:, None, None] ** 3
            - (ve / lc ** 3)[:, None, None] * np.eye(2)
            + (3.0 * ve / lc ** 5)[:, None, None] * (c[:, :, None] * c[:, None, :]))


def section_points(r, k, xi, fa, fb, e, u):
    """Particle centres carried by their sections, and their chord-frame derivatives.

    r (nn, 2) node positions (any frame that is a rotation and shift of the arm's), for
    each particle: the attachment edge k and fraction xi, its section's chord nodes fa, fb,
    its offset e across the strip and its local offsets u (N, 2) = (u_t, u_n).  Returns
    (X (N, 2), t (N, 2), n (N, 2), dX (N, 2, 2)): X = A + (e + u_n) n(c) + u_t t(c) with
    A = r_k + xi (r_(k+1) - r_k), c = r_fb - r_fa, t = c/|c|, n = J t, and dX = dX/dc
    (the frame terms: dt/dc = (I - t t^T)/|c|, dn/dc = J dt/dc), so that
    dX/dr_k = (1 - xi) I, dX/dr_(k+1) = xi I, dX/dr_fb = dX, dX/dr_fa = -dX (added up)."""
    c = r[fb] - r[fa]
    lc = np.sqrt(np.einsum("pa,pa->p", c, c))
    t = c / lc[:, None]
    n = _perp(t)
    b, a = (e + u[:, 1])[:, None], u[:, 0:1]
    X = r[k] + xi[:, None] * (r[k + 1] - r[k]) + b * n + a * t
    dt = (np.eye(2) - t[:, :, None] * t[:, None, :]) / lc[:, None, None]
    dX = b[:, :, None] * (_ROT @ dt) + a[:, :, None] * dt
    return X, t, n, dX


def section_load_terms(c, F, e, u):
    """The second-derivative terms of the load P(q)^T F of forces F (N, 2) held fixed on
    particles carried by their sections (:func:`section_points`; c (N, 2) the chords, e the
    offsets across the strip, u (N, 2) the local offsets): their frame terms are
    a t(c) + b n(c) with a = u_t, b = e + u_n, and F . n(c) = (J^T F) . c/|c| = -perp(F) . t.
    Returns (H (N, 2, 2), G (N, 2, 2)): H the chord Hessian of a F.t + b F.n (the Hessian
    h(v) = -(v c^T + c v^T)/|c|^3 - (v.c)/|c|^3 I + 3 (v.c) c c^T/|c|^5 of v.c/|c| is linear
    in v: one call), G[:, 0] = d(F.t)/dc and G[:, 1] = d(F.n)/dc, the mixed (chord, u_t)
    and (chord, u_n) terms.  Frame-covariant: any rotated frame of c and F."""
    lc = np.sqrt(np.einsum("pa,pa->p", c, c))
    a, b = u[:, 0], e + u[:, 1]
    H = _chord_hessian(a[:, None] * F - b[:, None] * _perp(F), c, lc)
    t = c / lc[:, None]
    dt = (np.eye(2) - t[:, :, None] * t[:, None, :]) / lc[:, None, None]
    G = np.stack([np.einsum("pba,pb->pa", dt, F), np.einsum("pba,pb->pa", _ROT @ dt, F)], axis=1)
    return H, G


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
        return self._edges_of(np.diff(r, axis=-2))

    def _edges_of(self, e):
        """The edges e (..., n, 2) with the clamps' ghost edges."""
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
        X2 = self._sections(q)[0]
        return np.column_stack([X2, np.zeros(len(X2))])

    def _sections(self, q):
        """:func:`section_points` of this rod's particles at q (its own frame)."""
        return section_points(self.nodes(q), self.k_p, self.xi_p, self.fa_p, self.fb_p,
                              self.e_p, self._offsets(q))

    def particle_jacobian(self, q):
        """dX/dq (3N, n) of :meth:`particle_positions`: the attachment point's (1 - xi, xi) on
        nodes k, k + 1, and the frame terms through the chord c = r_b - r_a, with
        dt/dc = (I - t t^T)/|c|, dn/dc = J dt/dc."""
        N, nn = len(self.k_p), self.nodes0.shape[0]
        _, ch, nh, dX = self._sections(q)
        # J4[p, node, :2, :] = dX_p / dr_node (the z row stays zero); each (p, node) pair
        # appears once per term, so plain fancy-index updates accumulate correctly
        J4 = self._attachment_jacobian(nn).copy()
        P = np.arange(N)
        J4[P, self.fa_p, :2] -= dX
        J4[P, self.fb_p, :2] += dX
        J = J4.transpose(0, 2, 1, 3).reshape(3 * N, 2 * nn)[:, self.free]
        if self.n == self.nr:
            return J
        Jl = np.zeros((N, 3, N, 2))
        Jl[P, :2, P, 0] = ch
        Jl[P, :2, P, 1] = nh
        return np.hstack([J, Jl.reshape(3 * N, 2 * N)])

    def _attachment_jacobian(self, nn):
        """(N, nn, 3, 2) constant part of the particle Jacobian: the attachment point
        A_p = (1 - xi) r_k + xi r_(k+1) (cached)."""
        J4 = getattr(self, "_J_attach", None)
        if J4 is None or J4.shape[1] != nn:
            N = len(self.k_p)
            J4 = np.zeros((N, nn, 3, 2))
            P = np.arange(N)
            J4[P, self.k_p, :2] += (1 - self.xi_p)[:, None, None] * np.eye(2)
            J4[P, self.k_p + 1, :2] += self.xi_p[:, None, None] * np.eye(2)
            self._J_attach = J4
        return J4

    def _angle_jacobian(self, q):
        """d theta_p / dq of each particle's section chord (the particle turns with it)."""
        r = self.nodes(q)
        N = len(self.k_p)
        J = np.zeros((N, r.shape[0], 2))
        c = r[self.fb_p] - r[self.fa_p]
        g = _perp(c) / np.einsum("pa,pa->p", c, c)[:, None]
        P = np.arange(N)
        J[P, self.fa_p] -= g
        J[P, self.fb_p] += g
        return np.hstack([J.reshape(N, -1)[:, self.free], np.zeros((N, self.n - self.nr))])

    def generalized_load(self, q, F, T):
        return self.particle_jacobian(q).T @ F.ravel() + self._angle_jacobian(q).T @ T[:, 2]

    def load_geometric_stiffness(self, q, F):
        """d(P(q)^T F)/dq at fixed F: the chord terms of :func:`section_load_terms` scattered
        to the chords' nodes and the local offsets.  (The attachment point is linear in the
        nodes: no second derivative.)"""
        r = self.nodes(q)
        nfull, N = r.size, len(self.k_p)
        nl = self.n - self.nr
        H, Gc = section_load_terms(r[self.fb_p] - r[self.fa_p], np.asarray(F, float)[:, :2],
                                   self.e_p, self._offsets(q))
        # H_p enters the blocks (a, a), (b, b) with +, (a, b), (b, a) with - of the chord's
        # nodes a, b: scattered with one bincount (pairs may repeat between particles)
        i = np.concatenate([self.fa_p, self.fb_p, self.fa_p, self.fb_p])
        j = np.concatenate([self.fa_p, self.fb_p, self.fb_p, self.fa_p])
        w = np.concatenate([H, H, -H, -H])                          # (4N, 2, 2)
        ab = np.arange(2)
        flat = ((2 * i[:, None, None] + ab[None, :, None]) * nfull
                + 2 * j[:, None, None] + ab[None, None, :])
        K4 = np.bincount(flat.ravel(), w.ravel(), minlength=nfull * nfull)
        Kf = np.zeros((nfull + nl,) * 2)
        Kf[:nfull, :nfull] = K4.reshape(nfull, nfull)
        if nl:
            g = np.swapaxes(Gc, 1, 2)         # (N, chord coordinate, u_t / u_n)
            G4 = np.zeros((nfull // 2, 2, N, 2))
            P = np.arange(N)
            G4[self.fb_p, :, P] += g          # (node, particle) pairs are unique per term
            G4[self.fa_p, :, P] -= g
            G = G4.reshape(nfull, nl)
            Kf[:nfull, nfull:] = G
            Kf[nfull:, :nfull] = G.T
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
