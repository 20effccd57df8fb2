"""Field programs evaluate as specified; gradients and magpylib sources give the field they
should; the net magnetic force on particles is zero in a uniform field and (m.grad)B for a
dilute set in a gradient."""
import numpy as np
import pytest

import magflex as mf
from magflex.errors import MagflexInputError
from magflex.fields.program import FieldProgram
from magflex.magnetics import solve
from magflex.units import MU0

from conftest import R, beta


def test_square_wave_edges_hold_and_period():
    p = FieldProgram("100 mT", (1, 0, 0), "square", period="1 s", duty=0.4, rise_time="0.1 s")
    Bx = lambda t: float(p.uniform(t)[0])
    # rise: half-cosine from 0 (t = 0) to 1 (t = 0.1), 0.5 half way
    assert Bx(0.0) == pytest.approx(0.0, abs=1e-15)
    assert Bx(0.05) == pytest.approx(0.05, rel=1e-12)
    assert Bx(0.025) == pytest.approx(0.1 * (1 - np.cos(np.pi / 4)) / 2, rel=1e-12)
    assert Bx(0.2) == pytest.approx(0.1, rel=1e-14)
    # the fall starts at duty * period and ends rise_time later; then off
    assert Bx(0.4) == pytest.approx(0.1, rel=1e-12)
    assert Bx(0.45) == pytest.approx(0.05, rel=1e-12)
    assert Bx(0.5) == pytest.approx(0.0, abs=1e-15) and Bx(0.9) == 0.0
    # periodic, vectorised, along the direction
    t = np.linspace(0, 1, 37)
    np.testing.assert_allclose(p.uniform(t + 3.0), p.uniform(t), atol=1e-15)
    assert p.uniform(t).shape == (37, 3) and np.all(p.uniform(t)[:, 1:] == 0)
    # sharp switch
    s = FieldProgram("50 mT", (0, 1, 0), "square", period="2 s", duty=0.25)
    assert s.uniform(0.0)[1] == pytest.approx(0.05) and s.uniform(0.49)[1] == pytest.approx(0.05)
    assert s.uniform(0.5)[1] == 0.0 and s.uniform(2.1)[1] == pytest.approx(0.05)


def test_sine_ramp_constant_rotating_table():
    sine = FieldProgram("20 mT", (0, 0, 1), "sine", period="0.5 s", phase=0.3)
    t = np.array([0.0, 0.1, 0.37])
    np.testing.assert_allclose(sine.uniform(t)[:, 2], 0.02 * np.sin(4 * np.pi * t + 0.3), rtol=1e-13)
    ramp = FieldProgram("100 mT", (1, 0, 0), "ramp", period="2 s")
    np.testing.assert_allclose(ramp.uniform([-1.0, 0.0, 0.5, 2.0, 5.0])[:, 0],
                               [0.0, 0.0, 0.025, 0.1, 0.1], atol=1e-15)
    const = FieldProgram("30 mT", (1, 1, 0))
    np.testing.assert_allclose(const.uniform(7.0), 0.03 * np.array([1, 1, 0]) / np.sqrt(2), rtol=1e-14)
    rot = FieldProgram("10 mT", (1, 0, 0), "rotating", period="1 s", axis=(0, 0, 1))
    tt = np.linspace(0, 1, 13)
    Bt = rot.uniform(tt)
    np.testing.assert_allclose(np.linalg.norm(Bt, axis=1), 0.01, rtol=1e-14)
    np.testing.assert_allclose(Bt[:, 2], 0.0, atol=1e-18)
    np.testing.assert_allclose(rot.uniform(0.25), [0, 0.01, 0], atol=1e-15)   # right-handed about z
    tab = FieldProgram(waveform="table", table=[["0 s", "0 mT", 0, 0], ["1 s", "100 mT", "-20 mT", 0],
                                                [3.0, 0.1, 0.0, 0.05]])
    np.testing.assert_allclose(tab.uniform(0.5), [0.05, -0.01, 0.0], rtol=1e-13)
    np.testing.assert_allclose(tab.uniform(2.0), [0.1, -0.01, 0.025], rtol=1e-13)
    np.testing.assert_allclose(tab.uniform(-1.0), [0, 0, 0], atol=0)
    np.testing.assert_allclose(tab.uniform(9.0), [0.1, 0.0, 0.05], rtol=1e-14)
    assert tab.amplitude == pytest.approx(np.hypot(0.1, 0.05))


def test_gradient_is_axial_switched_and_consistent_with_the_field():
    p = FieldProgram("50 mT", (1, 0, 0), gradient="2 T/m", gradient_on="1 s", rise_time="0.2 s",
                     origin=["1 mm", 0, 0])
    G = p.G
    np.testing.assert_allclose(G, np.diag([2.0, -1.0, -1.0]), atol=1e-15)
    assert p.gradient_factor(0.5) == 0.0 and p.gradient_factor(1.1) == pytest.approx(0.5)
    assert p.gradient_factor(1.2) == pytest.approx(1.0)
    f = p.at("2 s", scale=0.5)
    x = np.array([[3e-3, 1e-3, -2e-3], [0.0, 0.0, 0.0]])
    B = f.B(x)
    np.testing.assert_allclose(B[0], 0.5 * (np.array([0.05, 0, 0]) + G @ [2e-3, 1e-3, -2e-3]), rtol=1e-13)
    # curl- and divergence-free; the gradient is the derivative of the field
    g = f.grad_H(x)
    assert np.allclose(g, np.transpose(g, (0, 2, 1))) and np.allclose(np.trace(g, axis1=1, axis2=2), 0)
    h = 1e-6
    fd = np.stack([(f.H(x + h * e) - f.H(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(fd, g, rtol=1e-9)
    assert p.at(0.0).uniform is True and f.uniform is False
    with pytest.raises(MagflexInputError, match="traceless"):
        FieldProgram("1 mT", gradient=np.eye(3))


def test_magpylib_sources_give_magpylibs_field_and_move_along_their_path():
    magpy = pytest.importorskip("magpylib")
    from scipy.spatial.transform import Rotation

    from magflex.fields.sources import make_source

    spec = {"shape": "cylinder", "diameter": "4 mm", "height": "3 mm", "polarization": "1.2 T",
            "axis": [1, 0, 0], "position": ["10 mm", 0, 0],
            "path": {"t": ["0 s", "2 s"], "position": [["10 mm", 0, 0], ["6 mm", "2 mm", 0]]}}
    p = FieldProgram("0 mT", sources=[make_source(spec)])
    x = np.array([[0.0, 0.0, 0.0], [1e-3, 5e-4, 2e-4]])
    for t, pos in ((0.0, (0.01, 0, 0)), (1.0, (0.008, 0.001, 0)), (5.0, (0.006, 0.002, 0))):
        # magpylib's cylinder axis is its local z: turned onto x, polarized along it
        ref = magpy.magnet.Cylinder(dimension=(4e-3, 3e-3), polarization=(0, 0, 1.2), position=pos,
                                    orientation=Rotation.from_euler("y", 90, degrees=True))
        # (magpylib uses the SI-2019 mu0, ours 4 pi 1e-7: 1e-10 apart)
        np.testing.assert_allclose(p.at(t).B(x), ref.getB(x), rtol=1e-9)
    # its gradient: central differences of magpylib's field, symmetric and traceless
    g = p.at(0.0).grad_H(x) * MU0
    assert np.abs(g - np.transpose(g, (0, 2, 1))).max() < 1e-6 * np.abs(g).max()
    assert np.abs(np.trace(g, axis1=1, axis2=2)).max() < 1e-6 * np.abs(g).max()
    loop = make_source({"shape": "loop", "diameter": "2 mm", "current": "3 A", "position": [0, 0, "1 mm"]})
    ref = magpy.current.Circle(diameter=2e-3, current=3.0, position=(0, 0, 1e-3))
    np.testing.assert_allclose(FieldProgram(sources=[loop]).at(0).B(x), ref.getB(x), rtol=1e-9)
    with pytest.raises(MagflexInputError, match="magnet.polarization"):
        make_source({"shape": "sphere", "diameter": "1 mm"})
    with pytest.raises(MagflexInputError, match="magnet.shape"):
        make_source({"shape": "torus"})


@pytest.mark.parametrize("kwargs, match", [
    (dict(B="1 mT", waveform="triangle"), "waveform must be one of"),
    (dict(B="1 mT", waveform="square"), "period must be a positive time"),
    (dict(B="1 mT", waveform="sine", period="-1 s"), "period must be a positive time"),
    (dict(B="1 mT", waveform="square", period="1 s", duty=0.5, rise_time="0.6 s"), "rise_time must be"),
    (dict(B="1 mT", waveform="square", period="1 s", duty=1.5), "duty must be"),
    (dict(B="1 mT", waveform="rotating", period="1 s", direction=(1, 0, 0), axis=(1, 1, 0)), "perpendicular"),
    (dict(B="1 mT", waveform="table", table=[[0, 0, 0, 0]]), "B must not be given"),
    (dict(waveform="table", table=[[1, 0, 0, 0], [0, 0, 0, 0]]), "strictly increasing"),
    (dict(waveform="table", table=[[0, 0, 0]]), r"table\[0\] must be a row"),
    (dict(B="100 mm"), "B must have dimension|B must be"),
    (dict(B="1 mT", period="1 m", waveform="sine"), "period"),
    (dict(B="1 mT", gradient="1 T"), "gradient"),
])
def test_program_bad_input_names_the_input(kwargs, match):
    with pytest.raises(MagflexInputError, match=match):
        FieldProgram(**kwargs)


def test_net_force_vanishes_in_a_uniform_field():
    p = mf.Particles([[0, 0, 0], [2.3 * R, 0.4 * R, 0], [1.1 * R, 2.6 * R, 0.3 * R]], radius=R,
                     material={"mu_r": 1000.0})
    r = solve(p, FieldProgram("80 mT", (1, 0.5, 0)).at(0.0), rtol=1e-8)
    scale = np.abs(r.forces).max()
    assert np.abs(r.forces.sum(axis=0)).max() < 1e-7 * scale


def test_dilute_set_in_a_gradient_feels_m_dot_grad_B():
    # far apart (100 R): each sphere is an isolated dipole m = 4 pi R^3 beta H(x) in the
    # applied field; F = mu0 (m . grad) H.  The neighbours' field gradients are ~1e-5 of the
    # applied one here (at 30 R: 2e-3, measured).
    mu = 1000.0
    X = np.array([[0, 0, 0], [100 * R, 0, 0], [0, 100 * R, 30 * R]])
    p = mf.Particles(X, radius=R, material={"mu_r": mu})
    prog = FieldProgram("50 mT", (1, 0, 0), gradient="3 T/m", gradient_axis=(1, 1, 0), origin=(-2e-3, 0, 0))
    f = prog.at(0.0)
    r = solve(p, f, rtol=1e-9)
    H, G = f.H(X), f.grad_H(X)
    m = 4 * np.pi * R ** 3 * beta(mu) * H
    F = MU0 * np.einsum("nij,nj->ni", G, m)
    np.testing.assert_allclose(r.forces.sum(axis=0), F.sum(axis=0), rtol=1e-4)
    np.testing.assert_allclose(r.forces, F, rtol=1e-4, atol=1e-4 * np.abs(F).max())
    # and the multipole stiffness includes the applied gradient: d F / dx against
    # central differences of the forces
    rs = solve(p, f, rtol=1e-10, stiffness=True)
    h = 1e-3 * R
    for col in (0, 4, 8):
        k, c = divmod(col, 3)
        e = np.zeros_like(X, dtype=float)
        e[k, c] = h
        Fp = solve(p.moved(X + e), f, degree=rs.degree).forces
        Fm = solve(p.moved(X - e), f, degree=rs.degree).forces
        np.testing.assert_allclose(rs.stiffness[:, col], ((Fp - Fm) / (2 * h)).ravel(),
                                   rtol=1e-5, atol=1e-6 * np.abs(rs.stiffness).max())
