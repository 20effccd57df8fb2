"""Applied fields: uniform, uniform-gradient and magpylib sources."""
import magpylib  # (installed by `make test` with the [all] extras: fail, do not skip)
import numpy as np

import magflex as mf
from magflex.units import MU0

from conftest import R, beta
from oracles import dipole_field_gradient


def test_uniform_field_from_B_and_H_agree():
    a = mf.UniformField("100 mT", [0, 0, 2])
    b = mf.UniformField(H=f"{0.1 / MU0} A/m", direction=[0, 0, 1])
    H0 = 0.1 / MU0
    np.testing.assert_allclose(a.H([[0, 0, 0]]), b.H([[0, 0, 0]]), rtol=0, atol=1e-15 * H0)
    np.testing.assert_allclose(a.H([[1, 2, 3]])[0], [0, 0, H0], rtol=0, atol=1e-15 * H0)  # uniform
    np.testing.assert_allclose(a.B([[1, 2, 3]])[0], [0, 0, 0.1], rtol=0, atol=1e-16)
    np.testing.assert_array_equal(a.grad_H(np.zeros((2, 3))), 0)


def test_gradient_field_is_curl_and_div_free_and_linear():
    f = mf.GradientField.axial("50 mT", [1, 0, 0], gradient="3 T/m", axis=[0, 1, 1])
    G = f.grad_H(np.zeros((1, 3)))[0] * MU0
    # symmetric (curl-free) and traceless (div-free), to round-off (measured 0 and 1.6e-15)
    np.testing.assert_allclose(G, G.T, rtol=0, atol=1e-15 * np.abs(G).max())
    assert abs(np.trace(G)) < 1e-14 * np.abs(G).max()
    # "axial": dB_a/da = 3 T/m along the axis a (measured 2e-15)
    a = np.array([0, 1, 1]) / np.sqrt(2)
    assert abs(a @ G @ a - 3.0) < 1e-14
    x = np.array([[1e-3, -2e-3, 0.5e-3]])
    np.testing.assert_allclose(f.B(x)[0], 0.05 * np.array([1, 0, 0]) + G @ x[0], rtol=0, atol=1e-16)


def test_magpylib_dipole_source_field_and_gradient():
    m = np.array([0.0, 0.0, 1e-3])  # A m^2
    src = magpylib.misc.Dipole(moment=m, position=(0, 0, 0))
    f = mf.MagpylibField(src)
    x = np.array([[2e-3, 1e-3, 3e-3]])
    r = np.linalg.norm(x[0])
    rh = x[0] / r
    H_exact = (3 * rh * (rh @ m) - m) / (4 * np.pi * r ** 3)
    np.testing.assert_allclose(f.H(x)[0], H_exact, rtol=0, atol=1e-15 * np.abs(H_exact).max())  # 1.2e-16
    # the gradient against the analytic dipole-field gradient (tests/oracles.py): magflex
    # differentiates magpylib's field numerically (measured 1.6e-7 of the largest entry)
    G = f.grad_H(x)[0]
    G_exact = dipole_field_gradient(x[0], m)
    np.testing.assert_allclose(G, G_exact, rtol=0, atol=5e-7 * np.abs(G_exact).max())
    assert abs(np.trace(G)) < 1e-6 * np.abs(G).max()  # div H = 0 outside the source (3e-7)


def test_sphere_force_in_a_current_loop_field_matches_closed_form():
    # a loop of radius a, current I, 5 mm below the particle: on the axis
    # B_z = mu0 I a^2 / (2 (a^2 + z^2)^(3/2)) and dB_z/dz = -3 mu0 I a^2 z / (2 (a^2 + z^2)^(5/2));
    # the isolated sphere's moment m = alpha B/mu0 and F = mu0 (m.grad) H = m dB_z/dz along z
    I, a, z = 2000.0, 2e-3, 5e-3
    coil = magpylib.current.Circle(current=I, diameter=2 * a, position=(0, 0, -z))
    f = mf.MagpylibField(coil)
    p = mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000})
    r = mf.solve_magnetics(p, f)
    Bz = MU0 * I * a ** 2 / (2 * (a ** 2 + z ** 2) ** 1.5)
    dBz = -3 * MU0 * I * a ** 2 * z / (2 * (a ** 2 + z ** 2) ** 2.5)
    np.testing.assert_allclose(f.B(p.positions)[0], [0, 0, Bz], rtol=0, atol=1e-14 * Bz)   # 2e-16
    m = 4 * np.pi * R ** 3 * beta(1000) * Bz / MU0
    np.testing.assert_allclose(r.moments[0], [0, 0, m], rtol=0, atol=1e-14 * m)
    # degree-2 local expansion is exact for the sphere's response to (H, grad H); what is left
    # is the numerical gradient of the field (measured 8.7e-8 in dB_z/dz, 5.1e-8 in F)
    np.testing.assert_allclose(r.forces[0], [0, 0, m * dBz], rtol=0, atol=3e-7 * abs(m * dBz))
