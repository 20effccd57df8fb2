"""Truncated pair interactions for many spheres (``interactions="truncated"`` of
:func:`magflex.magnetics.multipole.solve`).

The exact operator re-expands every sphere's outgoing field about every other sphere at
the full degree L (Wigner rotation + axial translation, O(L^3) work per pair and as much
memory for the cached rotations): O(N^2 L^3) in all.  A far pair needs far fewer degrees,
so each pair (i, j) at centre distance d gets its own degree l_p <= L:

* the source's outgoing expansion is cut at degree l_p and re-expanded about the target
  to degree l_p + 1 (the force pairs a_n with A_(n+1): a dipole source still gives the
  field gradient that pulls on the target's dipole);
* pairs with l_p = 1 (the far field) are point dipoles: linear maps take the sources'
  dipoles to the targets' fields (degree 1) and field gradients (degree 2).  Up to
  ``FAR_DENSE_BYTES`` they are dense real matrices built once per geometry (27 N^2
  numbers: 108 MB in float32 at N = 1000).  Above, the fast multipole method of FMM3D
  sums the field and its gradient of ALL spheres' dipoles in O(N) (``fmm_dipole_maps``, at
  precision ``FAR_FMM_EPS_FACTOR`` times the GMRES tolerance) and the near pairs' own
  dipole terms, a sparse matrix, are subtracted: FMM3D sums neighbouring boxes directly,
  so the subtraction cancels them to round-off and leaves the far field and the FMM's
  expansion error;
* only the pairs that need l_p >= 2 are listed (:func:`pair_degrees`: a k-d tree search
  within the distance beyond which the estimate below makes every pair far), so nothing
  of size N^2 is formed on the FMM path;
* pairs with l_p >= 2 use the closed form of the re-expansion, whose entries are spherical
  harmonics of the pair direction, T[(k, m'), (n, m)] = c Y_(n+k)^(m-m')(u) / d^(n+k+1)
  times radius factors (:func:`m2l_constants`, :func:`pair_blocks`), stored per unordered
  pair as a real block in the real spherical-harmonic basis (the operator keeps potentials
  real) and applied to both orders of the pair by one batched product;
* pairs at least as close as need the solver's initial degree (the near pairs) are
  re-expanded at the current L, so that the solver's adaptive check on L covers them.

Error estimate (checked against the exact operator in tests/test_multipole_largen.py).
A sphere's multipole of degree n is induced mostly by its nearest neighbour and falls like
rho_near^n, rho = e^-xi with cosh xi = d/(R_i + R_j) the bispherical parameter of that
pair (the decay of the two-sphere problem); its re-expansion about a target at distance d
falls like rho_p^n; and a pair's force is at most (d_min/d)^4 of the largest force (d_min
the closest centre distance).  Cutting pair p at degree l is estimated to change the
forces by

    eps_p(l) = (d_min/d)^4 (rho_p rho_near)^l       (relative to the largest force),

rho_near the larger nearest-neighbour factor of the two spheres, and l_p is the smallest
l >= 1 with eps_p(l) <= ``PAIR_TOL_FACTOR`` * rtol.  The factor (< 1) pays for the many
pairs whose errors add up (their number grows like d^3).  Measured: the forces of random
iron clouds (N = 40-100, gaps >= 0.5R) are within 1.1e-5 to 1.9e-5 of the exact operator's
at rtol 1e-4 (the rest of the error is the solver's own degree L), and the error scales
about linearly with the factor (0.3: 5.6e-5 at N = 40, 8.3e-5 at N = 100).

The linear system (I - B T) a = B A0 is solved by restarted GMRES on the packed
coefficients to a relative residual of ``TRUNCATED_LINEAR_TOL`` * rtol (see
:mod:`magflex.magnetics.multipole`).  Its diagonal blocks are the identity (a sphere's
response to its own field is B itself), so a block-diagonal preconditioner is the identity
and none is applied; GMRES needs 5-10 operator products per solve on these clouds
(``result.iterations`` counts them).  The pair
operator is exactly symmetric in each pair's two orders, so the pair forces cancel
(Newton's third law to round-off) and the result is covariant under rotations.

Precision: at GMRES tolerances >= ``FLOAT32_MIN_TOL`` (1e-6, i.e. rtol >= 1e-4) the blocks
and far matrices are stored and applied in float32 (accumulated in float64): the products
are memory bound, so this halves their time and memory.  The symmetries then hold to the
float32 rounding (measured: pair forces cancel to 7e-8 of the largest, rotated forces
agree to 2e-7), 500x below rtol; at tighter rtol everything is float64.  Random iron cloud,
N = 1000, rtol 1e-4: 7.7 s CPU (11.8 s in float64), forces unchanged at 4.5e-5 of the
float64 rtol 1e-6 solve.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.sparse.linalg import LinearOperator, gmres
from scipy.special import sph_harm_y, sph_harm_y_all

from . import harmonics as hm

#: pair degrees: eps_p(l) <= PAIR_TOL_FACTOR * rtol (see the module docstring); 0.1 keeps
#: the forces of random iron clouds (N = 40-100, gaps >= 0.5R) within 2e-5 of the exact
#: operator's at rtol 1e-4 (measured; tests/test_multipole_largen.py)
PAIR_TOL_FACTOR = 0.1
#: the pair blocks and far-field matrices are stored in float32 when the GMRES tolerance is
#: at least this: their rounding (6e-8 relative per entry) then sits 16x below it.  The
#: batched products are memory bound (4 right-hand columns), so half the bytes is about half
#: the time; numpy's float64 batched matmul of the many small low-degree blocks is also 8x
#: slower than its float32 one (measured: 109k (15 x 8) blocks 127 ms against 15 ms)
FLOAT32_MIN_TOL = 1e-6
#: nearest centres queried per sphere for its nearest-neighbour factor rho_nn
NN_QUERY = 8
#: the far field is stored as dense matrices (27 N^2 numbers) while they take at most this
#: many bytes (N ~ 1500 in float32); above, FMM3D sums all pairs' dipoles in O(N) and the
#: near pairs' dipole terms (sparse) are subtracted
FAR_DENSE_BYTES = 256 * 2 ** 20
#: FMM3D precision of the far field per unit GMRES tolerance: its error relative to the
#: largest field sits far below eps on these clouds (N = 3000, 10 % volume fraction, nd = 2:
#: 8e-10 at eps 1e-6 and 1e-5, 1.6e-7 at 1e-3; 0.26 s a call at 1e-6 against 0.37 at 1e-7)
FAR_FMM_EPS_FACTOR = 1.0
#: GMRES restart length (memory: restart x unknowns complex numbers)
GMRES_RESTART = 60
#: GMRES iteration limit (restart cycles x restart length)
GMRES_MAXITER = 20


def _rho(s):
    """e^-xi, cosh xi = s = d / (R_i + R_j): the decay of the two-sphere problem."""
    return np.exp(-np.arccosh(np.maximum(s, 1.0 + 1e-12)))


def _nearest_rho(tree, pos, R):
    """rho_nn (N,): the largest rho of each sphere over all others, and the closest centre
    distance.  From the NN_QUERY nearest centres; a sphere whose best s = d/(R_i+R_j) could
    still be beaten beyond them (unequal radii) is searched in the ball where it could be."""
    N = pos.shape[0]
    k = min(N, NN_QUERY + 1)
    d, idx = tree.query(pos, k=k)
    d, idx = d[:, 1:], idx[:, 1:]                     # drop the sphere itself
    s = d / (R[:, None] + R[idx])
    best = s.min(axis=1)
    Rmax = R.max()
    if k < N:  # a farther sphere has s >= d_k / (R_i + Rmax)
        for i in np.nonzero(best * (R + Rmax) > d[:, -1])[0]:
            j = np.asarray(tree.query_ball_point(pos[i], best[i] * (R[i] + Rmax)), dtype=int)
            j = j[j != i]
            best[i] = min(best[i], float(np.min(np.linalg.norm(pos[j] - pos[i], axis=1) / (R[i] + R[j]))))
    return _rho(best), float(d[:, 0].min())


def pair_degrees(pos, R, rtol, tol_factor=PAIR_TOL_FACTOR):
    """Degree l_p >= 2 of the ordered pairs (row-major ii, jj) that need more than point
    dipoles, from the error estimate of the module docstring: (ii, jj, l_p), l_p an integer
    array (large for close pairs: the caller caps it at L).  Every other ordered pair is far
    (l_p = 1).  A pair is far when (d_min/d)^4 rho rho_near <= tol, and since rho <=
    rho(d / 2R_max) and rho_near <= max rho_nn, every pair beyond the distance where that
    bound reaches tol is far: only the pairs within it are searched (k-d tree), so the
    work and memory are O(N) per unit density instead of O(N^2)."""
    from scipy.spatial import cKDTree

    N = pos.shape[0]
    none = (np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    if N < 2:
        return none
    tree = cKDTree(pos)
    rho_nn, d_min = _nearest_rho(tree, pos, R)
    tol = tol_factor * rtol
    Rmax, rho_max = float(R.max()), float(rho_nn.max())

    def bound(d):  # >= w rho rho_near of any pair at centre distance d; decreasing in d
        return (d_min / d) ** 4 * _rho(d / (2.0 * Rmax)) * rho_max

    if bound(d_min) <= tol:
        return none
    lo, hi = d_min, 2.0 * d_min
    while bound(hi) > tol:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):                       # bisection to 1e-18 relative (more than enough)
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if bound(mid) > tol else (lo, mid)
    pairs = tree.query_pairs(hi * (1.0 + 1e-12), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(pos[i] - pos[j], axis=1)
    rho = _rho(d / (R[i] + R[j]))
    w = (d_min / d) ** 4
    # smallest l with w (rho rho_near)^l <= tol: l >= log(w / tol) / -log(rho rho_near)
    q = -np.log(rho * np.maximum(rho_nn[i], rho_nn[j]))
    lp = np.clip(np.ceil(np.log(w / tol) / q), 1, hm.MAX_DEGREE).astype(int)
    keep = lp >= 2
    ii = np.concatenate([i[keep], j[keep]])
    jj = np.concatenate([j[keep], i[keep]])
    lp = np.concatenate([lp[keep], lp[keep]])
    order = np.lexsort((jj, ii))
    return ii[order], jj[order], lp[order]


def _l1_linear(c):
    """Cartesian (complex) vector of degree-1 coefficients: :func:`harmonics.vector_from_l1`
    without taking the real part, so that the map is complex-linear (GMRES needs it)."""
    s2, S = math.sqrt(2.0), math.sqrt(4.0 * math.pi / 3.0)
    return np.stack([(c[..., 0] - c[..., 2]) / s2, (c[..., 0] + c[..., 2]) / (1j * s2), c[..., 1]],
                    axis=-1) / S


_SYM = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _gradient_to_l2():
    """Q (6, 5): degree-2 local coefficients of the potential -1/2 r.G r (unit radius) per
    unique component of a symmetric G (order of ``_SYM``; off-diagonal entries count twice)."""
    pts, _, _, _ = hm.sphere_quadrature(2)
    vals = np.stack([-0.5 * pts[:, a] * pts[:, b] * (1.0 if a == b else 2.0) for a, b in _SYM], axis=1)
    return hm.project(vals, 2)[:, 2, :]                    # (6, 5)


def _dipole_kernels(pos, R, ii, jj):
    """Per ordered pair (ii <- jj) the 3 x 3 block of K1 and the 6 x 3 block of K2 (see
    :func:`dipole_far_matrices`): (P, 3, 3), (P, 6, 3)."""
    r = pos[ii] - pos[jj]
    d = np.linalg.norm(r, axis=1)
    e = r / d[:, None]
    I = np.eye(3)
    c1 = (R[jj] / d) ** 3
    K1 = -c1[:, None, None] * (3.0 * e[:, :, None] * e[:, None, :] - I)
    # d_b H_a = 3 Hs R_j^3/d^4 [v_a e_b + v_b e_a + (v.e) delta_ab - 5 (v.e) e_a e_b]
    c2 = 3.0 * R[ii] * R[jj] ** 3 / d ** 4
    K2 = np.empty((ii.size, 6, 3))
    for k, (a, b) in enumerate(_SYM):
        # coefficient of v_c in the (a, b) entry
        K2[:, k] = c2[:, None] * (I[a][None, :] * e[:, b, None] + I[b][None, :] * e[:, a, None]
                                  + (I[a, b] - 5.0 * e[:, a, None] * e[:, b, None]) * e)
    return K1, K2


def dipole_far_matrices(pos, R, ii, jj):
    """Dense real matrices of the point-dipole far field of the ordered pairs (ii, jj):
    K1 (3N, 3N) maps the sources' degree-1 Cartesian vectors v_j (``_l1_linear`` of a_j1;
    the potential Hs R_j^3 v.r/r^3) to the targets' -H/Hs (degree-1 local vector), K2 (6N, 3N)
    to R_i grad H/Hs (unique components ``_SYM``)."""
    N = pos.shape[0]
    b1, b2 = _dipole_kernels(pos, R, ii, jj)
    K1, K2 = np.zeros((N, 3, N, 3)), np.zeros((N, 6, N, 3))
    K1[ii, :, jj, :] = b1
    K2[ii, :, jj, :] = b2
    return K1.reshape(3 * N, 3 * N), K2.reshape(6 * N, 3 * N)


def dipole_pair_matrices(pos, R, ii, jj):
    """The same maps as :func:`dipole_far_matrices` for a sparse set of ordered pairs:
    CSR matrices (3N, 3N), (6N, 3N)."""
    from scipy.sparse import csr_matrix

    N = pos.shape[0]
    b1, b2 = _dipole_kernels(pos, R, ii, jj)
    out = []
    for b, k in ((b1, 3), (b2, 6)):  # block entry (p, a, c) sits at row k i_p + a, column 3 j_p + c
        rows = np.broadcast_to(k * ii[:, None, None] + np.arange(k)[None, :, None], b.shape)
        cols = np.broadcast_to(3 * jj[:, None, None] + np.arange(3)[None, None, :], b.shape)
        out.append(csr_matrix((b.ravel(), (rows.ravel(), cols.ravel())), shape=(k * N, 3 * N)))
    return out[0], out[1]


def fmm_dipole_maps(pos, R, V, eps):
    """K1 V and K2 V over ALL ordered pairs (every j != i) by FMM3D, for V (3N, nd) real:
    the sources are the dipoles R_j^3 v_j.  fmm3dpy's potential of a dipole p is
    p . r / (4 pi r^3), its gradient -H/(4 pi) and the Hessian -grad H/(4 pi); the far
    field is this minus the near pairs' (:func:`dipole_pair_matrices`)."""
    import fmm3dpy  # core dependency, imported on first use

    N, nd = pos.shape[0], V.shape[1]
    p = (V.reshape(N, 3, nd) * R[:, None, None] ** 3).transpose(2, 1, 0)   # (nd, 3, N)
    out = fmm3dpy.lfmm3d(eps=eps, sources=np.ascontiguousarray(pos.T), nd=nd,
                         dipvec=np.ascontiguousarray(p), pg=3)
    grad = out.grad.reshape(nd, 3, N)
    hess = out.hess.reshape(nd, 6, N)
    w = 4.0 * np.pi * grad.transpose(2, 1, 0).reshape(3 * N, nd)
    g = (-4.0 * np.pi) * (hess * R[None, None, :]).transpose(2, 1, 0).reshape(6 * N, nd)
    return w, g


@lru_cache(maxsize=64)
def m2l_constants(ls, lt):
    """Real constants c (nt, ns) of the pair re-expansion in closed form,

        T[(k, m'), (n, m)] = c Y_(n+k)^(m-m')(u_hat) (Rt/d)^k (Rs/d)^(n+1) (Rs/Rt),

    (u = target - source centre, d = |u|; packed degrees 1..lt rows, 1..ls columns, see
    :func:`harmonics.packed_degrees`): the entries of the rotate-translate-rotate operator
    are spherical harmonics of degree n + k of the pair direction.  c is read off the
    exact operator (:class:`multipole._Interactions`) at three generic directions by least
    squares (agreement 3e-13; checked in tests/test_multipole_largen.py).  Returns
    (c, J = n + k, mu = m - m')."""
    from .multipole import _Interactions

    n_s, m_s = hm.packed_degrees(ls)
    n_t, m_t = hm.packed_degrees(lt)
    J = n_t[:, None] + n_s[None, :]
    mu = m_s[None, :] - m_t[:, None]
    num = np.zeros((n_t.size, n_s.size), complex)
    den = np.zeros((n_t.size, n_s.size))
    d = 3.0
    for u in ([0.3, -0.5, 0.81], [-0.7, 0.2, -0.4], [0.1, 0.9, 0.25]):
        u = d * np.asarray(u) / np.linalg.norm(u)
        inter = _Interactions(np.array([u, [0.0, 0.0, 0.0]]), np.ones(2), collinear=False,
                              pair_index=(np.array([0]), np.array([1])))
        T = np.empty((n_t.size, n_s.size), complex)
        for b in range(n_s.size):               # source sphere 1, one basis function each
            a = np.zeros((2, ls + 1, 2 * ls + 1), complex)
            a[1, n_s[b], ls + m_s[b]] = 1.0
            T[:, b] = inter.pairs(a, lt)[0, n_t, lt + m_t]
        Y = sph_harm_y(J, mu, np.arccos(u[2] / d), np.arctan2(u[1], u[0]))
        num += T * d ** (J + 1) * np.conj(Y)
        den += np.abs(Y) ** 2
    c = (num / den).real
    c.setflags(write=False)
    return c, J, mu


def pair_blocks(pos, ii, jj, ls, lt):
    """Radius-free re-expansion blocks T0 (nt, ns, P) of the pairs (ii, jj), source degrees
    1..ls to target degrees 1..lt (packed), from :func:`m2l_constants`:
    T0[(k, m'), (n, m)] = c Y_(n+k)^(m-m')(u_hat) / d^(n+k+1), u = pos[ii] - pos[jj].
    The operator of target i, source j is R_i^(k-1) T0 R_j^(n+2); that of target j,
    source i is R_j^(k-1) (-1)^(n+k) T0 R_i^(n+2) (Y_J(-u) = (-1)^J Y_J(u)), so one block
    serves both orders.  ``pos`` in units of the radii (keeps d^-(n+k+1) in range)."""
    c, J, mu = m2l_constants(ls, lt)
    u = pos[ii] - pos[jj]
    d = np.linalg.norm(u, axis=1)
    th, ph = np.arccos(np.clip(u[:, 2] / d, -1.0, 1.0)), np.arctan2(u[:, 1], u[:, 0])
    Jm = ls + lt
    # all Y_q^mu at once, (Jm+1, 2Jm+1, P), order mu at index mu mod (2Jm+1)
    Y = sph_harm_y_all(Jm, Jm, th, ph)
    Y /= d[None, None, :] ** (np.arange(Jm + 1)[:, None, None] + 1)
    T = Y[J, mu % (2 * Jm + 1)]                                              # (nt, ns, P)
    T *= c[:, :, None]
    return T


@lru_cache(maxsize=64)
def real_basis(l):
    """Unitary A (nl, nl) on packed degrees 1..l taking the coefficients c of a real
    potential (c_n,-m = (-1)^m conj(c_nm)) to real coordinates: c_n0, sqrt2 Re c_nm and
    sqrt2 Im c_nm (m > 0).  Complex-linear: for any coefficients x = p + i q (p, q real
    potentials) A x = A p + i A q, so a real operator in this basis acts on Re and Im."""
    n, m = hm.packed_degrees(l)
    A = np.zeros((n.size, n.size), complex)
    idx = {(a, b): k for k, (a, b) in enumerate(zip(n, m))}
    s2 = math.sqrt(2.0)
    for k, (a, b) in enumerate(zip(n, m)):
        if b == 0:
            A[k, k] = 1.0
        elif b > 0:
            kn = idx[(a, -b)]
            A[k, k], A[k, kn] = 1 / s2, (-1) ** b / s2                 # sqrt2 Re c_nm
            A[kn, k], A[kn, kn] = 1 / (1j * s2), -(-1) ** b / (1j * s2)  # sqrt2 Im c_nm
    A.setflags(write=False)
    return A


def real_blocks(T0, ls, lt):
    """The blocks of :func:`pair_blocks` (nt, ns, P) in the real basis of
    :func:`real_basis`: real (P, nt, ns), A_t T0 A_s^H (the imaginary part is round-off:
    the operator maps real potentials to real potentials)."""
    At, As = real_basis(lt).astype(T0.dtype, copy=False), real_basis(ls).astype(T0.dtype, copy=False)
    nt, ns, P = T0.shape
    # two BLAS products over all pairs at once on contiguous operands (a broadcast batched
    # matmul of small blocks, or gathering A's two nonzeros a row, is 2-50x slower)
    X = (At @ T0.reshape(nt, ns * P)).reshape(nt, ns, P)
    X = np.ascontiguousarray(X.transpose(2, 0, 1)).reshape(P * nt, ns) @ As.conj().T
    return np.ascontiguousarray(X.real).reshape(P, nt, ns)


class TruncatedInteractions:
    """Pair re-expansions with per-pair degrees (module docstring); the interface of
    :class:`magflex.magnetics.multipole._Interactions` that the solver uses for general
    3D arrangements (``total``, ``solve``).  ``full_degree``: pairs whose estimated
    degree reaches it are re-expanded at the solver's degree L (the near pairs, so that the
    adaptive loop's check on L sees them)."""

    collinear = False
    planar = False

    def __init__(self, pos, R, rtol, full_degree, tol_factor=PAIR_TOL_FACTOR, linear_tol=None):
        self.N = pos.shape[0]
        # storage precision of the blocks and far matrices (see FLOAT32_MIN_TOL)
        self.dtype = np.float32 if (linear_tol is not None and linear_tol >= FLOAT32_MIN_TOL) else np.float64
        scale = float(R.max())
        self.pos, self.R = pos / scale, R / scale
        N = self.N
        ii, jj, lp = pair_degrees(pos, R, rtol, tol_factor)   # the pairs with l_p >= 2
        self.pair_degree = lp
        self.n_far = N * (N - 1) - ii.size
        self.Q = _gradient_to_l2()
        self.K1 = self.K2 = self.S1 = self.S2 = None
        itemsize = np.dtype(self.dtype).itemsize
        self.far_fmm = bool(self.n_far) and 27 * N * N * itemsize > FAR_DENSE_BYTES
        if self.far_fmm:
            # all pairs by FMM3D minus the near pairs' dipole terms
            from .multipole import TRUNCATED_LINEAR_TOL  # the solver's GMRES tolerance

            self.S1, self.S2 = dipole_pair_matrices(self.pos, self.R, ii, jj)
            gmres_tol = linear_tol if linear_tol else TRUNCATED_LINEAR_TOL * rtol
            self.fmm_eps = max(FAR_FMM_EPS_FACTOR * gmres_tol, 1e-14)
        elif self.n_far:
            far = np.ones((N, N), bool)
            far[ii, jj] = False
            np.fill_diagonal(far, False)
            fi, fj = np.nonzero(far)
            K1, K2 = dipole_far_matrices(self.pos, self.R, fi, fj)
            self.K1, self.K2 = K1.astype(self.dtype, copy=False), K2.astype(self.dtype, copy=False)
        # unordered pairs (i < j; the degree is symmetric) of each degree l >= 2; l >=
        # full_degree -> "full" (None)
        up = ii < jj
        lcls = np.where(lp[up] >= full_degree, -1, lp[up])
        self.classes = [(None if l < 0 else int(l), ii[up][lcls == l], jj[up][lcls == l])
                        for l in np.unique(lcls)]
        self._blocks = {}

    def counts(self, L):
        """Ordered pairs per effective degree at solver degree L: {degree: count}
        (degree 1: point dipoles)."""
        out = {1: self.n_far} if self.n_far else {}
        for l, ci, _ in self.classes:
            k = L if l is None else min(l, L)
            out[k] = out.get(k, 0) + 2 * ci.size
        return out

    def _class_blocks(self, ls, lt, members):
        """Real blocks and index bookkeeping of the classes merged into (ls, lt), built
        once: (Tr, ci, cj, Si, Sj) with Si, Sj (N, P) sparse sums over the pairs of each
        target (i for the order j -> i, j for i -> j)."""
        key = (ls, lt, tuple(c[0] for c in members))
        if key not in self._blocks:
            from scipy.sparse import csr_matrix

            ci = np.concatenate([c[1] for c in members])
            cj = np.concatenate([c[2] for c in members])
            T0 = pair_blocks(self.pos, ci, cj, ls, lt)
            if self.dtype == np.float32:      # the basis change in single precision too
                T0 = T0.astype(np.complex64)
            Tr = real_blocks(T0, ls, lt).astype(self.dtype, copy=False)
            P, ones = ci.size, np.ones(ci.size, dtype=self.dtype)
            Si = csr_matrix((ones, (ci, np.arange(P))), shape=(self.N, P))
            Sj = csr_matrix((ones, (cj, np.arange(P))), shape=(self.N, P))
            self._blocks[key] = (Tr, ci, cj, Si, Sj)
        return self._blocks[key]

    def total(self, a, Lout):
        """sum_j T_ij a_j for every i to degree Lout, each pair at its degree; ``a``
        (N, La+1, 2La+1).  Degree 0 is left at zero (no force, moment or energy uses it)."""
        if a.ndim == 4:
            return np.stack([self.total(x, Lout) for x in a])
        N, La = self.N, a.shape[-2] - 1
        out = np.zeros((N, Lout + 1, 2 * Lout + 1), dtype=complex)
        # (source, target) degrees at this La: l < La -> (l, l + 1); l >= La and the near
        # pairs -> one class (La, La + 1) whose rows are cut to Lout
        groups = {}
        for c in self.classes:
            l = c[0]
            groups.setdefault((l, l + 1) if l is not None and l < La else (La, La + 1), []).append(c)
        if groups:
            # sources in the real basis (packed, degree-major: a class of degree ls uses the
            # prefix), scaled by R^(n+2); targets accumulated there too and mapped back once
            n_a, m_a = hm.packed_degrees(La)
            z = (a[:, n_a, La + m_a] @ real_basis(La).T) * self.R[:, None] ** (n_a + 2)
            Zf = np.stack([z.real, z.imag], axis=-1)                         # (N, nd, 2)
            Zr = Zf * ((-1.0) ** n_a)[None, :, None]                          # order i -> j
            Lw = min(La + 1, Lout)
            Wf = np.zeros((N, (Lw + 1) ** 2 - 1, 2))
            Wr = np.zeros_like(Wf)
        for (ls, lt), members in groups.items():
            Tr, ci, cj, Si, Sj = self._class_blocks(ls, lt, members)
            nt = (min(lt, Lout) + 1) ** 2 - 1
            ns = (ls + 1) ** 2 - 1
            X = np.empty((ci.size, ns, 4), dtype=Tr.dtype)
            X[:, :, :2] = Zf[cj, :ns]                                         # source j -> target i
            X[:, :, 2:] = Zr[ci, :ns]                                         # source i -> target j
            Y = np.matmul(Tr[:, :nt] if nt < Tr.shape[1] else Tr, X).reshape(ci.size, nt * 4)
            Wf[:, :nt] += (Si @ Y).reshape(N, nt, 4)[:, :, :2]
            Wr[:, :nt] += (Sj @ Y).reshape(N, nt, 4)[:, :, 2:]
        if groups:
            n_t, m_t = hm.packed_degrees(Lw)
            w = (Wf[..., 0] + 1j * Wf[..., 1]) + (Wr[..., 0] + 1j * Wr[..., 1]) * (-1.0) ** n_t
            out[:, n_t, Lout + m_t] += (w @ real_basis(Lw).conj()) * self.R[:, None] ** (n_t - 1)
        if self.n_far:
            v = _l1_linear(a[:, 1, La - 1:La + 2])                         # (N, 3) complex
            V = np.concatenate([v.real.reshape(-1, 1), v.imag.reshape(-1, 1)], axis=1)
            if self.far_fmm:
                w, g = fmm_dipole_maps(self.pos, self.R, V, self.fmm_eps)
                w -= self.S1 @ V
                g -= self.S2 @ V
            else:
                V = V.astype(self.dtype)
                w = (self.K1 @ V).astype(float)
                g = (self.K2 @ V).astype(float)
            w = (w[:, 0] + 1j * w[:, 1]).reshape(N, 3)
            g = (g[:, 0] + 1j * g[:, 1]).reshape(N, 6)
            out[:, 1, Lout - 1:Lout + 2] += hm.l1_from_vector(w)
            if Lout >= 2:
                out[:, 2, Lout - 2:Lout + 3] += g @ self.Q
        return out

    def solve(self, B, rhs, tol, x0=None):
        """(I - B T) a = rhs by restarted GMRES (module docstring).  Returns (a, relative
        residual, operator products, ok)."""
        N, L = self.N, rhs.shape[1] - 1
        if N == 1:
            return rhs.copy(), 0.0, 0, True
        n = np.arange(L + 1)[:, None]
        m = np.arange(-L, L + 1)[None, :]
        mask = (np.abs(m) <= n) & (n >= 1)
        nd = int(mask.sum())

        def unpack(v):
            a = np.zeros((N, L + 1, 2 * L + 1), dtype=complex)
            a[:, mask] = v.reshape(N, nd)
            return a

        products = [0]

        def matvec(v):
            products[0] += 1
            a = unpack(v)
            return (a - B[:, :, None] * self.total(a, L))[:, mask].ravel()

        b = rhs[:, mask].ravel()
        op = LinearOperator((N * nd, N * nd), matvec=matvec, dtype=complex)
        from .multipole import _pad
        g0 = None if x0 is None else _pad(x0, L)[:, mask].ravel()
        x, info = gmres(op, b, x0=g0, rtol=tol, atol=0.0, restart=min(GMRES_RESTART, N * nd),
                        maxiter=GMRES_MAXITER)
        its = products[0]          # operator products of GMRES (the iterations, restarts included)
        res = np.linalg.norm(matvec(x) - b) / max(np.linalg.norm(b), 1e-300)
        return unpack(x), res, its, info == 0

    def solve_many(self, B, rhs, tol):
        return np.stack([self.solve(B, r, tol)[0] for r in rhs])
