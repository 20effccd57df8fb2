"""Kernels of the multipole solver against direct evaluation of spherical harmonics."""
import numpy as np
import pytest
from scipy.special import sph_harm_y
from scipy.spatial.transform import Rotation

from magflex.magnetics import harmonics as hm

from oracles import forces_and_torques_by_rotation, sphere_quadrature

rng = np.random.default_rng(7)


def random_real_coeffs(L, P=1):
    """Coefficients of a real function (a_{n,-m} = (-1)^m conj(a_{nm}))."""
    c = np.zeros((P, L + 1, 2 * L + 1), complex)
    for n in range(L + 1):
        for m in range(n + 1):
            z = rng.normal(size=P) + 1j * rng.normal(size=P)
            if m == 0:
                z = z.real
            c[:, n, L + m] = z
            c[:, n, L - m] = (-1) ** m * np.conj(z)
    return c


def series(c, x, kind, L):
    """sum c_nm f_n(r) Y_nm at points x: kind 'out' (1/r^(n+1)) or 'reg' (r^n)."""
    r = np.linalg.norm(x, axis=-1)
    th, ph = np.arccos(x[:, 2] / r), np.arctan2(x[:, 1], x[:, 0])
    tot = 0
    for n in range(L + 1):
        rad = r ** (-(n + 1)) if kind == "out" else r ** n
        for m in range(-n, n + 1):
            tot = tot + c[n, m + L] * rad * sph_harm_y(n, m, th, ph)
    return tot


def assert_roundoff(actual, expected, scale=None, tol=1e-13):
    """Agreement to round-off: |actual - expected| <= tol * max|expected| (measured <= 1.3e-14
    for every check in this file)."""
    scale = np.abs(expected).max() if scale is None else scale
    np.testing.assert_allclose(actual, expected, rtol=0, atol=tol * scale)


def test_rotation_matches_rotated_function():
    L = 8
    c = random_real_coeffs(L)
    al, be, ga = 0.4, 1.3, -2.1
    Rm = Rotation.from_euler("ZYZ", [al, be, ga]).as_matrix()
    x = rng.normal(size=(10, 3))
    lhs = series(c[0], x @ np.linalg.inv(Rm).T, "reg", L)  # f(R^-1 x)
    rhs = series(hm.rotate(c, al, be, ga)[0], x, "reg", L)
    # both sides are exact finite sums: agreement to round-off (measured 3.5e-15)
    assert_roundoff(rhs, lhs)


def test_rotation_is_unitary_at_high_degree():
    # D is unitary degree by degree and D(R)^-1 = Rz(-gamma) Ry(-beta) Rz(-alpha):
    # a loss of accuracy of the J_y eigenvectors at high n would show here
    L = 150
    c = np.zeros((1, L + 1, 2 * L + 1), complex)
    c[0, L, :] = rng.normal(size=2 * L + 1)
    r = hm.rotate(c, 0.3, 2.0, 1.0)
    np.testing.assert_allclose(np.linalg.norm(r), np.linalg.norm(c), rtol=1e-13, atol=0)
    inv = hm.rotate(hm.rotate(hm.rotate(r, -0.3, 0, 0), 0, -2.0, 0), -1.0, 0, 0)
    assert_roundoff(inv, c)   # measured 4.4e-15


# Lt <= 60 takes the batched dense path (_axial_dense, used by most solves), Lt > 60 the
# per-order loop; both must re-expand exactly
@pytest.mark.parametrize("Lt", [40, 70])
@pytest.mark.parametrize("flip", [False, True])
def test_axial_translation_reexpands_outgoing_field(flip, Lt):
    Ls, d = 6, 2.5  # |x| < ~1: target truncation (1/2.5)^Lt < 1e-16
    c = np.zeros((1, Lt + 1, 2 * Lt + 1), complex)
    c[0, :Ls + 1, Lt - Ls:Lt + Ls + 1] = random_real_coeffs(Ls)[0]
    t = hm.translate_axial(c, np.array([d]), np.array([1.0]), np.array([1.0]),
                           flip=np.array([flip]))
    x = rng.normal(size=(6, 3)) * 0.3
    centre = np.array([0, 0, -d if flip else d])
    exact = series(c[0], x + centre, "out", Lt)
    approx = series(t[0], x, "reg", Lt)
    assert_roundoff(approx, exact)   # measured <= 1.3e-14


def test_axial_translation_batch_with_unequal_radii():
    # two pairs in one call, each with its own distance and radii: the potential around
    # the source is Rs sum c (Rs/r)^(n+1) Y, around the target Rt sum t (r/Rt)^n Y
    Ls, Lt = 5, 40
    d, Rs, Rt = np.array([2.8, 3.5]), np.array([1.0, 0.7]), np.array([0.6, 1.2])
    c = np.zeros((2, Lt + 1, 2 * Lt + 1), complex)
    c[:, :Ls + 1, Lt - Ls:Lt + Ls + 1] = random_real_coeffs(Ls, P=2)
    t = hm.translate_axial(c, d, Rs, Rt)
    for p in range(2):
        x = rng.normal(size=(6, 3)) * 0.25 * Rt[p]
        exact = Rs[p] * series(c[p], (x + [0, 0, d[p]]) / Rs[p], "out", Lt)
        approx = Rt[p] * series(t[p], x / Rt[p], "reg", Lt)
        assert_roundoff(approx, exact)


def test_force_ladders_match_rotated_z_formula():
    # two independent derivations of F and T from the same (a, A): ladder operators
    # (product) and the axial formulas in rotated frames (tests/oracles.py)
    a, A = random_real_coeffs(7, 3), random_real_coeffs(7, 3)
    F1, T1 = hm.forces_and_torques(a, A)
    F2, T2 = forces_and_torques_by_rotation(a, A)
    assert_roundoff(F1, F2)   # measured 9e-16
    assert_roundoff(T1, T2)   # measured 1.3e-15


def _project(f_values, pts, w, n, L):
    """Coefficients of degree n (m = -n..n, layout of the (L+1, 2L+1) arrays) of a function
    sampled at the quadrature points, by direct quadrature against conj(Y_nm)."""
    th, ph = np.arccos(np.clip(pts[:, 2], -1, 1)), np.arctan2(pts[:, 1], pts[:, 0])
    return np.array([np.sum(w * f_values * np.conj(sph_harm_y(n, m, th, ph))) for m in range(-n, n + 1)])


def test_dipole_in_gradient_force_and_torque():
    # point dipole m in a field with H = (0, H, 0) + G x: F = mu0 (m.grad)H, T = mu0 m x H
    m = np.array([0.3, -0.2, 0.7])
    H = np.array([0.1, 1.0, -0.4])
    G = np.array([[0.2, 0.1, 0.0], [0.1, -0.5, 0.3], [0.0, 0.3, 0.3]])  # symmetric traceless
    L = 3
    pts, w = sphere_quadrature(4)
    a = np.zeros((1, L + 1, 2 * L + 1), complex)
    A = np.zeros_like(a)
    # phi = m.r/(4 pi r^3) outside; phi_applied = -H.x - x.G.x/2 (regular, unit radius)
    a[0, 1, L - 1:L + 2] = _project(pts @ m / (4 * np.pi), pts, w, 1, L)
    A[0, 1, L - 1:L + 2] = _project(-(pts @ H), pts, w, 1, L)
    A[0, 2, L - 2:L + 3] = _project(-0.5 * np.einsum("qi,ij,qj->q", pts, G, pts), pts, w, 2, L)
    F, T = hm.forces_and_torques(a, A)
    np.testing.assert_allclose(F[0], G @ m, rtol=0, atol=1e-14)   # (m.grad)H = G m, symmetric G
    np.testing.assert_allclose(T[0], np.cross(m, H), rtol=0, atol=1e-14)


def test_l1_coefficients_are_the_degree_one_projection():
    # l1_from_vector(v) are the Y_1m coefficients of v . r_hat; vector_from_l1 inverts it
    v = rng.normal(size=(5, 3))
    pts, w = sphere_quadrature(3)
    for vk in v:
        np.testing.assert_allclose(hm.l1_from_vector(vk), _project(pts @ vk, pts, w, 1, 1),
                                   rtol=0, atol=1e-14 * np.abs(vk).max())
    np.testing.assert_allclose(hm.vector_from_l1(hm.l1_from_vector(v)), v, rtol=0, atol=1e-15)
