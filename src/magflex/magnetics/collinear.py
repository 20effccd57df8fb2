"""Centres on one line: the multipole solver's pair operator per order m.

In the solver frame the line is the z axis, every pair re-expansion is an axial
translation and keeps the order m, so the unknowns of each order |m| (Re and Im of the
orders +m and -m, every sphere, degrees max(|m|, 1)..L) solve one small dense real
system.  :class:`LineInteractions` holds those blocks for one geometry; the parts that
depend on the degree alone are cached at module level (:func:`order_factors`).

The solver's small cases (two to a few spheres, degree ~20-30) cost numpy call overhead
rather than arithmetic, so a solve also returns the pair field sum_j T_ij a_j to degree
L + 1 (what the forces need) from the same blocks, without gathering the solution again.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from . import harmonics as hm

#: an order whose largest coefficient is below this fraction of the largest one is
#: round-off of an exact zero and is not solved for (the coplanar parity blocks use the
#: same threshold, ``multipole.PARITY_ROUNDOFF``)
ORDER_ROUNDOFF = 1e-13


def orders(c):
    """The orders |m| of c (..., L+1, 2L+1) above round-off, ascending: an order whose
    largest coefficient is below ``ORDER_ROUNDOFF`` of the largest one is round-off of
    an exact zero (e.g. m = +-1 of a field along the axis after the frame rotation,
    ~1e-17) and is not solved for (its solution is ~1e-17 of the answer)."""
    L = c.shape[-2] - 1
    size = np.abs(c.reshape(-1, 2 * L + 1)).max(axis=0)
    size = np.maximum(size[L:], size[L::-1])
    top = size.max()
    return np.flatnonzero(size > ORDER_ROUNDOFF * top) if top > 0 else size[:0].astype(int)


def _columns(L, mm):
    """The columns of the orders +-mm in a (.., L+1, 2L+1) layout, as a slice (a view)."""
    return slice(L, L + 1) if mm == 0 else slice(L - mm, L + mm + 1, 2 * mm)


@lru_cache(maxsize=128)
def order_factors(L, mm):
    """The geometry-free factors of the order-``mm`` pair operator at degree L: (F, lo)
    with F (nd + 1, nd) the axial translation factors of :func:`harmonics.axial_factors`
    for target degrees lo..L+1 and source degrees lo..L, lo = max(mm, 1).  Cached per
    (L, mm) because they are the same for every geometry (every call of the solver; a
    call needs two or three degrees of a few orders)."""
    lo = max(mm, 1)
    F = np.ascontiguousarray(hm.axial_factors(L + 1)[mm][lo - mm:, lo - mm:L + 1 - mm])
    F.setflags(write=False)
    return F, lo


class LineInteractions:
    """Pair operators of N centres on the frame's z axis, per order, for one geometry.

    ``ii``, ``jj``: the ordered pairs (target, source); ``d`` their distances, ``flip``
    whether the target lies at -z from the source, ``Rt``, ``Rs`` the radii of target
    and source.  Blocks are built on first use per (degree, order) and kept; a degree
    below the one passed to :meth:`reserve` takes a sub-block of that degree's blocks
    (their entries do not depend on the degree), so the adaptive loop's first two
    degrees cost one build.
    """

    def __init__(self, N, ii, jj, d, flip, Rt, Rs):
        self.N, self.ii, self.jj = N, ii, jj
        # the pair scalings are powers (Rt/d)^k of the target degree k and (Rs/d)^(n+1)
        # Rs/Rt of the source degree n, times (-1)^(k+n) for a pair translated along -z
        # (the parity of the axial factors): signed bases give that sign exactly
        sign = np.where(flip, -1.0, 1.0)
        self._base_t = (sign * Rt / d)[:, None]
        self._base_s = (sign * Rs / d)[:, None]
        self._factor = (sign * Rs / Rt)[:, None]
        self._ops = {}
        self._reserved = 0

    def reserve(self, L):
        """Build the blocks to at least degree L from now on (the caller will need L)."""
        self._reserved = max(self._reserved, int(L))

    def operator(self, L, mm):
        """(T, T2, lo): the order-``mm`` pair operator at degree L, T (N, nd + 1, N, nd)
        from source degrees lo..L to target degrees lo..L + 1 (the extra row serves the
        field to degree L + 1), zero on the diagonal blocks, and T2 the same as an
        (N (nd + 1), N nd) matrix (a view).  One vectorised build over the pairs."""
        key = (L, mm)
        if key not in self._ops and self._reserved > L:
            T, _, lo = self.operator(self._reserved, mm)
            nd = L + 1 - lo
            T = np.ascontiguousarray(T[:, :nd + 1, :, :nd])
            self._ops[key] = (T, T.reshape(self.N * (nd + 1), self.N * nd), lo)
        if key not in self._ops:
            F, lo = order_factors(L, mm)
            k = np.arange(lo, L + 2)
            s_in = self._base_t ** k                          # (P, nd + 1), target degrees
            s_out = self._base_s ** (k[1:]) * self._factor    # (P, nd), source degrees + 1
            Tp = s_in[:, :, None] * F[None] * s_out[:, None, :]
            T = np.zeros((self.N, F.shape[0], self.N, F.shape[1]))
            T[self.ii, :, self.jj, :] = Tp
            self._ops[key] = (T, T.reshape(self.N * F.shape[0], self.N * F.shape[1]), lo)
        return self._ops[key]

    def solve(self, B, rhs, field=True, present=None):
        """Solve (I - B T) a = rhs, rhs (N, L+1, 2L+1) or a batch (K, N, L+1, 2L+1), per
        order |m| present in rhs: one dense real solve of every right-hand side (Re and
        Im of the orders +-m, every batch member) per order.  ``present``: the
        :func:`orders` of rhs when the caller has them from a smaller array (the
        solver's right-hand side lives in degrees <= 2).  Returns (a, P, residual): with
        ``field``, P = sum_j T_ij a_j to degree L + 1 (degree 0 left at zero: a
        constant potential, which no force, moment or energy uses), else None; the
        residual is the largest relative residual of the real systems."""
        N, L = self.N, rhs.shape[-2] - 1
        rb = rhs.reshape((-1,) + rhs.shape[-3:])          # (K, N, L+1, 2L+1)
        K = rb.shape[0]
        a = np.zeros(rb.shape, dtype=complex)
        P = np.zeros((K, N, L + 2, 2 * L + 3), dtype=complex) if field else None
        res_max = 0.0
        for mm in orders(rb) if present is None else present:
            T, T2, lo = self.operator(L, mm)
            nd = L + 1 - lo
            cols = _columns(L, mm)
            # M = I - B T on this order's unknowns (sphere-major, then degree)
            M = (B[:, lo:, None, None] * T[:, :nd]).reshape(N * nd, N * nd)
            np.negative(M, out=M)
            M.reshape(-1)[::N * nd + 1] += 1.0
            # right-hand sides as real columns (Re, Im adjacent: the solution views back
            # as complex), ordered (batch member, order +-m)
            r = np.ascontiguousarray(rb[:, :, lo:, cols].transpose(1, 2, 0, 3))   # (N, nd, K, nc)
            nc = r.shape[-1]
            rr = r.view(float).reshape(N * nd, 2 * K * nc)
            sol = np.linalg.solve(M, rr)
            d = M @ sol
            d -= rr
            res = math.sqrt(float(np.vdot(d, d))) / max(math.sqrt(float(np.vdot(rr, rr))), 1e-300)
            res_max = max(res_max, res)
            a[:, :, lo:, cols] = sol.view(complex).reshape(N, nd, K, nc).transpose(2, 0, 1, 3)
            if field:
                y = (T2 @ sol).view(complex).reshape(N, nd + 1, K, nc)
                P[:, :, lo:, _columns(L + 1, mm)] = y.transpose(2, 0, 1, 3)
        a = a.reshape(rhs.shape)
        if field:
            P = P.reshape(rhs.shape[:-2] + P.shape[-2:])
        return a, P, res_max

    def total(self, a, Lout):
        """sum_j T_ij a_j for every i with Lout = La + 1, ``a`` (N, La+1, 2La+1) or a batch
        (K, N, ...), from the cached per-order blocks (degree 0 left at zero)."""
        La = a.shape[-2] - 1
        N = self.N
        ab = a.reshape((-1,) + a.shape[-3:])
        K = ab.shape[0]
        out = np.zeros((K, N, Lout + 1, 2 * Lout + 1), dtype=complex)
        for mm in orders(ab):
            _, T2, lo = self.operator(La, mm)
            nd = La + 1 - lo
            x = np.ascontiguousarray(ab[:, :, lo:, _columns(La, mm)].transpose(1, 2, 0, 3))
            nc = x.shape[-1]
            y = (T2 @ x.view(float).reshape(N * nd, 2 * K * nc)).view(complex)   # (Re, Im) pairs
            out[:, :, lo:, _columns(Lout, mm)] = y.reshape(N, nd + 1, K, nc).transpose(2, 0, 1, 3)
        return out.reshape(a.shape[:-3] + out.shape[1:])
