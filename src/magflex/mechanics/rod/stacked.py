"""Every arm of a :class:`~magflex.mechanics.rod.network.RodNetwork` at once: the particles'
sections as index arrays into the arms' stacked body-frame nodes, so that the kinematics
(nodes, particle centres, their Jacobian) and the particles' load terms (the generalized
load of in-plane torques, the geometric stiffness of forces held fixed) are one vectorised
pass over all particles instead of one per arm -- the time integrator asks for them at every
Newton iteration.  A rotated frame carries the sections alike (the kernel
:func:`.kinematics.section_points` and the chord Hessians are rotation covariant), so the
arms' own frames never appear; the results equal the per-arm methods of the network to
round-off (tested)."""
from __future__ import annotations

import numpy as np

from .kinematics import section_load_terms, section_points
from .local import perp


class StackedArms:
    """The constant arrays of a network's sections (module docstring)."""

    def __init__(self, net):
        self.n = net.n
        self.Jn = net.node_jacobians()                        # (n_nodes, 2, n), constant
        self._flatJ = self.Jn.reshape(-1, net.n)
        self._base = np.vstack(net.arm_nodes(net.q0))         # body-frame nodes at q = 0
        first = np.cumsum([0] + [r.nodes0.shape[0] for r in net.rods])
        cat = lambda key, shift=False: np.concatenate(
            [getattr(r, key) + (first[k] if shift else 0) for k, r in enumerate(net.rods)])
        self.k, self.fa, self.fb = cat("k_p", True), cat("fa_p", True), cat("fb_p", True)
        self.xi, self.e = cat("xi_p"), cat("e_p")
        # the chord's Jacobian d(r_fb - r_fa)/dq (N, 2, n): constant
        self.D = self.Jn[self.fb] - self.Jn[self.fa]
        # the local offsets' (u_t, u_n) columns of q; -1 without local compliance
        self.off = np.full((len(self.xi), 2), -1)
        for k, r in enumerate(net.rods):
            if r.n > r.nr:
                s = net._q_slices[k].start + r.nr
                self.off[net._p_slices[k]] = s + np.arange(r.n - r.nr).reshape(-1, 2)
        self._with_off = np.nonzero(self.off[:, 0] >= 0)[0]

    def nodes(self, q):
        return self._base + (self._flatJ @ q).reshape(-1, 2)

    def _offsets(self, q):
        return np.where(self.off >= 0, q[np.maximum(self.off, 0)], 0.0)

    def kinematics(self, q):
        """(nodes (n_nodes, 2), particle centres (N, 2), dX/dq (N, 2, n)), body frame."""
        q = np.asarray(q, float)
        r = self.nodes(q)
        k, xi, Jn = self.k, self.xi, self.Jn
        X, t, nrm, dX = section_points(r, k, xi, self.fa, self.fb, self.e, self._offsets(q))
        J = (1.0 - xi)[:, None, None] * Jn[k] + xi[:, None, None] * Jn[k + 1] + np.matmul(dX, self.D)
        P = self._with_off
        if P.size:
            J[P, :, self.off[P, 0]] += t[P]
            J[P, :, self.off[P, 1]] += nrm[P]
        return r, X, J

    def load_terms(self, q, F, Tz, jacobian=True):
        """(Q (n,), K (n, n) or None): the generalized load of in-plane torques Tz (N,) N m
        on the particles (each turns with its section's chord: d theta = perp(c).dc/|c|^2)
        and, with ``jacobian``, the geometric stiffness d(P(q)^T F)/dq of body-frame forces
        F (N, 2) held fixed (the frame terms a t(c) + b n(c), a = u_t, b = e + u_n: chord
        Hessians of F.t and F.n, and the mixed chord-offset terms), as
        :meth:`RodNetwork.torque_load` and :meth:`RodNetwork.load_geometric_stiffness`."""
        q = np.asarray(q, float)
        r = self.nodes(q)
        c = r[self.fb] - r[self.fa]
        cc = np.einsum("pa,pa->p", c, c)
        g = perp(c) / cc[:, None]
        Q = np.einsum("p,pa,pan->n", np.asarray(Tz, float), g, self.D)
        if not jacobian:
            return Q, None
        H, G = section_load_terms(c, np.asarray(F, float)[:, :2], self.e, self._offsets(q))
        D2 = self.D.reshape(-1, self.n)                                   # (2N, n)
        K = D2.T @ np.matmul(H, self.D).reshape(-1, self.n)
        P = self._with_off
        if P.size:
            v = np.matmul(G[P], self.D[P]).reshape(-1, self.n)        # rows (u_t, u_n) per particle
            col = self.off[P].ravel()
            K[:, col] += v.T                 # (each offset is one particle's: no repeats)
            K[col, :] += v
        return Q, K
