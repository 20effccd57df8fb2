"""Applied fields: uniform, uniform-gradient and magpylib sources."""
import numpy as np
import pytest

import magflex as mf
from magflex.units import MU0

from conftest import R, beta


def test_uniform_field_from_B_and_H_agree():
    a = mf.UniformField("100 mT", [0, 0, 2])
    b = mf.UniformField(H=f"{0.1 / MU0} A/m", direction=[0, 0, 1])
    assert np.allclose(a.H([[0, 0, 0]]), b.H([[0, 0, 0]]), rtol=1e-12)
    assert np.allclose(a.H([[1, 2, 3]])[0], [0, 0, 0.1 / MU0])


def test_gradient_field_is_curl_and_div_free_and_linear():
    f = mf.GradientField.axial("50 mT", [1, 0, 0], gradient="3 T/m", axis=[0, 1, 1])
    G = f.grad_H(np.zeros((1, 3)))[0] * MU0
    assert np.allclose(G, G.T) and abs(np.trace(G)) < 1e-12
    x = np.array([[1e-3, -2e-3, 0.5e-3]])
    assert np.allclose(f.B(x)[0], 0.05 * np.array([1, 0, 0]) + G @ x[0], rtol=1e-12)


def test_magpylib_dipole_source_field_and_gradient():
    magpylib = pytest.importorskip("magpylib")
    m = np.array([0.0, 0.0, 1e-3])  # A m^2
    src = magpylib.misc.Dipole(moment=m, position=(0, 0, 0))
    f = mf.MagpylibField(src)
    x = np.array([[2e-3, 1e-3, 3e-3]])
    r = np.linalg.norm(x[0])
    rh = x[0] / r
    H_exact = (3 * rh * (rh @ m) - m) / (4 * np.pi * r ** 3)
    assert np.allclose(f.H(x)[0], H_exact, rtol=1e-10)
    # gradient by central differences (step 1 um): error O((h/r)^2) ~ 1e-7
    h = 1e-7
    G_fd = np.stack([(f.H(x + h * e) - f.H(x - h * e))[0] / (2 * h) for e in np.eye(3)], axis=1)
    G = f.grad_H(x)[0]
    assert np.allclose(G, G_fd, rtol=1e-5, atol=1e-6 * np.abs(G).max())
    assert abs(np.trace(G)) < 1e-6 * np.abs(G).max()  # div H = 0 outside the source


def test_sphere_force_in_magpylib_gradient_matches_mu0_m_grad_H():
    magpylib = pytest.importorskip("magpylib")
    # a coil 5 mm away: the particle sees a field and a gradient; F = mu0 (m.grad) H
    coil = magpylib.current.Circle(current=2000.0, diameter=4e-3, position=(0, 0, -5e-3))
    f = mf.MagpylibField(coil)
    p = mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000})
    r = mf.solve_magnetics(p, f)
    H = f.H(p.positions)[0]
    G = f.grad_H(p.positions)[0]
    m = 4 * np.pi * R ** 3 * beta(1000) * H
    # degree-2 local expansion is exact for the sphere's response to (H, grad H)
    assert np.allclose(r.forces[0], MU0 * G @ m, rtol=1e-6, atol=1e-9 * np.abs(MU0 * G @ m).max())
