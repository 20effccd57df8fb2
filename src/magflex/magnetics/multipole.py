"""Exact multipole solution for N permeable spheres in an applied field.

Each sphere i carries an outgoing expansion a_i (degree 1..L) and sees a regular
(local) field A_i = A0_i + sum_j T_ij a_j, where A0_i is the applied field about its
centre (degree <= 2: value and gradient) and T_ij re-expands sphere j's outgoing
field about sphere i (rotate so the pair axis is z, translate axially, rotate back).
A sphere of relative permeability mu answers with a_n = B_n A_n,
B_n = -n (mu - 1)/(n mu + n + 1) (all orders m), so the unknowns solve
``(I - B T) a = B A0``.

* Collinear arrangements (every case of the paper's Figs. 9-12) are solved in a frame
  with the line along z, where orders m decouple: a small dense real system per m
  (:mod:`magflex.magnetics.collinear`).  These cases are small (a 2-sphere force at rtol
  1e-6 is two solves of 42 and 56 real unknowns), so their cost is numpy call overhead:
  everything that depends on the degree alone is cached at module level, the applied
  field and right-hand side are built once in degrees <= 2 and padded, and the first two
  degrees share one build of the pair blocks.
* Coplanar arrangements (the planar robots) are solved in a frame with the plane's normal
  along z: every pair operator is one precomputed matrix scaled by the pair's distance and
  azimuth, it keeps the parity (n + m) mod 2 under the reflection through the plane and
  maps real potentials to real potentials: each parity block is a real dense matrix, solved
  by GMRES with BLAS products for the forces and by one LU for all stiffness columns.  Large
  blocks (high degree) go back to the general path (``coplanar.PLANAR_MAX_UNKNOWNS``,
  ``coplanar.PLANAR_GMRES_DEGREE``).
* General 3D arrangements use GMRES on the full pair operator (``interactions="exact"``),
  or, for many spheres, on the truncated operator of :mod:`magflex.magnetics.largen`
  (``interactions="truncated"``): each pair at the degree its distance needs (an error
  estimate per pair, within rtol), far pairs as point dipoles.  ``"auto"`` (default) takes
  it for general 3D arrangements of at least ``AUTO_TRUNCATED_N`` spheres.
* The degree L is raised until the forces change by less than ``rtol`` (relative to
  the largest force) between two degrees; the last change is reported as the error
  estimate.  Convergence is geometric, so the estimate is conservative.
* Saturating materials: each sphere gets a uniform secant permeability evaluated at
  its mean interior field, iterated to a fixed point (until every sphere's dipole response
  (mu - 1)/(mu + 2) changes by less than ``saturation_rtol``, relative).  This is an approximation: it
  ignores the local saturation of the poles at close gaps (compare method="fem").

Forces: F_z = -mu0 H^2 R^2 sum_k (2k+1) c_{k+1,m} Re(A_{k+1,m} conj(a_{k,m})) with
c_{n,m} = sqrt((2n+1)(n^2-m^2)/(2n-1)), and x, y by rotating the frame.  It is the
force on the sphere's (frozen) magnetization in the field of everything else.
"""
from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np
from scipy.sparse.linalg import LinearOperator, gmres

from ..errors import MagflexInputError
from ..geometry import collinear_axis, coplanar_normal
from ..units import MU0
from . import harmonics as hm
from .collinear import LineInteractions, orders
from .coplanar import PlanarBlocks
from .harmonics import pad as _pad
from .result import MagneticResult, assembly_torque




# ---------------------------------------------------------------------------------------
# pieces
# ---------------------------------------------------------------------------------------
def response(mu: np.ndarray, L: int) -> np.ndarray:
    """B[i, n] = -n (mu_i - 1)/(n mu_i + n + 1), shape (N, L+1); B[:, 0] = 0."""
    n = np.arange(L + 1)[None, :].astype(float)
    mu = np.asarray(mu, dtype=float)[:, None]
    return -n * (mu - 1.0) / (n * mu + n + 1.0)


def applied_coefficients(H, G, R, Hs, L):
    """Local coefficients (N, L+1, 2L+1) of the applied potential about each centre.

    phi = -H.r - r.G r/2 (G = grad H, symmetric traceless), in units Hs*R with r in R.
    """
    return _pad(applied_core(H, G, R, Hs), L)


def applied_core(H, G, R, Hs):
    """:func:`applied_coefficients` to degree 2 (N, 3, 5): every degree is this, padded
    (the applied potential is at most quadratic), so the solver builds it once."""
    A0 = np.zeros((H.shape[0], 3, 5), dtype=complex)
    A0[:, 1, 1:4] = hm.l1_from_vector(-H / Hs)
    if np.any(G):
        Lq = 2
        pts, _, _, _ = hm.sphere_quadrature(Lq)
        # quadratic part on the unit sphere: -1/2 (R/Hs) p.G p
        vals = -0.5 * np.einsum("qi,nij,qj->qn", pts, G, pts) * (R / Hs)[None, :]
        c = hm.project(vals, Lq)  # (N, 3, 5)
        A0[:, 2, :] = c[:, 2, :]
    return A0




class _Interactions(PlanarBlocks):
    """Pair re-expansions T_ij for one geometry, in the solver frame.

    ``collinear``: centres on the frame's z axis at heights ``t`` -- pairs translate
    axially (orders m decouple); otherwise rotate-translate-rotate per pair.
    ``pair_index`` (ii, jj): only these ordered pairs (target ii, source jj), for
    :meth:`pairs` alone (the truncated interactions of :mod:`.largen` group pairs by
    degree); default every ordered pair, row-major.
    """

    def __init__(self, pos, R, collinear, planar=False, pair_index=None):
        N = pos.shape[0]
        if pair_index is None:
            ii, jj = _pair_indices(N, ordered=True)   # row-major: ii sorted, N - 1 per sphere
        else:
            ii, jj = pair_index
        self.ii, self.jj, self.N, self.R = ii, jj, N, R
        self.Rt, self.Rs = R[ii], R[jj]
        self.collinear = collinear
        self.planar = bool(planar) and not collinear
        u = pos[ii] - pos[jj]
        self.d = np.linalg.norm(u, axis=1)
        if collinear:
            self.flip = u[:, 2] < 0
            self.line = LineInteractions(N, ii, jj, self.d, self.flip, self.Rt, self.Rs)
        else:
            self.alpha, self.beta = hm.rotation_to(u)
        self._lu = {}
        self._D = {}
        self._dense = {}

    def _rotations(self, n):
        """Per-pair Wigner matrices of degree n, built once per geometry: forward
        D(R^-1) (global -> pair frame) and back D(R), each (P, 2n+1, 2n+1)."""
        if n not in self._D:
            lam, V = hm.jy_eigen(n)
            m = np.arange(-n, n + 1)
            b = self.beta
            if np.all(b == b[0]):      # (one polar angle for every pair: coplanar centres)
                b = b[:1]
            ph_b = np.exp(1j * np.outer(b, lam))                  # d(-beta) eigen-phases
            Df = np.matmul(V[None, :, :] * ph_b[:, None, :], V.conj().T[None]) \
                * np.exp(1j * np.outer(self.alpha, m))[:, None, :]
            Db = np.conj(np.transpose(Df, (0, 2, 1)))               # unitary: D(R) = D(R^-1)^H
            self._D[n] = (Df, Db)
        return self._D[n]

    def _rotate_pairs(self, c, back):
        L = c.shape[1] - 1
        out = np.zeros_like(c)
        for n in range(L + 1):
            D = self._rotations(n)[1 if back else 0]
            sl = slice(L - n, L + n + 1)
            out[:, n, sl] = np.matmul(D, c[:, n, sl, None])[..., 0]
        return out

    def pairs(self, a, Lout):
        """T_ij a_j for every ordered pair (i = ii[p], j = jj[p]), to degree Lout."""
        c = _pad(a[self.jj], Lout)
        if self.collinear:
            return hm.translate_axial(c, self.d, self.Rs, self.Rt, flip=self.flip)
        c = self._rotate_pairs(c, back=False)
        c = hm.translate_axial(c, self.d, self.Rs, self.Rt)
        return self._rotate_pairs(c, back=True)

    def total(self, a, Lout):
        """sum_j T_ij a_j for every i, to degree Lout; ``a`` (N, La+1, 2La+1) or, for
        coplanar centres with Lout <= La + 1, a batch (K, N, La+1, 2La+1).  The coplanar
        path leaves degree 0 (a constant potential: no force, moment or energy uses it)
        at zero."""
        if Lout <= a.shape[-2] and self._use_dense(a.shape[-2] - 1, batch=a.ndim == 4):
            return self._total_planar(a, Lout)
        if self.collinear and self.N > 1 and Lout == a.shape[-2]:
            return self.line.total(a, Lout)
        if a.ndim == 4:
            return np.stack([self.total(x, Lout) for x in a])
        out = np.zeros((self.N, Lout + 1, 2 * Lout + 1), dtype=complex)
        if self.N > 1:
            # the pairs come grouped by target (ii sorted): a reshape-sum, not np.add.at
            P = self.pairs(a, Lout)
            out += P.reshape((self.N, self.N - 1) + P.shape[1:]).sum(axis=1)
        return out

    # -- solving (I - B T) a = rhs --------------------------------------------------------
    def solve(self, B, rhs, tol, x0=None):
        """Returns (a, relative residual, iterations, ok)."""
        L = rhs.shape[1] - 1
        if self.N == 1:
            return rhs.copy(), 0.0, 0, True
        if self.collinear:
            a, _, res = self.line.solve(B, rhs, field=False)
            return a, res, 1, True
        if self._use_dense(L, batch=False):
            return self._solve_planar(B, rhs, tol=tol, x0=x0)
        return self._solve_gmres(B, rhs, tol, x0)

    def solve_with_field(self, B, rhs, tol, x0=None, present=None):
        """:meth:`solve` and the pair field :meth:`total` of its solution to degree L + 1:
        (a, P, relative residual, iterations, ok).  Collinear centres take both from the
        same per-order blocks in one pass (:meth:`.collinear.LineInteractions.solve`;
        ``present``: the orders of rhs, if known)."""
        if self.collinear and self.N > 1:
            a, P, res = self.line.solve(B, rhs, present=present)
            return a, P, res, 1, True
        a, res, its, ok = self.solve(B, rhs, tol, x0=x0)
        return a, self.total(a, rhs.shape[1]), res, its, ok

    def reserve(self, L):
        """The solver will solve at degree L: collinear blocks are built to L at once and
        lower degrees take sub-blocks (:meth:`.collinear.LineInteractions.reserve`)."""
        if self.collinear:
            self.line.reserve(L)

    def solve_many(self, B, rhs, tol):
        """Solutions of (I - B T) a = rhs[k] for a batch rhs (K, N, L+1, 2L+1): one
        factorisation for all of them where the solve is direct (collinear: per order;
        coplanar: per parity), else one GMRES each."""
        if self.N == 1:
            return rhs.copy()
        if self._use_dense(rhs.shape[-2] - 1, batch=True):
            return self._solve_planar(B, rhs, residual=False)[0]     # one LU per parity
        if self.collinear:
            return self.line.solve(B, rhs, field=False)[0]           # one solve per order
        return np.stack([self.solve(B, r, tol)[0] for r in rhs])

    def _solve_gmres(self, B, rhs, tol, x0):
        N, L = self.N, rhs.shape[1] - 1
        mask = _mask(L)
        nd = int(mask.sum())

        def unpack(v):
            a = np.zeros((N, L + 1, 2 * L + 1), dtype=complex)
            a[:, mask] = v.reshape(N, nd)
            return a

        def matvec(v):
            a = unpack(v)
            return (a - B[:, :, None] * self.total(a, L))[:, mask].ravel()

        b = rhs[:, mask].ravel()
        op = LinearOperator((N * nd, N * nd), matvec=matvec, dtype=complex)
        it = [0]

        def cb(_):
            it[0] += 1

        x, info = gmres(op, b, x0=None if x0 is None else _pad(x0, L)[:, mask].ravel(),
                        rtol=tol, atol=0.0, restart=min(200, N * nd), maxiter=50,
                        callback=cb, callback_type="pr_norm")
        res = np.linalg.norm(matvec(x) - b) / max(np.linalg.norm(b), 1e-300)
        return unpack(x), res, it[0], info == 0


@lru_cache(maxsize=32)
def _mask(L):
    n = np.arange(L + 1)[:, None]
    m = np.arange(-L, L + 1)[None, :]
    return (np.abs(m) <= n) & (n >= 1)


def gradient_ladders(A):
    """Coefficients of d/dx, d/dy, d/dz (in units of 1/R) of a regular expansion.

    A (P, L+1, 2L+1) -> three arrays of degree L-1 (the top degree is lost).
    Uses d+- (r^n Y_nm) = p, q ladders and d_z (r^n Y_nm) = c r^(n-1) Y_(n-1,m).
    """
    L = A.shape[-2] - 1
    p, q, c = hm.ladder_coefficients(L)
    Dp = np.zeros_like(A)   # d+ : (n, m) -> (n-1, m+1)
    Dm = np.zeros_like(A)   # d- : (n, m) -> (n-1, m-1)
    Dz = np.zeros_like(A)
    Dp[..., :-1, 1:] = (p * A)[..., 1:, :-1]
    Dm[..., :-1, :-1] = (q * A)[..., 1:, 1:]
    Dz[..., :-1, :] = (c * A)[..., 1:, :]
    Dx, Dy = (Dp + Dm) / 2, (Dp - Dm) / 2j
    return [_pad(D, L - 1) for D in (Dx, Dy, Dz)]


def _stiffness(inter, a, A0, B, R, Hs, tol, columns=None):
    """Exact dF_i/dx_k (3N x 3N, frame coordinates, N/m) at frozen permeabilities.

    Moving sphere k by dx changes the local expansions explicitly (gradient ladders of
    the applied field about k, of the fields others make at k, and minus those of k's
    field at the others) and, through the solve, the response: da = (I - BT)^-1 B dA.
    The force is bilinear in (a, A), so dF = f(da, A) + f(a, dA).  All requested columns
    are one batch: one factorisation of I - BT serves every right-hand side (collinear:
    per order; coplanar: per parity; general 3D: one GMRES per column).
    """
    N = a.shape[0]
    L = a.shape[1] - 1
    L2 = L + 2
    cols = np.arange(3 * N) if columns is None else np.asarray(columns, int).ravel()
    K = np.zeros((3 * N, 3 * N))
    if cols.size == 0:
        return K
    C = inter.pairs(a, L2) if N > 1 else np.zeros((0, L2 + 1, 2 * L2 + 1), complex)
    A0p = _pad(A0, L2)
    A_full = A0p.copy()
    if N > 1:
        A_full += C.reshape((N, N - 1) + C.shape[1:]).sum(axis=1)   # pairs grouped by ii
    A1 = _pad(A_full, L + 1)
    gA0 = gradient_ladders(A0p)
    # E[k, c, i]: change of sphere i's local expansion per unit move of sphere k along c
    E = np.zeros((N, 3, N, L + 2, 2 * L + 3), dtype=complex)
    for c in range(3):
        E[np.arange(N), c, np.arange(N)] = gA0[c]
    if N > 1:
        gC = gradient_ladders(C)
        for c in range(3):
            E[np.arange(N), c, np.arange(N)] += gC[c].reshape((N, N - 1) + gC[c].shape[1:]).sum(axis=1)
            E[inter.jj, c, inter.ii] = -gC[c]
    E = E.reshape(3 * N, N, L + 2, 2 * L + 3)[cols]
    E /= R[None, :, None, None]        # ladders are per unit scaled length of the target
    da = inter.solve_many(B, B[None, :, :, None] * _pad_batch(E, L), tol)
    dA = E + inter.total(da, L + 1)
    f1, _ = hm.forces_and_torques(da, A1, torques=False)     # (A1, a broadcast over the columns)
    f2, _ = hm.forces_and_torques(a, dA, torques=False)
    scale = MU0 * Hs ** 2 * R[:, None] ** 2
    K[:, cols] = ((f1 + f2) * scale[None]).reshape(cols.size, 3 * N).T
    return K


def _pad_batch(c, L):
    """:func:`_pad` over a leading batch axis: (K, N, L1, M) -> (K, N, L+1, 2L+1)."""
    Kb, N = c.shape[:2]
    return _pad(c.reshape((Kb * N,) + c.shape[2:]), L).reshape(Kb, N, L + 1, 2 * L + 1)


def _material_groups(mats):
    """[(material, indices)] of the spheres sharing each material object (one vectorised
    secant evaluation per material instead of one call per sphere)."""
    groups = {}
    for i, m in enumerate(mats):
        groups.setdefault(id(m), (m, []))[1].append(i)
    return [(m, np.array(idx)) for m, idx in groups.values()]


def secant_permeabilities(groups, H, mu_init):
    """Secant relative permeability of each sphere at interior field magnitude H (N,),
    A/m; the initial permeability ``mu_init`` for linear materials."""
    mu = mu_init.copy()
    for m, idx in groups:
        if not m.linear:
            mu[idx] = m.mu_secant(H[idx])
    return mu


def initial_degree(pos, R, mu_max, rtol):
    """Degree to start the adaptive loop from the closest pair's bispherical parameter.

    For spheres at centre distance d the re-expansion error falls like exp(-xi n),
    cosh xi = d/(Ri + Rj) (Kelvin images); high permeability slows the decay, so we
    start at the estimate for the requested tolerance and let the loop verify (see
    ``HIGH_MU`` for where the loop starts one step on).
    """
    N = pos.shape[0]
    if N == 1:
        return 2
    ii, jj = _pair_indices(N, ordered=False)
    s = np.linalg.norm(pos[ii] - pos[jj], axis=1) / (R[ii] + R[jj])
    xi = np.arccosh(max(float(s.min()), 1.0 + 1e-12))
    L = int(np.ceil(0.5 * np.log(1.0 / rtol) / max(xi, 1e-3)))
    return min(max(L, 4), 120)


#: linear spheres of at least this permeability start the adaptive loop at the degree after
#: :func:`initial_degree`'s estimate: measured on pairs at gaps 0.05-1 R and rtol 1e-4 to
#: 1e-8, mu_r 30 and 1000 took three degrees from the estimate (16, 21, 28 at gap 0.2 R and
#: rtol 1e-6), the first never within rtol of the second, so one step on gives the same final
#: degree with one solve less (two-sphere force 1.5 -> 1.2 ms; mu_r 3 converges from the
#: estimate in the minimum of two).  Saturating spheres keep the estimate: their first degree
#: also carries the first permeability iterate (starting on made the Fig. 9 row of saturating
#: iron take degree 37 instead of 28)
HIGH_MU = 10.0


def next_degree(L):
    """The adaptive loop's next degree after L."""
    return max(L + 2, math.ceil(L * 1.3))


# ---------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------
def solve(particles, field, rtol: float = 1e-6, degree: int | None = None,
          max_degree: int = 200, saturation_rtol: float = 1e-6, max_saturation_iter: int = 100,
          stiffness=False, mu_guess=None, error_check=True, interactions="auto",
          mu_secants=None):
    """Multipole solution; see the module docstring.  Returns a :class:`MagneticResult`.

    ``degree`` fixes L (no adaptivity); with ``error_check`` (default) the forces are also
    computed at L + 2 and their change is the error estimate (``converged`` only if it is
    within ``rtol``; the result is that of degree L); ``error_check=False`` skips it
    (``status="unchecked"``: a caller that checks the degree itself, e.g. along a path).
    ``rtol`` is the target relative change of the forces between successive degrees.  ``stiffness=True`` adds the exact magnetic
    stiffness dF_i/dx_k (3N x 3N, N/m, at frozen effective permeabilities) as
    ``result.stiffness``; a sequence of flat indices 3k + c computes only those columns
    (the others are zero).
    ``mu_guess`` (N,) starts the saturation fixed point from these effective relative
    permeabilities (e.g. those of a nearby state, ``result.info["mu_effective"]``)
    instead of the isolated-sphere estimate; it changes the work, not the answer.
    ``mu_secants`` (dX, dF), each (N, k): secant pairs of a nearby solve's saturation
    iteration (``result.info["_mu_secants"]``: differences of log mu and of the fixed-point
    residual); the first Anderson step takes them for its own, so that it is nearly a
    Newton step instead of a plain one (the robots in time: 3 iterations per solve in a
    field ramp become 2); it changes the work, not the answer.
    ``interactions``: ``"exact"`` re-expands every pair at the full degree L (the
    reference; O(N^2 L^3)); ``"truncated"`` gives each pair the degree its distance needs
    for ``rtol`` and treats far pairs as point dipoles (:mod:`magflex.magnetics.largen`:
    forces within rtol of the exact operator, measured 1.1e-5 to 1.9e-5 at rtol 1e-4 on
    random clouds of 40-100 iron spheres; no stiffness); ``"auto"`` (default) is
    ``"truncated"`` for general 3D arrangements (neither collinear nor coplanar) of at least
    ``AUTO_TRUNCATED_N`` spheres and ``"exact"`` otherwise.  ``result.info["interactions"]``
    says which served, ``result.info["pair_degrees"]`` (truncated) how many ordered pairs
    were re-expanded at each degree.

    BLAS runs on one thread: the dense blocks are small (<= PLANAR_MAX_UNKNOWNS), where
    threads only add overhead, and on a shared machine they oversubscribe the cores
    (measured: the swimmer's call with stiffness 0.12-0.42 s with two threads beside
    another job, 0.06 s with one).
    """
    with _blas_controller().limit(limits=1, user_api="blas"):
        return _solve(particles, field, rtol, degree, max_degree, saturation_rtol,
                      max_saturation_iter, stiffness, mu_guess, error_check, interactions,
                      mu_secants)


@lru_cache(maxsize=1)
def _blas_controller():
    """One threadpoolctl controller (building one inspects the loaded libraries: ~0.5 ms)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


INTERACTIONS = ("exact", "truncated", "auto")
#: interactions="auto" takes the truncated operator for general 3D arrangements (neither
#: collinear nor coplanar) of at least this many spheres (measured: the exact operator takes
#: 18 s at N = 100; the truncated one agrees with it within rtol, see tests)
AUTO_TRUNCATED_N = 64
#: GMRES relative residual of the truncated operator, as a fraction of rtol
TRUNCATED_LINEAR_TOL = 1e-2


def _use_truncated(interactions, N, axis, normal):
    """Whether the truncated pair operator serves this solve (see ``interactions``)."""
    if interactions not in INTERACTIONS:
        raise MagflexInputError(f"Input interactions must be one of {', '.join(INTERACTIONS)}; "
                                f"instead received {interactions!r}")
    if interactions == "auto":
        return N >= AUTO_TRUNCATED_N and axis is None and normal is None
    return interactions == "truncated" and N > 1


def _solve(particles, field, rtol, degree, max_degree, saturation_rtol, max_saturation_iter,
           stiffness, mu_guess, error_check, interactions="exact", mu_secants=None):
    """:func:`solve` (its arguments, positional)."""
    t0 = time.perf_counter()
    pos, R = particles.positions, particles.radii
    N = pos.shape[0]
    H = field.H(pos)
    G = field.grad_H(pos)
    H_norm = np.linalg.norm(H, axis=1)
    Hs = float(np.max(H_norm))
    if Hs == 0.0:
        Hs = float(np.max(np.abs(G)) * R.max()) if np.any(G) else 0.0
    if Hs == 0.0:  # no field: nothing is magnetized
        z = np.zeros((N, 3))
        return MagneticResult("multipole", z, z.copy(), z.copy(), np.zeros(3), particles.centroid,
                              0.0, True, "zero applied field", status="converged", degree=0,
                              error_estimate=0.0)
    mats = particles.materials
    linear = all(m.linear for m in mats)
    groups = _material_groups(mats)
    mu_init = np.empty(N)
    for m, idx in groups:
        mu_init[idx] = m.mu_r_initial
    mu0_guess = secant_permeabilities(groups, 3.0 * H_norm / (mu_init + 2.0), mu_init)

    if mu_guess is not None and not linear:
        g = np.asarray(mu_guess, dtype=float)
        if g.shape != (N,) or not np.all(np.isfinite(g)) or np.any(g < 1.0):
            raise MagflexInputError(f"Input mu_guess must be {N} relative permeabilities >= 1; "
                                    f"instead received {mu_guess!r}")
        mu0_guess = g.copy()
    secants = [None]                  # the last Anderson secant pairs (dX, dF), (N, k) each
    if mu_secants is not None and not linear:
        try:
            dX, dF = (np.asarray(v, dtype=float) for v in mu_secants)
        except (TypeError, ValueError):
            dX = dF = np.zeros(0)
        if not (dX.ndim == 2 and dX.shape == dF.shape and dX.shape[0] == N and dX.shape[1] > 0
                and np.all(np.isfinite(dX)) and np.all(np.isfinite(dF))):
            raise MagflexInputError(f"Input mu_secants must be two finite ({N}, k) arrays "
                                    "(a solve's info['_mu_secants']); instead received "
                                    f"{mu_secants!r}")
        secants[0] = (dX, dF)

    # (one sphere: any axis; the collinear path is exact for it)
    axis = np.array([0.0, 0.0, 1.0]) if N == 1 else _line_axis(pos)
    # centres in one plane (every planar robot): the frame's z is its normal, where the pair
    # operator is one scaled matrix per parity and a direct solve is cheap
    normal = coplanar_normal(pos) if axis is None else None
    if axis is not None or (normal is not None and normal[2] != 1.0):
        Rm = _frame_rotation(axis if axis is not None else normal)  # frame z -> axis (or normal)
    else:
        Rm = np.eye(3)
    centroid = pos.mean(axis=0)
    pos_f = (pos - centroid) @ Rm                   # frame coordinates (x' = Rm^T x)
    Hf = H @ Rm
    Gf = Rm.T @ G @ Rm if np.any(G) else G
    truncated = _use_truncated(interactions, N, axis, normal)
    if truncated and stiffness is not False and stiffness is not None:
        raise MagflexInputError("Input stiffness must be False with interactions='truncated' "
                                "(the stiffness needs the exact pair operator); instead received "
                                f"{stiffness!r}")
    if truncated:
        from .largen import TruncatedInteractions

        # pairs at least as close as needing the initial degree are re-expanded at the full L
    lin_tol = min(1e-10, rtol * 1e-3)
    if truncated:
        # the truncation itself errs by ~PAIR_TOL_FACTOR rtol: a residual of 1e-2 rtol is
        # below it (measured: the forces move by < 1e-6 relative against 1e-3 rtol)
        lin_tol = rtol * TRUNCATED_LINEAR_TOL
        inter = TruncatedInteractions(pos_f, R, rtol, full_degree=initial_degree(pos, R, 0.0, rtol),
                                      linear_tol=lin_tol)
    else:
        inter = _Interactions(pos_f, R, collinear=axis is not None, planar=normal is not None)

    A0_core = applied_core(Hf, Gf, R, Hs)
    collinear = not truncated and inter.collinear
    # every solution's orders are among those of A0 (the collinear operator keeps them):
    # |m| <= 1, or 2 with a gradient -- a bound for the force sums, which need not look
    max_order = (2 if np.any(A0_core[:, 2]) else 1) if collinear else None
    A0_cache = {}
    per_mu = {}

    def applied(L):
        """The applied coefficients to degree L (built once per degree; callers copy)."""
        if L not in A0_cache:
            A0_cache[L] = _pad(A0_core, L)
        return A0_cache[L]

    def responses(mu):
        """(B, B A0 to degree 2, its orders (collinear) or None) for one permeability
        vector, kept for the last one: they are the same at every degree -- B of degree
        L is a prefix of the table, which runs to the highest degree the loop may reach,
        and B A0 lives in degrees <= 2 like A0."""
        key = mu.tobytes()
        if key not in per_mu:
            per_mu.clear()
            B = response(mu, max(int(max_degree), degree or 0) + 2)
            rc = B[:, :3, None] * A0_core
            per_mu[key] = (B, rc, orders(rc) if collinear else None)
        return per_mu[key]

    def solve_at(L, mu, a_prev=None):
        B, rc, present = responses(mu)
        B = B[:, :L + 1]
        rhs = _pad(rc, L)
        if truncated:
            a, res, its, ok = inter.solve(B, rhs, lin_tol, x0=a_prev)
            A = inter.total(a, L + 1)
        else:
            if collinear and L < 2:
                present = orders(rhs)
            a, A, res, its, ok = inter.solve_with_field(B, rhs, lin_tol, x0=a_prev,
                                                        present=present)
        A[:, :3, L - 1:L + 4] += A0_core          # the applied field (every total is a new array)
        return a, A, res, its, ok

    def solve_mu(L, mu, a_prev=None):
        """Linear solve, or the effective-permeability fixed point for saturating spheres,
        mu = g(mu) (g: secant permeability of the mean internal field), accelerated by
        Anderson mixing over the last 3 iterates (the plain iteration contracts only by
        ~0.5 per step near saturation); the first step mixes with the secants of the
        previous iteration (this solve's, or ``mu_secants``) when there are any."""
        its_sat = 0
        hist_x, hist_f = [], []
        while True:
            a, A, res, its, ok = solve_at(L, mu, a_prev)
            if linear:
                return a, A, res, its, ok, mu, 0, True
            Hin = np.linalg.norm(hm.vector_from_l1(A[:, 1, (L + 1) - 1:(L + 1) + 2]
                                                   + a[:, 1, L - 1:L + 2]), axis=1) * Hs
            mu_new = secant_permeabilities(groups, Hin, mu_init)
            its_sat += 1
            # stop on the change of each sphere's dipole response beta = (mu-1)/(mu+2): the
            # answer depends on mu only through the responses B_n, whose relative
            # sensitivity (2n+1) dmu / ((mu-1)(n mu+n+1)) is largest at n = 1 (beta's).  For
            # iron at mu ~ 650 a 1e-6 change of beta is a 2e-4 change of mu: far fewer
            # iterations than a test on mu itself, for the same forces
            beta, beta_new = (mu - 1) / (mu + 2), (mu_new - 1) / (mu_new + 2)
            change = float(np.max(np.abs(beta_new - beta) / np.maximum(beta, 1e-300)))
            if change < saturation_rtol:
                mu = mu_new
                return a, A, res, its, ok, mu, its_sat, True
            # Anderson step on log(mu) (keeps mu > 0 and the scales even)
            x, fx = np.log(mu), np.log(mu_new) - np.log(mu)
            hist_x.append(x)
            hist_f.append(fx)
            hist_x, hist_f = hist_x[-4:], hist_f[-4:]
            nxt = x + fx
            if len(hist_f) > 1:
                dF = np.array([hist_f[k + 1] - hist_f[k] for k in range(len(hist_f) - 1)]).T
                dX = np.array([hist_x[k + 1] - hist_x[k] for k in range(len(hist_x) - 1)]).T
                secants[0] = (dX, dF)
            elif secants[0] is not None:
                dX, dF = secants[0]
            if len(hist_f) > 1 or secants[0] is not None:
                gam = np.linalg.lstsq(dF, fx, rcond=None)[0]
                cand = x + fx - (dX + dF) @ gam
                if np.all(np.isfinite(cand)):
                    nxt = cand
            mu = np.maximum(np.exp(nxt), 1.0)
            if its_sat >= max_saturation_iter:
                return a, A, res, its, ok, mu, its_sat, False
            a_prev = a

    # SI scales of (force, torque) and moments, and the frame's rotation back for both
    FT_scale = MU0 * Hs ** 2 * R[:, None] ** _FT_POWERS                                 # (N, 6)
    FT_back = np.zeros((6, 6))
    FT_back[:3, :3] = FT_back[3:, 3:] = Rm.T
    m_scale = 4 * np.pi * Hs * R[:, None] ** 3

    def observables(a, A):
        FT = (hm.force_torque_sums(a, A, max_order=max_order) * FT_scale) @ FT_back
        m = (m_scale * hm.vector_from_l1(a[:, 1, a.shape[1] - 2:a.shape[1] + 1])) @ Rm.T
        return FT[:, :3], FT[:, 3:], m

    mu = mu0_guess
    if degree is not None:
        L = int(degree)
        if not 1 <= L <= hm.MAX_DEGREE:
            raise MagflexInputError(f"Input degree must be an integer in [1, {hm.MAX_DEGREE}]; "
                                    f"instead received {degree!r}")
    else:
        if not 2 <= int(max_degree) <= hm.MAX_DEGREE:
            raise MagflexInputError(f"Input max_degree must be an integer in [2, {hm.MAX_DEGREE}]; "
                                    f"instead received {max_degree!r}")
        if not 0 < rtol < 1:
            raise MagflexInputError(f"Input rtol must be in (0, 1); instead received {rtol!r}")
        # start below the limit so that at least two degrees are compared
        L = initial_degree(pos, R, mu.max(), rtol)
        if linear and mu.max() >= HIGH_MU:
            L = next_degree(L)
        L = min(L, max(1, int(max_degree) - 4))
    if not truncated:
        # the degree the loop surely reaches: the second (fixed: the check at L + 2)
        inter.reserve(min(max_degree, next_degree(L)) if degree is None
                      else L + 2 if error_check else L)
    history = []
    prev = None
    a_prev = None
    converged, err, message, status = False, None, "", "not_converged"
    total_its = 0
    while True:
        a, A, res, its, ok, mu, its_sat, sat_ok = solve_mu(L, mu, a_prev)
        total_its += its
        F, T, m = observables(a, A)
        if prev is not None:
            err = _change(F, prev[0], m, prev[2])
        history.append((L, err))
        if degree is not None:
            converged = ok and sat_ok
            status = "converged" if converged else "not_converged"
            if not converged:
                message = "fixed degree: the linear or saturation iteration did not converge"
            elif error_check:
                # the error estimate of a fixed degree: the force change to degree L + 2
                a2, A2, _, its2, ok2, _, _, _ = solve_mu(L + 2, mu, a)
                total_its += its2
                F2, _, m2 = observables(a2, A2)
                err = _change(F2, F, m2, m)
                converged = ok2 and err <= rtol
                status = "converged" if converged else "not_converged"
                message = (f"fixed degree {L}: force change to degree {L + 2} is {err:.2e} "
                           + ("<=" if converged else "> ") + f" rtol {rtol:g}")
            else:
                status = "unchecked"
                message = (f"fixed degree {L}: iterations converged; no error estimate "
                           "(error_check=False)")
            break
        if err is not None and err < rtol:
            converged = ok and sat_ok
            status = "converged" if converged else "not_converged"
            message = (f"converged: force change {err:.2e} < rtol {rtol:g} at degree {L}"
                       if converged else "degree converged but the linear or saturation iteration did not")
            break
        if L >= max_degree:
            status = "not_converged"
            message = (f"not converged: degree limit {max_degree} reached with force change "
                       f"{err:.2e} > rtol {rtol:g}; the gap is too small for this tolerance")
            break
        prev = (F, T, m)
        a_prev = a
        L = min(max_degree, next_degree(L))

    sphere_T = T
    torque, c = assembly_torque(pos, F, sphere_T, center=centroid)
    K = None
    if stiffness is not False and stiffness is not None:
        Q = np.kron(np.eye(N), Rm)
        cols = None
        if stiffness is not True:
            # frame columns needed to rebuild the requested global columns
            want = np.zeros(3 * N, bool)
            want[np.asarray(stiffness, int)] = True
            cols = np.nonzero(np.abs(Q[want]).sum(axis=0) > 0)[0] if want.any() else []
        Kf = _stiffness(inter, a, applied(L + 2), responses(mu)[0][:, :L + 1], R, Hs,
                        lin_tol, columns=cols)
        K = Q @ Kf @ Q.T
        if stiffness is not True:
            K[:, ~want] = 0.0
    # (A0 lives in degrees <= 2: the energy's sum runs there)
    a_low, A0_low = (a[:, :3, L - 2:L + 3], A0_core) if L >= 2 else (a, applied(L))
    W = -0.5 * MU0 * Hs ** 2 * float(np.sum(R ** 3 * hm.interaction_sum(a_low, A0_low)))
    info = {"collinear": axis is not None, "coplanar": normal is not None,
            "interactions": "truncated" if truncated else "exact",
            # truncated: ordered pairs per re-expansion degree (1: point dipoles)
            "pair_degrees": inter.counts(L) if truncated else None,
            "degree_history": history,
            "mu_effective": mu.tolist(), "saturation_iterations": its_sat,
            "_mu_secants": secants[0],
            "time_s": time.perf_counter() - t0,
            # expansions in the solver frame (x_frame = x @ frame), for checks; not exported
            "_a": a, "_A": A, "_frame": Rm, "_Hs": Hs}
    return MagneticResult("multipole", m, np.ascontiguousarray(F), np.ascontiguousarray(sphere_T),
                          torque, c, W, converged, message,
                          status=status, degree=L, residual=float(res), error_estimate=err,
                          iterations=total_its, info=info, stiffness=K)


#: powers of R in the SI scales of (F, T): mu0 H^2 R^2 and mu0 H^2 R^3
_FT_POWERS = np.array([2.0, 2.0, 2.0, 3.0, 3.0, 3.0])


def _change(F, F_prev, m, m_prev):
    """The error estimate between two degrees: the largest change of a sphere's force
    relative to the largest force, or (symmetric cases, where the forces vanish) the
    same of the moments."""
    top = _max_norm(F)
    if top == 0:
        return _max_norm(m - m_prev) / max(_max_norm(m), 1e-300)
    return _max_norm(F - F_prev) / max(top, 1e-300)


def _max_norm(x):
    """The largest Euclidean norm of the rows of x (N, 3), as a float."""
    return math.sqrt(float(np.einsum("ij,ij->i", x, x).max()))


def _frame_rotation(u):
    """Rz(alpha) Ry(beta) (3, 3) taking z-hat to the direction of u (3,), the angles of
    :func:`harmonics.rotation_to`, in scalar arithmetic (no small-array calls)."""
    x, y, z = (float(c) for c in u)
    beta = math.acos(min(max(z / math.sqrt(x * x + y * y + z * z), -1.0), 1.0))
    alpha = math.atan2(y, x)
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    return np.array([[ca * cb, -sa, ca * sb], [sa * cb, ca, sa * sb], [-sb, 0.0, cb]])


def _line_axis(pos):
    """:func:`magflex.geometry.collinear_axis` of the centres; two centres need no SVD
    (they are on a line unless they coincide: the direction joining them, up to sign)."""
    if pos.shape[0] != 2:
        return collinear_axis(pos)
    u = pos[1] - pos[0]
    n = math.sqrt(float(u @ u))
    return u / n if n > 0 else None


@lru_cache(maxsize=8)
def _pair_indices(N, ordered):
    """(ii, jj) of every pair of N spheres: ``ordered`` every i != j row-major (ii sorted,
    N - 1 per sphere), else i < j (cached per N, read-only: a simulation keeps its N)."""
    ii, jj = np.nonzero(~np.eye(N, dtype=bool)) if ordered else np.triu_indices(N, 1)
    ii.setflags(write=False)
    jj.setflags(write=False)
    return ii, jj
