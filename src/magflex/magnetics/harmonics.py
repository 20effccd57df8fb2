"""Spherical-harmonic kernels for the multipole solver (pure functions over arrays).

Conventions
-----------
* Orthonormal complex spherical harmonics Y_n^m with the Condon-Shortley phase
  (``scipy.special.sph_harm_y``).
* Coefficient arrays have shape ``(..., L+1, 2L+1)``; entry ``[n, m + L]`` is the
  coefficient of degree n, order m (zero where |m| > n).
* Around a sphere of radius R the potential is written in units of R:
  exterior (outgoing) part ``sum a_nm (R/r)^(n+1) Y_nm``, regular (local) part
  ``sum A_nm (r/R)^n Y_nm``.
* Rotations: for R = Rz(alpha) Ry(beta) Rz(gamma) (active, zyz),
  ``Y_n^m(R^-1 x) = sum_m' Y_n^m'(x) D_m'm(R)`` with
  ``D_m'm = exp(-i m' alpha) d_m'm(beta) exp(-i m gamma)`` and
  ``d(beta) = exp(-i beta J_y)``.  ``d`` is applied as ``V exp(-i beta Lambda) V^H``
  with ``J_y = V Lambda V^H`` diagonalised once per degree: O(n^2) per degree and
  vector, stable to high degree because J_y's eigenvalues are the integers -n..n.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.special import gammaln

MAX_DEGREE = 400  # translation factors reach ~1e240 at 800!/(400!)^2: float64 limit


# ---------------------------------------------------------------------------------------
# degree-1 coefficients <-> Cartesian vectors
# ---------------------------------------------------------------------------------------
_S = math.sqrt(4.0 * math.pi / 3.0)


def l1_from_vector(v):
    """Coefficients (m = -1, 0, 1) of the function ``v . r_hat`` in Y_1^m; v shape (..., 3)
    (one product with a fixed complex 3 x 3 matrix)."""
    return np.asarray(v) @ _VECTOR_TO_L1


#: (x, y, z) -> (c_-1, c_0, c_1) of :func:`l1_from_vector`: c_-1 = S (x + i y)/sqrt(2),
#: c_0 = S z, c_1 = S (-x + i y)/sqrt(2)
_VECTOR_TO_L1 = np.array([[_S / math.sqrt(2.0), 0.0, -_S / math.sqrt(2.0)],
                          [1j * _S / math.sqrt(2.0), 0.0, 1j * _S / math.sqrt(2.0)],
                          [0.0, _S, 0.0]])
_VECTOR_TO_L1.setflags(write=False)


def vector_from_l1(c):
    """Inverse of :func:`l1_from_vector` (real part of the result is returned): one real
    product of (Re, Im) of the three coefficients with a fixed 6 x 3 matrix."""
    c = np.asarray(c, dtype=complex)
    if c.strides[-1] != c.itemsize:          # (Re, Im) pairs must be adjacent for the view
        c = np.ascontiguousarray(c)
    return c.view(float) @ _L1_TO_VECTOR


#: (Re c_-1, Im c_-1, Re c_0, Im c_0, Re c_1, Im c_1) -> (x, y, z) of :func:`vector_from_l1`:
#: x = Re(c_-1 - c_1)/(sqrt(2) S), y = Im(c_-1 + c_1)/(sqrt(2) S), z = Re(c_0)/S
_L1_TO_VECTOR = np.zeros((6, 3))
_L1_TO_VECTOR[[0, 4, 1, 5, 2], [0, 0, 1, 1, 2]] = np.array([1, -1, 1, 1, math.sqrt(2.0)]) \
    / (math.sqrt(2.0) * _S)
_L1_TO_VECTOR.setflags(write=False)


# ---------------------------------------------------------------------------------------
# projection of functions on the unit sphere
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=32)
def sphere_quadrature(L: int):
    """Gauss-Legendre x trapezoid grid exact for spherical polynomials of degree <= 2L+1.

    Returns (points (Q, 3), weights (Q,), theta (Q,), phi (Q,)).
    """
    nt = L + 1
    nphi = 2 * L + 2
    x, w = np.polynomial.legendre.leggauss(nt)
    theta = np.arccos(x)
    phi = 2 * np.pi * np.arange(nphi) / nphi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    W = np.repeat(w[:, None], nphi, axis=1) * (2 * np.pi / nphi)
    pts = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    return pts, W.ravel(), T.ravel(), P.ravel()


@lru_cache(maxsize=32)
def _ylm_table(L: int):
    """Y_n^m at the quadrature nodes of :func:`sphere_quadrature`: (Q, L+1, 2L+1)."""
    from scipy.special import sph_harm_y

    _, _, T, P = sphere_quadrature(L)
    Y = np.zeros((T.size, L + 1, 2 * L + 1), dtype=complex)
    for n in range(L + 1):
        for m in range(-n, n + 1):
            Y[:, n, m + L] = sph_harm_y(n, m, T, P)
    return Y


def project(values, L: int):
    """Coefficients up to degree L of a function sampled at ``sphere_quadrature(L)`` nodes.

    ``values`` shape (Q,) or (Q, K); exact for band-limited functions of degree <= L+1.
    """
    _, W, _, _ = sphere_quadrature(L)
    Y = _ylm_table(L)
    return np.einsum("q...,qnm->...nm", values * (W if np.ndim(values) == 1 else W[:, None]),
                     Y.conj())


def evaluate(coeffs, L: int):
    """Values at the quadrature nodes of sum c_nm Y_nm; coeffs (..., L+1, 2L+1) -> (..., Q)."""
    return np.einsum("...nm,qnm->...q", coeffs, _ylm_table(L))


# ---------------------------------------------------------------------------------------
# rotations
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=None)
def jy_eigen(n: int):
    """Eigen-decomposition J_y = V diag(lam) V^H in the basis m = -n..n."""
    m = np.arange(-n, n)  # J+ |m> = sqrt(n(n+1) - m(m+1)) |m+1>
    jp = np.sqrt(n * (n + 1) - m * (m + 1.0))
    J = np.zeros((2 * n + 1, 2 * n + 1), dtype=complex)
    J[np.arange(1, 2 * n + 1), np.arange(0, 2 * n)] = jp / 2j   # <m+1|Jy|m>
    J[np.arange(0, 2 * n), np.arange(1, 2 * n + 1)] = -jp / 2j  # <m-1|Jy|m>
    lam, V = np.linalg.eigh(J)
    return np.rint(lam), V


def rotate(c, alpha, beta, gamma):
    """Apply D(Rz(alpha) Ry(beta) Rz(gamma)) to coefficient arrays.

    ``c`` shape (P, L+1, 2L+1); angles scalars or arrays of shape (P,).  Returns the
    coefficients of the rotated function f(R^-1 x) where f has coefficients c.
    """
    c = np.asarray(c, dtype=complex)
    P, L1, M = c.shape
    L = L1 - 1
    alpha, beta, gamma = (np.broadcast_to(np.asarray(a, dtype=float), (P,)) for a in (alpha, beta, gamma))
    ms = np.arange(-L, L + 1)
    out = np.zeros_like(c)
    pg = np.exp(-1j * np.outer(gamma, ms))  # (P, 2L+1)
    pa = np.exp(-1j * np.outer(alpha, ms))
    x = c * pg[:, None, :]
    for n in range(L1):
        sl = slice(L - n, L + n + 1)
        lam, V = jy_eigen(n)
        y = x[:, n, sl] @ V.conj()            # V^H x  (row-vector form)
        y *= np.exp(-1j * np.outer(beta, lam))
        out[:, n, sl] = y @ V.T                # V y
    return out * pa[:, None, :]


def rotation_to(u):
    """Euler angles (alpha, beta) of the rotation Rz(alpha) Ry(beta) taking z-hat to u (P, 3)."""
    u = np.asarray(u, dtype=float)
    beta = np.arccos(np.clip(u[..., 2] / np.linalg.norm(u, axis=-1), -1.0, 1.0))
    alpha = np.arctan2(u[..., 1], u[..., 0])
    return alpha, beta


# ---------------------------------------------------------------------------------------
# axial translation (outgoing about a source -> regular about a target at +d z-hat)
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=16)
def axial_factors(L: int):
    """F[mm] (L+1-mm, L+1-mm) for mm = 0..L, degrees k, n = mm..L.

    For a source at the origin and target at +d z-hat, radii Rs, Rt (scaled units):
    ``A_t[k, m] = sum_n F[|m|][k, n] (Rt/d)^k (Rs/d)^(n+1) (Rs/Rt) a_s[n, m]``
    (each sphere's potential is in units of H*R_own, hence Rs/Rt).
    Derived from P_n^m(cos th_A)/r_A^(n+1) = sum_k (-1)^(k+m) (n+k)!/((n-m)!(k+m)!)
    r_B^k P_k^m(cos th_B)/d^(n+k+1) (m >= 0, no Condon-Shortley phase; checked
    numerically in the tests -- the form with (n+k)!/((n+m)!(k-m)!) found in
    some notes is right only for m = 0), changed to the orthonormal basis, where the
    phase of order m cancels and the normalisations leave sqrt(N_n^2/N_k^2).
    """
    if L > MAX_DEGREE:
        raise ValueError(f"degree {L} exceeds the supported maximum {MAX_DEGREE}")
    out = []
    for mm in range(L + 1):
        deg = np.arange(mm, L + 1)
        k = deg[:, None]
        n = deg[None, :]
        logN2 = lambda q: np.log((2 * q + 1) / (4 * np.pi)) + gammaln(q - mm + 1) - gammaln(q + mm + 1)
        logF = (0.5 * (logN2(n) - logN2(k)) + gammaln(n + k + 1) - gammaln(n - mm + 1)
                - gammaln(k + mm + 1))
        sign = np.where((k + mm) % 2 == 0, 1.0, -1.0)
        out.append(sign * np.exp(logF))
    return tuple(out)


@lru_cache(maxsize=16)
def _axial_dense(L):
    """axial_factors(L) laid out per order m = -L..L as (2L+1, L+1, L+1), zero-padded."""
    F = axial_factors(L)
    out = np.zeros((2 * L + 1, L + 1, L + 1))
    for mm in range(L + 1):
        out[L + mm, mm:, mm:] = F[mm]
        out[L - mm, mm:, mm:] = F[mm]
    return out


def translate_axial(c, d, Rs, Rt, flip=None):
    """Translate outgoing coefficients c (P, L+1, 2L+1) along +z by distances d (P,).

    ``flip`` (P,) bool: translate along -z instead (factor (-1)^(n+k)).
    Returns regular coefficients about the targets, shape like c.
    """
    P, L1, M = c.shape
    L = L1 - 1
    F = axial_factors(L)
    deg = np.arange(L1)
    Rs, Rt = np.asarray(Rs, float)[:, None], np.asarray(Rt, float)[:, None]
    # potentials are scaled by H*R of their own sphere: the factor Rs/Rt converts
    s_out = (Rs / np.asarray(d, float)[:, None]) ** (deg + 1) * (Rs / Rt)  # (P, L+1)
    s_in = (Rt / np.asarray(d, float)[:, None]) ** deg
    if flip is not None:
        sgn = np.where(np.asarray(flip)[:, None], (-1.0) ** deg, 1.0)
        s_out = s_out * sgn
        s_in = s_in * sgn
    x = c * s_out[:, :, None]
    if L <= 60:  # one batched matmul over orders: F_all (2L+1, L+1, L+1) @ x (2L+1, L+1, P)
        # (x laid out contiguously first: a strided operand takes numpy's slow non-BLAS loop,
        # 20x slower for many pairs)
        out = np.matmul(_axial_dense(L), np.ascontiguousarray(np.transpose(x, (2, 1, 0))))
        return np.transpose(out, (2, 1, 0)) * s_in[:, :, None]
    out = np.zeros_like(c)
    for mm in range(L1):
        cols = [L + mm] if mm == 0 else [L - mm, L + mm]
        blk = x[:, mm:, cols]                         # (P, L+1-mm, ncol)
        out[:, mm:, cols] = F[mm] @ blk
    return out * s_in[:, :, None]


@lru_cache(maxsize=16)
def packed_degrees(L: int):
    """(n, m) of the packed coefficient vector of degrees 1..L: index n^2 - 1 + n + m.

    Degree-major, so the packing of degree L is a prefix of that of degree L + 1."""
    n = np.concatenate([np.full(2 * k + 1, k) for k in range(1, L + 1)]).astype(int)
    m = np.concatenate([np.arange(-k, k + 1) for k in range(1, L + 1)]).astype(int)
    return n, m


@lru_cache(maxsize=16)
def planar_translation_kernel(L: int):
    """Pair re-expansion of a source and a target in the frame's xy plane, without its
    pair-dependent factors: C (Q1, Q0) on packed degrees 1..L+1 (rows, target) x 1..L
    (columns, source), see :func:`packed_degrees`.

    For a pair axis u = d (cos alpha, sin alpha, 0) (beta = pi/2 for every pair) the
    rotate-translate-rotate re-expansion is D(R)^H Tax(d) D(R) with D = d(pi/2) exp(i alpha m):
    its entries are ``s_in[k] exp(-i alpha m) C[(k,m),(n,m')] exp(i alpha m') s_out[n]``
    with the axial scalings s_in[k] = (Rt/d)^k, s_out[n] = (Rs/d)^(n+1) Rs/Rt (as in
    :func:`translate_axial`).  Only C = d_k(pi/2)^H F_|m|[k, n] d_n(pi/2) is a matrix
    product; it is real and the same for every pair, so an operator of N spheres in a plane
    is assembled by scaling one precomputed matrix.  C keeps the parity (n + m) mod 2 (the
    reflection through the plane); cross-parity entries are round-off and set to 0.
    """
    F = _axial_dense(L + 1)                      # (2(L+1)+1, L+2, L+2), orders -L-1..L+1
    nr, mr = packed_degrees(L + 1)
    nc, mc = packed_degrees(L)
    C = np.zeros((nr.size, nc.size))
    dmat = {}
    for n in range(1, L + 2):
        # d(-pi/2) = exp(i pi/2 J_y) is real (Condon-Shortley): drop the round-off imaginary part
        lam, V = jy_eigen(n)
        dmat[n] = ((V * np.exp(1j * (np.pi / 2) * lam)[None, :]) @ V.conj().T).real
    for k in range(1, L + 2):
        rk = slice(k * k - 1, (k + 1) ** 2 - 1)
        for n in range(1, L + 1):
            cn = slice(n * n - 1, (n + 1) ** 2 - 1)
            mm = np.arange(-min(k, n), min(k, n) + 1)
            Tkn = np.zeros((2 * k + 1, 2 * n + 1))
            Tkn[mm + k, mm + n] = F[mm + L + 1, k, n]
            C[rk, cn] = dmat[k].conj().T @ Tkn @ dmat[n]
    C[((nr + mr) % 2)[:, None] != ((nc + mc) % 2)[None, :]] = 0.0
    C.setflags(write=False)
    return C


# ---------------------------------------------------------------------------------------
# forces and torques from (a, A) pairs
# ---------------------------------------------------------------------------------------
def fz_coefficient(L: int):
    """c[n, m] = sqrt((2n+1)/(2n-1) (n^2 - m^2)) for n = 1..L (0 elsewhere)."""
    n = np.arange(L + 1)[:, None].astype(float)
    m = np.arange(-L, L + 1)[None, :].astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sqrt(np.where(n >= 1, (2 * n + 1) / (2 * n - 1), 0.0) * np.clip(n ** 2 - m ** 2, 0, None))
    return np.nan_to_num(c)


def interaction_sum(a, A):
    """sum (2n+1) Re(A_nm conj(a_nm)): the interaction energy / (mu0 H^2 R^3)."""
    L = a.shape[-2] - 1
    n = np.arange(L + 1)[:, None]
    return ((2 * n + 1) * np.real(A * np.conj(a))).sum(axis=(-2, -1))


def forces_and_torques(a, A, torques=True):
    """Cartesian force (P, 3) and torque about each centre (P, 3), dimensionless
    (times mu0 H^2 R^2 and mu0 H^2 R^3).

    U(shift) = sum (2n+1) A_nm(shift) conj(a_nm) is the interaction energy of the frozen
    magnetization with the external field; F = -dU/dx, T = -dU/d(angle).  Ladders used:
    d+(r^n Y_nm) = p r^(n-1) Y_(n-1,m+1), d-(r^n Y_nm) = q r^(n-1) Y_(n-1,m-1) with
    d+- = d/dx +- i d/dy, p = f sqrt((n-m)(n-m-1)), q = -f sqrt((n+m)(n+m-1)),
    f = sqrt((2n+1)/(2n-1)); and L+- Y_nm = sqrt(n(n+1) - m(m+-1)) Y_(n,m+-1).
    ``A`` may have a higher degree than ``a`` (the force needs A to degree L+1); their
    leading axes broadcast against each other.

    The six ladder sums S_q = sum_t w_t A[t] conj(a[t']) are one gather of the paired
    coefficients, one product and one segmented sum over the term lists of
    :func:`_force_terms` (a handful of numpy calls whatever the degree: the solver's
    small cases are call-overhead bound), then one real 12 x 6 combination into F, T.
    """
    FT = force_torque_sums(a, A, torques)
    return (FT, None) if not torques else (FT[..., :3], FT[..., 3:])


def force_torque_sums(a, A, torques=True, max_order=None):
    """:func:`forces_and_torques` as one array (..., 6): (F, T), or (..., 3): F alone
    without ``torques``.  ``max_order``: a bound of the orders |m| present in ``a``, if the
    caller knows one (else they are found from ``a``)."""
    LA, La = A.shape[-2] - 1, a.shape[-2] - 1
    # every term pairs a_(n,m) with A at order m or m +- 1: only the orders |m| <= ma + 1
    # (ma the highest order present in a) contribute -- e.g. 3 of 2L+1 columns for a field
    # along a row -- so the terms run over those (the same terms, fewer zeros)
    if max_order is None:
        a_cols = np.flatnonzero(a.reshape(-1, a.shape[-1]).any(axis=0))
        ma = int(np.abs(a_cols - La).max()) if a_cols.size else 0
    else:
        ma = min(int(max_order), La)
    iA, ia, w, starts = _force_terms(LA, La, ma, bool(torques))
    Ga = np.take(a.reshape(a.shape[:-2] + (-1,)), ia, axis=-1)
    G = np.take(A.reshape(A.shape[:-2] + (-1,)), iA, axis=-1) * np.conj(Ga, out=Ga)
    G *= w
    S = np.add.reduceat(G, starts, axis=-1)            # (..., 6): Sp, Sm, Sz, Tp, Tm, Tz
    q = S.shape[-1]
    return S.view(float) @ _FT_COMBINE[:2 * q, :q]


#: (Re, Im) of the ladder sums (Sp, Sm, Sz, Tp, Tm, Tz) -> (F, T):
#: F = (-Re(Sp + Sm)/2, -Im(Sp - Sm)/2, -Re Sz), T = (Im(Tp + Tm)/2, -Re(Tp - Tm)/2, Im Tz)
_FT_COMBINE = np.zeros((12, 6))
for (_row, _col), _v in {(0, 0): -0.5, (2, 0): -0.5, (1, 1): -0.5, (3, 1): 0.5, (4, 2): -1.0,
                         (7, 3): 0.5, (9, 3): 0.5, (6, 4): -0.5, (8, 4): 0.5, (11, 5): 1.0}.items():
    _FT_COMBINE[_row, _col] = _v
_FT_COMBINE.setflags(write=False)


@lru_cache(maxsize=32)
def _force_terms(LA, La, ma, torques):
    """Term lists of :func:`forces_and_torques` for A of degree LA, a of degree La with
    orders |m| <= ma, cached per key because they depend on nothing else (rebuilding
    them is most of the cost of a small case; ~2 MB at degree 120 with every order).

    Returns flat indices into A (..., (LA+1)(2LA+1)) and a (..., (La+1)(2La+1)), the real
    weights, and the start of each sum's segment (Sp, Sm, Sz and, with ``torques``, Tp,
    Tm, Tz): S_q pairs A_(n,m) with a_(n-1,m+1), a_(n-1,m-1), a_(n-1,m) (the force
    ladders) and a_(n,m+1), a_(n,m-1), a_(n,m) (the rotation ladders); only terms with a
    nonzero weight and a in range are listed (an empty segment gets one zero term:
    ``np.add.reduceat`` needs one)."""
    weights = _force_weights(LA)
    n = np.arange(LA + 1)[:, None]
    m = np.arange(-LA, LA + 1)[None, :]
    shifts = [(1, 1), (1, -1), (1, 0)] + ([(0, 1), (0, -1), (0, 0)] if torques else [])
    iA, ia, w, starts = [], [], [], []
    for Wq, (dn, dm) in zip(weights, shifts):
        n_a, m_a = n - dn, m + dm                     # the paired coefficient of a
        keep = ((Wq != 0) & (np.abs(m) <= n) & (n_a >= 0) & (n_a <= La)
                & (np.abs(m_a) <= np.minimum(n_a, ma)))
        rows, cols = np.nonzero(keep)
        wq = Wq[rows, cols]
        if rows.size == 0:                            # A_00 a_00 with weight 0
            rows, cols, dn, dm, wq = np.zeros(1, int), np.full(1, LA), 0, 0, np.zeros(1)
        starts.append(sum(x.size for x in w))
        iA.append(rows * (2 * LA + 1) + cols)
        ia.append((rows - dn) * (2 * La + 1) + (cols - LA + dm) + La)
        w.append(wq)
    out = (np.concatenate(iA), np.concatenate(ia), np.concatenate(w), np.array(starts))
    for x in out:
        x.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def ladder_coefficients(L):
    """(p, q, c) on the (n, m) grid: d+ (r^n Y_nm) = p r^(n-1) Y_(n-1,m+1),
    d- (r^n Y_nm) = q r^(n-1) Y_(n-1,m-1), d_z (r^n Y_nm) = c r^(n-1) Y_(n-1,m)."""
    n = np.arange(L + 1)[:, None].astype(float)
    m = np.arange(-L, L + 1)[None, :].astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.nan_to_num(np.sqrt(np.where(n >= 1, (2 * n + 1) / (2 * n - 1), 0.0)))
    p = f * np.sqrt(np.clip((n - m) * (n - m - 1), 0, None))
    q = -f * np.sqrt(np.clip((n + m) * (n + m - 1), 0, None))
    return p, q, fz_coefficient(L)


@lru_cache(maxsize=64)
def _force_weights(L):
    n = np.arange(L + 1)[:, None].astype(float)
    m = np.arange(-L, L + 1)[None, :].astype(float)
    p, q, c = ladder_coefficients(L)
    w = 2 * n - 1
    lp = np.sqrt(np.clip(n * (n + 1) - m * (m + 1), 0, None))
    lm = np.sqrt(np.clip(n * (n + 1) - m * (m - 1), 0, None))
    return w * p, w * q, w * c, (2 * n + 1) * lp, (2 * n + 1) * lm, (2 * n + 1) * m


def pad(c, L):
    """Zero-pad / truncate coefficient arrays to degree L."""
    N, L1, M = c.shape
    Lc = L1 - 1
    out = np.zeros((N, L + 1, 2 * L + 1), dtype=complex)
    k = min(L, Lc)
    out[:, :k + 1, L - k:L + k + 1] = c[:, :k + 1, Lc - k:Lc + k + 1]
    return out
