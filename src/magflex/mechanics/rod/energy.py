"""Elastic energy of the planar rod and its gradient and tangent (mixed into
:class:`~magflex.mechanics.rod.model.RodModel`): stretching with the matrix law's
incompressible uniaxial response, integrated over the width at Gauss fibres; bending with
the Voronoi turning-angle energy; stretch-bending coupling of eccentric stiff sections;
the local offsets' quadratic energy.  The tangent is a coloured central difference of the
exact gradient."""
from __future__ import annotations

import numpy as np

from ...errors import MechanicsConvergenceError
from .local import perp as _perp

# fibres across the width (5-point Gauss-Legendre, y = y_g w/2), in mirror pairs so that a
# straight strip's fibre moment is exactly zero (round-off asymmetry grows along a path)
_YG, _WG = np.polynomial.legendre.leggauss(5)
_YG = np.array([-_YG[4], -_YG[3], 0.0, _YG[3], _YG[4]])
_WG = np.array([_WG[4], _WG[3], _WG[2], _WG[3], _WG[4]])


class EnergyMixin:
    """Rod energy, gradient and tangent; see the module docstring."""

    def _set_neutral_axis(self, zeta):
        """Over a particle at offset e_p the stiff section's neutral axis lies at
        y_c = zeta e_p (0 <= zeta <= 1, towards the iron): the edge's axial strain is taken
        there, delta = lambda - 1 - y_c kappa (kappa: the edge's mean curvature), which
        couples stretching and bending as an eccentric stiff inclusion does."""
        yc = np.zeros(self.ne)
        own = self._owner >= 0
        if self.EA.max() > self.E * self.w * self.t:     # (particle edges are stiffened)
            yc[own] = float(zeta) * self.e_p[self._owner[own]]
        self.neutral_axis_shift = float(zeta)
        self._yc = yc if np.any(yc != 0) else None
        if hasattr(self, "_colors"):
            del self._colors

    def _stretch_eff(self, lam, phi):
        """Axial stretch at each edge's neutral axis: lambda - y_c kappa (y_c = 0: lambda)."""
        if self._yc is None:
            return lam
        return lam - self._yc * self._kappa_edges(phi)

    def _fibre_stretches(self, lam, phi):
        """(..., nf, 5) stretches lambda - y_g kappa at the Gauss points y_g across the width
        of the matrix edges (``self._fibre``)."""
        f = self._fibre
        return lam[..., f, None] - _YG * (self.w / 2) * self._kappa_edges(phi)[..., f, None]

    def _axial(self, lam, phi):
        """(axial force per edge N = (1/h) dE/dlambda, dE/dphi of the stretch-bending terms
        or None), batched over leading axes.  Matrix edges with the matrix law
        integrate it over the width (fibres), less the linear bending the nodes already
        carry; calibrated particle edges take their strain at the shifted neutral axis."""
        yc, f = self._yc, self._fibre
        if yc is None and f is None:
            return self._axial_force(lam), None
        kap = self._kappa_edges(phi)
        # (the fibre edges' force is the width integral below: not the law at one stretch)
        N = self._axial_force(lam if yc is None else lam - yc * kap, skip=f)
        v = np.zeros_like(N)          # (1/h) dE/dkappa per edge
        if yc is not None:
            c = self._yc_edges()
            v[..., c] -= N[..., c] * yc[c]
        if f is not None:
            kf = kap[..., f]
            lg = lam[..., f, None] - _YG * (self.w / 2) * kf[..., None]
            P = self._c * self.mat.uniaxial_nominal_stress(lg)
            half = self.t * self.w / 2
            N[..., f] = half * (_WG[2] * P[..., 2] + _WG[3] * (P[..., 1] + P[..., 3])
                                + _WG[4] * (P[..., 0] + P[..., 4]))
            # the fibres' moment (mirror pairs: exactly 0 for kappa = 0) less the node
            # bending's linear part
            y3, y4 = _YG[3] * self.w / 2, _YG[4] * self.w / 2
            v[..., f] += (half * (_WG[3] * y3 * (P[..., 1] - P[..., 3]) + _WG[4] * y4 * (P[..., 0] - P[..., 4]))
                          - self.EI0 * kf)
        g = v @ self._S            # d kappa_k / d phi_j = S[k, j] / h
        if getattr(self, "joint_compliance", 0.0) and self.ghost_start:
            g[..., 0] *= (self.h / 2) / self._vor()[0]   # (the clamp angle's material share)
        return N, g

    def _yc_edges(self):
        """The edges with a shifted neutral axis (y_c != 0), kept with ``_yc``."""
        memo = getattr(self, "_yc_memo", None)
        if memo is None or memo[0] is not self._yc:
            memo = self._yc_memo = (self._yc, self._yc != 0)
        return memo[1]

    def _gradient_full(self, r):
        """dE/dr (..., n+1, 2) for node coordinates r (..., n+1, 2): batched over leading
        axes (the tangent evaluates all its coloured perturbations in one call)."""
        e = np.diff(r, axis=-2)
        E = self._edges_of(e)
        ee = np.einsum("...i,...i->...", E, E)
        off = 1 if self.ghost_start else 0
        le = np.sqrt(ee[..., off:off + self.ne])
        a, b = E[..., :-1, :], E[..., 1:, :]
        phi = np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], np.sum(a * b, axis=-1))
        N, dphi = self._axial(le / self.h, phi)
        m = self._EI_nodes() * phi / self._vor()                # dE_b/dphi
        if dphi is not None:
            m = m + dphi
        # phi = theta_b - theta_a, d theta/de = perp(e)/|e|^2: per edge, the turning
        # angles at its two ends (ghost edges are fixed, their share is dropped)
        pE = _perp(E) / ee[..., None]
        w = np.zeros(E.shape[:-1])
        w[..., :-1] -= m
        w[..., 1:] += m
        fe = (N / le)[..., None] * e + (w[..., off:off + self.ne, None] * pE[..., off:off + self.ne, :])
        g = np.zeros_like(r)
        g[..., :-1, :] -= fe
        g[..., 1:, :] += fe
        return g

    def _axial_force(self, lam, skip=None):
        """Axial force (N) of each edge at (effective) stretch lam: EA (lam - 1), or with the
        matrix law (EA / E) c P(lam) on the matrix edges and the calibrated (not rigid)
        particle edges; rigid edges over particles stay linear.  ``skip``: edges (a mask)
        whose force the caller sets itself (the law is not evaluated there)."""
        N = self.EA * (lam - 1.0)
        if self.axial_law == "law":
            s = self._mr if skip is None else self._law_edges(skip)
            N[..., s] = (self.EA[s] / self.E) * self._c * self.mat.uniaxial_nominal_stress(lam[..., s])
        return N

    def _law_edges(self, skip):
        """The matrix-law edges less ``skip`` (kept for the last ``skip``)."""
        memo = getattr(self, "_law_memo", None)
        if memo is None or memo[0] is not skip or memo[1] is not self._mr:
            memo = self._law_memo = (skip, self._mr, self._mr & ~skip)
        return memo[2]

    def _axial_energy(self, lam):
        U = 0.5 * self.EA * self.h * (lam - 1.0) ** 2
        if self.axial_law == "law":
            s = self._mr
            U[s] = (self.EA[s] / self.E) * self.h * self._c * self.mat.uniaxial_energy(lam[s])
        return U

    def _EI_nodes(self):
        """Bending stiffness at each turning-angle node (harmonic mean of its edges); kept
        while ``EI_edge`` is the same array (it is set once, at construction)."""
        memo = getattr(self, "_EI_nodes_memo", None)
        if memo is not None and memo[0] is self.EI_edge:
            return memo[1]
        EIe = self.EI_edge
        if self.ghost_start:
            EIe = np.concatenate([[EIe[0]], EIe])
        if self.ghost_end:
            EIe = np.concatenate([EIe, [EIe[-1]]])
        out = 2.0 / (1.0 / EIe[:-1] + 1.0 / EIe[1:])
        out.flags.writeable = False
        self._EI_nodes_memo = (self.EI_edge, out)
        return out

    def energy(self, q):
        r = self.nodes(q)
        lam = np.linalg.norm(np.diff(r, axis=0), axis=1) / self.h
        phi = self._turning_angles(r)
        U = self._axial_energy(self._stretch_eff(lam, phi))
        if self._fibre is not None:
            f = self._fibre
            lg = self._fibre_stretches(lam, phi)
            W = self._c * self.mat.uniaxial_energy(lg)
            U[f] = (self.h * self.t * self.w / 2 * (W @ _WG)
                    - 0.5 * self.h * self.EI0 * self._kappa_edges(phi)[f] ** 2)
        Es = float(np.sum(U))
        ul = np.asarray(q, float)[self.nr:]
        return Es + 0.5 * np.sum(self._EI_nodes() * phi ** 2 / self._vor()) + 0.5 * ul @ self.K_loc @ ul

    def _vor(self):
        """Voronoi length of each turning-angle node: h inside, h/2 at a clamp (the ghost
        edge stands for the clamped tangent at the end point itself); kept while the
        joint compliance and ``EI_edge`` are those it was computed with."""
        key = (getattr(self, "joint_compliance", 0.0), self._EI_nodes())
        memo = getattr(self, "_vor_memo", None)
        if memo is not None and memo[0][0] == key[0] and memo[0][1] is key[1]:
            return memo[1]
        n_ang = self.ne - 1 + int(self.ghost_start) + int(self.ghost_end)
        v = np.full(n_ang, self.h)
        if self.ghost_start:
            # an elastic root (joint_compliance c, rad per N m, in series with the clamp's
            # half cell): the clamp angle's stiffness EI/(h/2) becomes 1/(h/(2 EI) + c)
            v[0] = self.h / 2 + self._EI_nodes()[0] * getattr(self, "joint_compliance", 0.0)
        if self.ghost_end:
            v[-1] = self.h / 2
        v.flags.writeable = False
        self._vor_memo = (key, v)
        return v

    def internal(self, q, tangent=True):
        """(f_int, K).  K by central differences of the exact gradient (all perturbations in
        one batched gradient evaluation), with the band
        structure used: node i's gradient depends on nodes i-2..i+2 only (i-3..i+3 with the
        stretch-bending coupling), so DOFs whose nodes are 5 (7) apart are perturbed
        together (10 (14) gradient pairs instead of 2n).  (One-sided differences, half
        the gradients, were tried for the time integrator's Newton matrices: their ~1e-6
        relative error against the rods' axial-to-bending stiffness ratio slowed Newton by
        10% on the swimmer.)"""
        q = np.asarray(q, float)
        batch = q.shape[:-1]          # (q may be a batch (B, n): f (B, n), K (B, n, n))
        r = self._nodes_of(q)
        if self.stretch_floor is not None:
            phi = self._turning_angles(r)
            lam_e = np.linalg.norm(np.diff(r, axis=-2), axis=-1) / self.h
            lam = self._stretch_eff(lam_e, phi)[..., self._mr].ravel()
            if self._fibre is not None:
                lam = np.concatenate([lam, self._fibre_stretches(lam_e, phi).ravel()])
            if lam.size and lam.min() < self.stretch_floor:
                raise MechanicsConvergenceError(
                    f"rod: matrix compressed to a stretch of {lam.min():.4f}, below the "
                    f"matrix law's zero-stress stretch {self.stretch_floor:.4f} (collapse)")
        ul = q[..., self.nr:]
        if not tangent:
            g = self._gradient_full(r).reshape(batch + (-1,))[..., self.free]
            return self._with_local(g, ul), None
        nr = self.nr
        if not hasattr(self, "_colors"):
            node = self.free // 2
            # with the stretch-bending coupling an edge's energy reaches one node further
            band = 2 if (self._yc is None and self._fibre is None) else 3
            near = np.abs(node[:, None] - node[None, :]) <= band   # nodes within the band
            self._colors = []
            period = 2 * band + 1
            for color in range(2 * period):
                sel = np.nonzero((node % period) * 2 + self.free % 2 == color)[0]
                if sel.size:
                    # the column each row belongs to within this colour (at most one)
                    owner = np.full(nr, -1)
                    for c in sel:
                        owner[near[:, c]] = c
                    self._colors.append((sel, np.nonzero(owner >= 0)[0], owner[owner >= 0]))
            # every colour's (row, column) entries at once: K[rows, cols] = dG[colour, rows]
            self._color_entries = tuple(np.concatenate(v) for v in zip(
                *[(np.full(rows.size, k), rows, cols) for k, (_, rows, cols) in enumerate(self._colors)]))
        K = np.zeros(batch + (self.n, self.n))
        h = 1e-7 * self.L
        nc = len(self._colors)
        D = np.zeros((nc, self.n))
        for k, (sel, _, _) in enumerate(self._colors):
            D[k, sel] = h
        # the perturbed states and, last, q itself: one batched gradient
        qb = q[..., None, :]
        Z = np.concatenate([qb + D, qb - D, qb], axis=-2)
        G = self._gradient_full(self._nodes_of(Z)).reshape(Z.shape[:-1] + (-1,))[..., self.free]
        f = G[..., 2 * nc, :]
        ck, rows, cols = self._color_entries
        K[..., rows, cols] = (G[..., ck, rows] - G[..., nc + ck, rows]) / (2 * h)
        K = 0.5 * (K + np.swapaxes(K, -1, -2))
        K[..., nr:, nr:] = self.K_loc
        return self._with_local(f, ul), K

    def _nodes_of(self, q):
        """Nodes (..., n + 1, 2) of generalized coordinates q (..., n)."""
        if q.ndim == 1:
            return self.nodes(q)
        r = np.broadcast_to(self.nodes0.ravel(), q.shape[:-1] + (self.nodes0.size,)).copy()
        r[..., self.free] += q[..., :self.nr]
        return r.reshape(q.shape[:-1] + self.nodes0.shape)

    def _with_local(self, f, ul):
        """The rod DOFs' gradient f (..., nr) with the local offsets' K_loc u appended."""
        return np.concatenate([f, ul @ self.K_loc.T], axis=-1) if self.n > self.nr else f
