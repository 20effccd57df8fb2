"""Test-only reference implementations (oracles).  Nothing in ``src/`` imports this module,
and it uses no product code except where stated (``harmonics.rotate``, itself checked
against direct evaluation of spherical harmonics in test_harmonics.py)."""
import math

import numpy as np
from scipy.optimize import brentq

MU0 = 4e-7 * math.pi  # written out here so that the oracles do not depend on magflex.units


# ---------------------------------------------------------------------------------------
# quadrature on the unit sphere
# ---------------------------------------------------------------------------------------
def sphere_quadrature(L):
    """Gauss-Legendre (in cos theta) x trapezoid (in phi) rule, exact for spherical
    polynomials of degree <= 2L + 1.  Returns points (Q, 3) and weights (Q,) (sum 4 pi)."""
    x, w = np.polynomial.legendre.leggauss(L + 1)
    nphi = 2 * L + 2
    phi = 2 * np.pi * np.arange(nphi) / nphi
    st = np.sqrt(1.0 - x ** 2)
    pts = np.stack([np.outer(st, np.cos(phi)), np.outer(st, np.sin(phi)),
                    np.outer(x, np.ones(nphi))], axis=-1).reshape(-1, 3)
    return pts, np.outer(w, np.full(nphi, 2 * np.pi / nphi)).ravel()


# ---------------------------------------------------------------------------------------
# forces and torques from expansion coefficients, by rotated z formulas
# ---------------------------------------------------------------------------------------
def _fz_coefficient(L):
    n = np.arange(L + 1)[:, None].astype(float)
    m = np.arange(-L, L + 1)[None, :].astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sqrt(np.where(n >= 1, (2 * n + 1) / (2 * n - 1), 0.0) * np.clip(n ** 2 - m ** 2, 0, None))
    return np.nan_to_num(c)


def force_z(a, A):
    """Dimensionless F_z = -sum (2k+1) c_{k+1,m} Re(A_{k+1,m} conj(a_{k,m})): the axial
    force between an outgoing (a) and a regular (A) expansion, from d_z(r^n Y_nm) =
    c_nm r^(n-1) Y_(n-1,m) (no ladder operators)."""
    L = a.shape[-2] - 1
    c = _fz_coefficient(L)
    k = np.arange(L)[:, None]
    term = (2 * k + 1) * c[1:, :] * np.real(A[..., 1:, :] * np.conj(a[..., :-1, :]))
    return -term.sum(axis=(-2, -1))


def torque_z(a, A):
    """Dimensionless T_z = -sum (2n+1) Re(i m A_nm conj(a_nm)) (d/dphi of Y_nm is i m Y_nm)."""
    L = a.shape[-2] - 1
    n = np.arange(L + 1)[:, None]
    m = np.arange(-L, L + 1)[None, :]
    return -((2 * n + 1) * np.real(1j * m * A * np.conj(a))).sum(axis=(-2, -1))


_TO_X = (0.0, -np.pi / 2, 0.0)          # D(Ry(pi/2))^H : frame with z' = x
_TO_Y = (0.0, -np.pi / 2, -np.pi / 2)   # D(Rz(pi/2) Ry(pi/2))^H : frame with z' = y


def forces_and_torques_by_rotation(a, A):
    """F and T of each (a, A) pair: the z components by :func:`force_z` / :func:`torque_z`,
    the x and y components by the same formulas in frames rotated to put x or y on z
    (an independent route to ``harmonics.forces_and_torques``, which uses ladders)."""
    from magflex.magnetics.harmonics import rotate

    LA, La = A.shape[-2] - 1, a.shape[-2] - 1
    if La < LA:
        ap = np.zeros_like(A)
        ap[..., :La + 1, LA - La:LA + La + 1] = a
        a = ap
    F = np.empty(a.shape[:-2] + (3,))
    T = np.empty_like(F)
    F[..., 2] = force_z(a, A)
    T[..., 2] = torque_z(a, A)
    for axis, ang in ((0, _TO_X), (1, _TO_Y)):
        ar, Ar = rotate(a, *ang), rotate(A, *ang)
        F[..., axis] = force_z(ar, Ar)
        T[..., axis] = torque_z(ar, Ar)
    return F, T


# ---------------------------------------------------------------------------------------
# point dipoles
# ---------------------------------------------------------------------------------------
def dipole_field_gradient(r, m):
    """dH_a/dx_b (..., 3, 3) at displacement r (..., 3) from a point dipole m (..., 3):
    the derivative of H = (3 r (r.m)/r^5 - m/r^3)/(4 pi)."""
    d2 = np.sum(r * r, axis=-1)[..., None, None]
    rm = np.sum(r * m, axis=-1)[..., None, None]
    rr = r[..., :, None] * r[..., None, :]
    I = np.eye(3)
    mr = m[..., :, None] * r[..., None, :] + r[..., :, None] * m[..., None, :]
    return 3.0 / (4 * np.pi * d2 ** 2.5) * (mr + rm * I - 5.0 * rm * rr / d2)


def dense_dipoles(pos, radii, mu, H, G=None):
    """Mutual point dipoles, dense float64: moments from the 3N x 3N system
    m_i = alpha_i (H_i + sum_j T_ij m_j), alpha = 4 pi R^3 (mu-1)/(mu+2); forces
    F_i = mu0 (grad H_loc) m_i with grad H_loc the sum of the neighbours' dipole field
    gradients plus the applied gradient G (N, 3, 3)."""
    pos = np.asarray(pos, float)
    N = len(pos)
    r = pos[:, None, :] - pos[None, :, :]          # r[i, j] = x_i - x_j (from j to i)
    d = np.linalg.norm(r, axis=2)
    np.fill_diagonal(d, np.inf)
    T = (3 * r[..., :, None] * r[..., None, :] / d[..., None, None] ** 5
         - np.eye(3) / d[..., None, None] ** 3) / (4 * np.pi)
    T = T.transpose(0, 2, 1, 3).reshape(3 * N, 3 * N)
    radii = np.broadcast_to(np.asarray(radii, float), (N,))
    mu = np.broadcast_to(np.asarray(mu, float), (N,))
    a = np.repeat(4 * np.pi * radii ** 3 * (mu - 1) / (mu + 2), 3)
    m = np.linalg.solve(np.eye(3 * N) - a[:, None] * T, a * np.asarray(H, float).ravel()).reshape(N, 3)
    F = np.zeros((N, 3))
    for i in range(N):
        others = np.arange(N) != i
        Gi = dipole_field_gradient(r[i, others], m[others]).sum(axis=0)
        if G is not None:
            Gi = Gi + G[i]
        F[i] = MU0 * Gi @ m[i]        # grad H symmetric (curl-free): (m.grad)H = G m
    return m, F


# ---------------------------------------------------------------------------------------
# spheres
# ---------------------------------------------------------------------------------------
def saturating_sphere_moment(M, R, H0):
    """Moment of a sphere of a saturating material M(H) in a uniform field H0 (A/m): the
    interior field is uniform and solves H_in + M(H_in)/3 = H0 (scalar root)."""
    if H0 == 0:
        return 0.0
    Hin = brentq(lambda h: h + float(M(h)) / 3.0 - H0, 0.0, H0, xtol=1e-15 * H0, rtol=1e-15)
    return 4.0 / 3.0 * np.pi * R ** 3 * float(M(Hin))


def mutual_dipole_pair(alpha, H0, d):
    """Two equal point dipoles (polarizability alpha) at centre distance d in a field H0:
    (m, F) for the field along the line (attraction, F < 0 on the second) and across it
    (repulsion): m = alpha H0/(1 - 2k) or alpha H0/(1 + k), k = alpha/(4 pi d^3),
    F = -3 mu0 m^2/(2 pi d^4) or +3 mu0 m^2/(4 pi d^4)."""
    k = alpha / (4 * np.pi * d ** 3)
    m_par, m_perp = alpha * H0 / (1 - 2 * k), alpha * H0 / (1 + k)
    return ((m_par, -3 * MU0 * m_par ** 2 / (2 * np.pi * d ** 4)),
            (m_perp, 3 * MU0 * m_perp ** 2 / (4 * np.pi * d ** 4)))


def eb_first_frequency(L, EI, m, point_masses=(), n=80):
    """First natural frequency (Hz) of a clamped-free Euler-Bernoulli beam (bending
    stiffness EI, mass per length m) carrying point masses [(s, M)]: Hermite cubic finite
    elements with consistent mass (an oracle independent of the rod model)."""
    from scipy.linalg import eigh

    h = L / n
    k = EI / h ** 3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    mm = m * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                 [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    K = np.zeros((2 * n + 2, 2 * n + 2))
    M = np.zeros_like(K)
    for e in range(n):
        i = slice(2 * e, 2 * e + 4)
        K[i, i] += k
        M[i, i] += mm
    for s, Mp in point_masses:
        e = min(int(s // h), n - 1)
        x = (s - e * h) / h
        N = np.array([1 - 3 * x * x + 2 * x ** 3, h * (x - 2 * x * x + x ** 3), 3 * x * x - 2 * x ** 3,
                      h * (-x * x + x ** 3)])
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Mp * np.outer(N, N)
    w2 = eigh(K[2:, 2:], M[2:, 2:], eigvals_only=True)[0]
    return float(np.sqrt(w2) / (2 * np.pi))
