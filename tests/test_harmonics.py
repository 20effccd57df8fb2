"""Kernels of the multipole solver against direct evaluation of spherical harmonics."""
import numpy as np
import pytest
from scipy.special import sph_harm_y
from scipy.spatial.transform import Rotation

from magflex.magnetics import harmonics as hm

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


def test_rotation_matches_rotated_function():
    L = 8
    c = random_real_coeffs(L)
    al, be, ga = 0.4, 1.3, -2.1
    Rm = Rotation.from_euler("ZYZ", [al, be, ga]).as_matrix()
    x = rng.normal(size=(10, 3))
    lhs = series(c[0], x @ np.linalg.inv(Rm).T, "reg", L)  # f(R^-1 x)
    rhs = series(hm.rotate(c, al, be, ga)[0], x, "reg", L)
    # both sides are exact finite sums: agreement to round-off
    assert np.allclose(lhs, rhs, rtol=0, atol=1e-12 * np.abs(lhs).max())


def test_rotation_is_unitary_at_high_degree():
    # D is unitary degree by degree and D(R)^-1 = Rz(-gamma) Ry(-beta) Rz(-alpha):
    # a loss of accuracy of the J_y eigenvectors at high n would show here
    L = 150
    c = np.zeros((1, L + 1, 2 * L + 1), complex)
    c[0, L, :] = rng.normal(size=2 * L + 1)
    r = hm.rotate(c, 0.3, 2.0, 1.0)
    assert np.isclose(np.linalg.norm(r), np.linalg.norm(c), rtol=1e-12)
    inv = hm.rotate(hm.rotate(hm.rotate(r, -0.3, 0, 0), 0, -2.0, 0), -1.0, 0, 0)
    assert np.allclose(inv, c, atol=1e-11)


@pytest.mark.parametrize("flip", [False, True])
def test_axial_translation_reexpands_outgoing_field(flip):
    Ls, Lt, d = 6, 70, 2.5  # target expansion to degree 70: (0.3/2.5 relative)^70 negligible
    c = np.zeros((1, Lt + 1, 2 * Lt + 1), complex)
    c[0, :Ls + 1, Lt - Ls:Lt + Ls + 1] = random_real_coeffs(Ls)[0]
    t = hm.translate_axial(c, np.array([d]), np.array([1.0]), np.array([1.0]),
                           flip=np.array([flip]))
    x = rng.normal(size=(6, 3)) * 0.3
    centre = np.array([0, 0, -d if flip else d])
    exact = series(c[0], x + centre, "out", Lt)
    approx = series(t[0], x, "reg", Lt)
    assert np.allclose(approx, exact, rtol=0, atol=1e-12 * np.abs(exact).max())


def test_force_ladders_match_rotated_z_formula():
    # two independent derivations of F and T from the same (a, A)
    a, A = random_real_coeffs(7, 3), random_real_coeffs(7, 3)
    F1, T1 = hm.forces_and_torques(a, A)
    F2, T2 = hm.forces_and_torques_by_rotation(a, A)
    assert np.allclose(F1, F2, atol=1e-11 * np.abs(F1).max())
    assert np.allclose(T1, T2, atol=1e-11 * np.abs(T1).max())


def test_dipole_in_gradient_force_and_torque():
    # point dipole m in a field with H = (0, H, 0) + G x: F = mu0 (m.grad)H, T = mu0 m x H
    m = np.array([0.3, -0.2, 0.7])
    H = np.array([0.1, 1.0, -0.4])
    G = np.array([[0.2, 0.1, 0.0], [0.1, -0.5, 0.3], [0.0, 0.3, 0.3]])  # symmetric traceless
    L = 3
    a = np.zeros((1, L + 1, 2 * L + 1), complex)
    A = np.zeros_like(a)
    a[0, 1, L - 1:L + 2] = hm.l1_from_vector(m / (4 * np.pi))  # phi = m.r/(4 pi r^3)
    A[0, 1, L - 1:L + 2] = hm.l1_from_vector(-H)
    pts, _, _, _ = hm.sphere_quadrature(2)
    A[0, 2, L - 2:L + 3] = hm.project(-0.5 * np.einsum("qi,ij,qj->q", pts, G, pts), 2)[2]
    F, T = hm.forces_and_torques(a, A)
    assert np.allclose(F[0], G @ m, atol=1e-13)          # (m.grad)H = G m for symmetric G
    assert np.allclose(T[0], np.cross(m, H), atol=1e-13)


def test_l1_roundtrip():
    v = rng.normal(size=(5, 3))
    assert np.allclose(hm.vector_from_l1(hm.l1_from_vector(v)), v, atol=1e-15)
