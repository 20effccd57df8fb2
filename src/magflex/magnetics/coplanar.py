"""Coplanar centres (every planar robot): the multipole solver's dense pair operator,
split by parity under the reflection through the plane and written in real form (mixed
into :class:`~magflex.magnetics.multipole._Interactions`).

Every pair operator keeps the parity (n + m) mod 2, and the potentials are real, so each
parity block is one real matrix, built once per geometry and degree by scaling
:func:`planar.planar_real_kernel`; one right-hand side (the forces) is solved by GMRES on
it (:func:`.krylov.dense_gmres`), many (the stiffness's columns) by one LU.  The mixin
reads the host's ``N``, ``planar``, ``d``, ``alpha``, ``ii``, ``jj``, ``Rt``, ``Rs`` and its
caches ``_dense`` and ``_lu``.
"""
from __future__ import annotations

import numpy as np

from . import harmonics as hm
from . import planar as pl
from .collinear import ORDER_ROUNDOFF
from .harmonics import pad as _pad
from .krylov import dense_gmres

#: coplanar solves: a parity block whose right-hand side is below this fraction of the
#: largest coefficient is round-off of an exact zero and is not solved (the threshold of
#: the collinear orders too)
PARITY_ROUNDOFF = ORDER_ROUNDOFF
#: coplanar centres use the dense parity blocks up to this many real unknowns per block
#: (8 spheres: degree 30; a block is then ~130 MB), the pair rotations above
PLANAR_MAX_UNKNOWNS = 4000
#: ... and for a single right-hand side (the forces) only up to this degree, unless the
#: blocks are built anyway (the stiffness): the dense build grows like L^4 per pair, the
#: rotations like L^3 (measured on 8 spheres: dense 9 ms vs 13 ms at degree 11, 34 vs 25 ms
#: at 16)
PLANAR_GMRES_DEGREE = 13


def _lu_factor(M):
    """LU factors of a dense matrix (no finiteness check: the matrices are built here)."""
    from scipy.linalg import lu_factor

    return lu_factor(M, check_finite=False)


class PlanarBlocks:
    """The dense parity blocks of coplanar centres; see the module docstring."""

    def _use_dense(self, L, batch):
        """Whether the dense parity blocks serve degree L: coplanar centres, blocks of at
        most ``PLANAR_MAX_UNKNOWNS``, and for one right-hand side (not ``batch``) a degree
        up to ``PLANAR_GMRES_DEGREE`` or blocks already built (see the constants)."""
        if not self.planar or self.N * pl.parity_layout(L, 0)[3]["n"].size > PLANAR_MAX_UNKNOWNS:
            return False
        return batch or L <= PLANAR_GMRES_DEGREE or (L, 0) in self._dense or (L, 1) in self._dense

    def _planar_operator(self, L, parity):
        """The pair operator on the coefficients of parity ``parity`` ((n + m) mod 2: even
        or odd under the reflection through the plane, which every pair operator keeps),
        source degrees 1..L, target degrees 1..L+1, in the real form of
        :func:`magflex.magnetics.planar.real_layout` (the potentials are real, so the orders m < 0 follow from
        m >= 0 and the operator is real: a real LU costs a quarter of a complex one).

        Returns a dict: ``rows`` / ``cols`` (real layouts of the targets / sources, see
        :func:`magflex.magnetics.planar.real_layout`; the first ``cols`` rows are those of degree <= L) and ``T``
        (N, rows, N, cols), zero on the diagonal blocks.  Built once per geometry, degree
        and parity by scaling :func:`harmonics.planar_translation_kernel`."""
        key = (L, parity)
        if key not in self._dense:
            rows, cols, rl, cl = pl.parity_layout(L, parity)
            Q = pl.planar_real_kernel(L, parity)                      # (4, rows, cols)
            # the pair's distance and azimuth alpha: T_p = sum_k diag(a_k) Q_k diag(b_k) with
            # a = t_row (cos, sin, cos, sin)(alpha |m_row|), b = t_col (cos, sin, sin, cos)(alpha |m_col|)
            # (see planar.planar_real_kernel).  Reciprocity: the reversed pair (alpha + pi,
            # radii swapped) is the same block times (-1)^(m_row + m_col)
            # (Rt/Rs)^(n_col + 3 - n_row), so only one of each pair is built
            fwd, rev = self._reciprocal_pairs()
            d = self.d[fwd, None]
            Rt, Rs, alpha = self.Rt[fwd], self.Rs[fwd], self.alpha[fwd]
            tr = (Rt[:, None] / d) ** rl["n"]
            tc = (Rs[:, None] / d) ** (cl["n"] + 1) * (Rs / Rt)[:, None]
            ar, ac = np.outer(alpha, rl["m"]), np.outer(alpha, cl["m"])
            cr, sr, cc, sc = tr * np.cos(ar), tr * np.sin(ar), tc * np.cos(ac), tc * np.sin(ac)
            # each (Re/Im row, Re/Im column) block has two of the four terms
            Tr = np.empty((fwd.size, tr.shape[1], tc.shape[1]))
            for r0, r1, ri in rl["runs"]:
                R = slice(r0, r1)
                for c0, c1, ci in cl["runs"]:
                    Cs = slice(c0, c1)
                    k, (bc, bs) = (0, (cc, sc)) if ri == ci else (2, (sc, cc))
                    blk = Tr[:, R, Cs]
                    np.multiply(cr[:, R, None] * Q[k][R, Cs], bc[:, None, Cs], out=blk)
                    blk += sr[:, R, None] * Q[k + 1][R, Cs] * bs[:, None, Cs]
            T4 = np.zeros((self.N, Tr.shape[1], self.N, Tr.shape[2]))
            T4[self.ii[fwd], :, self.jj[fwd], :] = Tr
            if rev.size:
                S = (-1.0) ** np.add.outer(rl["m"], cl["m"])
                if np.any(Rt != Rs):
                    S = S[None] * (Rt / Rs)[:, None, None] ** np.add.outer(-rl["n"], cl["n"] + 3)[None]
                T4[self.ii[rev], :, self.jj[rev], :] = Tr * S
            self._dense[key] = {"rows": rl, "cols": cl, "packed_rows": rows, "packed_cols": cols,
                                "T": T4}
        return self._dense[key]

    def _reciprocal_pairs(self):
        """(fwd, rev): indices of the pairs i < j and of their reversed pairs (j, i) in
        ``ii``, ``jj`` (every pair has its reverse: all ordered pairs); else (all, none)."""
        if getattr(self, "_recip", None) is None:
            where = {(int(i), int(j)): p for p, (i, j) in enumerate(zip(self.ii, self.jj))}
            fwd = np.nonzero(self.ii < self.jj)[0]
            rev = np.array([where.get((int(self.jj[p]), int(self.ii[p])), -1) for p in fwd], int)
            if fwd.size * 2 != self.ii.size or np.any(rev < 0):
                fwd, rev = np.arange(self.ii.size), np.zeros(0, int)
            self._recip = (fwd, rev)
        return self._recip

    def _planar_matrix(self, B, L, parity):
        """The real parity block M = I - B T at degree L."""
        op = self._planar_operator(L, parity)
        nc = op["cols"]["n"].size
        Bc = B[:, op["cols"]["n"]]                     # (N, nc): rows of degree <= L
        M = (-Bc[:, :, None, None] * op["T"][:, :nc]).reshape(self.N * nc, self.N * nc)
        M[np.diag_indices_from(M)] += 1.0
        return M

    def _planar_lu(self, B, L, parity):
        """(M, LU) of the parity block M = I - B T at degree L (cached per response B)."""
        key = ("planar", L, parity, B.tobytes())
        if key not in self._lu:
            M = self._planar_matrix(B, L, parity)
            self._lu[key] = (M, _lu_factor(M))
        return self._lu[key]

    def _solve_planar(self, B, rhs, tol=None, x0=None, residual=True):
        """Solve (I - B T) a = rhs for coplanar centres, rhs (..., N, L+1, 2L+1) the
        coefficients of real potentials (a_n,-m = (-1)^m conj(a_nm)), per parity block in
        real form.  With ``tol`` (one right-hand side: the forces) GMRES on the dense block
        from ``x0`` (a BLAS matrix-vector product per iteration: cheaper than a
        factorisation for one solve), unless the block is already factorised; without, a
        real LU shared by every right-hand side (the stiffness's columns).  A parity block
        whose right-hand side is round-off (below ``PARITY_ROUNDOFF`` of the largest
        coefficient: e.g. the odd block of in-plane moves, which the rotations leave at
        ~1e-17) is not solved.  Returns (a, relative residual of the real system (0 unless
        ``residual``), GMRES iterations, ok)."""
        from scipy.linalg import lu_solve

        N, L = self.N, rhs.shape[-2] - 1
        n_c, m_c = hm.packed_degrees(L)
        a = np.zeros_like(rhs)
        res_max, its, ok = 0.0, 0, True
        scale = float(np.max(np.abs(rhs)))
        for parity in (0, 1):
            _, pc, _, cl = pl.parity_layout(L, parity)
            x = pl.to_real(rhs[..., :, n_c[pc], L + m_c[pc]], cl)   # (..., N, nc)
            if not np.max(np.abs(x), initial=0.0) > PARITY_ROUNDOFF * scale:
                continue      # (an in-plane field never excites the odd parity)
            b = x.reshape(-1, N * cl["n"].size).T
            key = ("planar", L, parity, B.tobytes())
            if tol is not None and key not in self._lu and b.shape[1] == 1:
                M = self._planar_matrix(B, L, parity)
                g0 = None
                if x0 is not None:
                    g0 = pl.to_real(_pad(x0, L)[:, n_c[pc], L + m_c[pc]], cl).ravel()
                sol, k, conv = dense_gmres(M, b[:, 0], x0=g0, rtol=tol, restart=200, max_cycles=50)
                sol = sol[:, None]
                its += k
                ok = ok and conv
            else:
                M, lu = self._planar_lu(B, L, parity)
                sol = lu_solve(lu, b, check_finite=False)
            if residual:
                res = np.linalg.norm(M @ sol - b) / max(np.linalg.norm(b), 1e-300)
                res_max = max(res_max, float(res))
            a[..., :, n_c[pc], L + m_c[pc]] = pl.from_real(sol.T.reshape(x.shape), cl)
        return a, res_max, its, ok

    def _total_planar(self, a, Lout):
        """:meth:`total` with the dense parity blocks (``a`` of degree La >= Lout - 1, the
        coefficients of real potentials)."""
        La = a.shape[-2] - 1
        N = self.N
        n_c, m_c = hm.packed_degrees(La)
        n_r, m_r = hm.packed_degrees(La + 1)
        out = np.zeros(a.shape[:-3] + (N, Lout + 1, 2 * Lout + 1), dtype=complex)
        for parity in (0, 1):
            pr, pc, _, cl = pl.parity_layout(La, parity)
            x = pl.to_real(a[..., :, n_c[pc], La + m_c[pc]], cl)
            if not np.any(x):
                continue
            op = self._planar_operator(La, parity)
            key = ("rows", La, parity, Lout)
            if key not in self._dense:           # the rows up to degree Lout, as one matrix
                keep_r = op["rows"]["n"] <= Lout
                keep_c = n_r[pr] <= Lout
                Tk = op["T"] if keep_r.all() else op["T"][:, keep_r]   # (no copy for all rows)
                self._dense[key] = (Tk.reshape(N * int(keep_r.sum()), -1),
                                    pl.restrict_layout(op["rows"], keep_r, keep_c), pr[keep_c])
            Tm, rl, r = self._dense[key]
            y = (x.reshape(-1, x.shape[-2] * x.shape[-1]) @ Tm.T).reshape(x.shape[:-1] + (-1,))
            out[..., :, n_r[r], Lout + m_r[r]] = pl.from_real(y, rl)
        return out
