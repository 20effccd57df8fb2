"""NGSolve FEM magnetostatics against independent truths: the closed-form isolated sphere
(linear and saturating), the exact multipole solver (rtol 1e-8), conservation laws and
the co-energy identity.  Every FEM solve here takes < ~5 s on 2 cores."""
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

import magflex as mf
from magflex.design.materials import BHTable, FrohlichKennelly, MagneticMaterial
from magflex.errors import MagflexInputError
from magflex.units import MU0

from conftest import R, beta, pair

pytest.importorskip("ngsolve")

H100 = 0.1 / MU0
FK = FrohlichKennelly(chi0=1000.0, Ms=1.71e6)


def fem(p, f, **kw):
    return mf.solve_magnetics(p, f, method="fem", **kw)


def mp(p, f):
    return mf.solve_magnetics(p, f, method="multipole", rtol=1e-8)


def force_err(r, ref):
    return np.max(np.linalg.norm(r.forces - ref.forces, axis=1)) / np.max(np.linalg.norm(ref.forces, axis=1))


def single(material):
    return mf.Particles([[0, 0, 0]], radius=R, material=material)


def fk_sphere_exact(H0):
    """Saturating sphere in a uniform field: H inside is uniform, H_in + M(H_in)/3 = H0."""
    if H0 == 0:
        return 0.0
    Hin = brentq(lambda h: h + FK.M(h) / 3.0 - H0, 0.0, H0, xtol=1e-14 * H0)
    return 4.0 / 3.0 * np.pi * R ** 3 * float(FK.M(Hin))


# --------------------------------------------------------------------------------------
# linear
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("geometry,tol", [("auto", 1e-4), ("3d", 1e-3)])
def test_isolated_sphere_moment(geometry, tol):
    # truncation by the Dirichlet box shifts the moment by ~(R/half-size)^3: half-size 80R
    # axisymmetric (measured 3e-6), 20R in 3D (measured 2e-4 with the default R/4 mesh)
    r = fem(single({"mu_r": 1000}), mf.UniformField("100 mT"), geometry=geometry)
    m_exact = 4 * np.pi * R ** 3 * beta(1000) * H100
    assert r.converged and r.method == "fem"
    assert r.info["geometry"] == ("axisymmetric" if geometry == "auto" else "3d")
    assert np.isclose(r.moments[0, 0], m_exact, rtol=tol)
    # transverse moment from the mesh asymmetry only (measured 2e-6 in 3D)
    assert np.linalg.norm(r.moments[0, 1:]) < 2e-5 * m_exact
    # co-energy of one sphere: (mu0/2) m H0 (same box error as the moment)
    assert np.isclose(r.coenergy, 0.5 * MU0 * m_exact * H100, rtol=tol)
    # no net force: the 3D stress integral leaves ~1.5e-3 mu0 H^2 R^2 of mesh noise (the same
    # absolute level as the pair errors below; the pair force at gap 0.2R is ~9 mu0 H^2 R^2)
    assert np.linalg.norm(r.forces) < 5e-3 * MU0 * H100 ** 2 * R ** 2


def test_axial_pair_gap_02R_axisymmetric_within_half_percent():
    # the hard requirement: 0.5%.  Measured 5e-6 (box + mesh); we assert 1e-4
    p = pair(0.2, direction=(0, 0, 1))
    f = mf.UniformField("100 mT", direction=(0, 0, 1))
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "axisymmetric"  # chosen automatically
    assert r.converged
    err = force_err(r, ref)
    assert err < 1e-4, err
    assert r.forces[0, 2] > 0 and r.forces[1, 2] < 0  # attraction
    assert np.allclose(r.moments, ref.moments, rtol=1e-4)  # measured 3e-6
    assert np.isclose(r.coenergy, ref.coenergy, rtol=1e-4)  # measured 3e-6


def test_axial_pair_gap_02R_3d_within_half_percent():
    # the 3D model at default settings (order 3, R/4 on the spheres, gap/4 in the gap):
    # measured 1.5e-4; the requirement is 0.5%
    p = pair(0.2, direction=(0, 0, 1))
    f = mf.UniformField("100 mT", direction=(0, 0, 1))
    r, ref = fem(p, f, geometry="3d"), mp(p, f)
    assert r.info["geometry"] == "3d" and r.converged
    assert force_err(r, ref) < 5e-3
    # momentum balance: in a uniform field the forces sum to zero (measured 4e-5)
    assert r.info["force_balance"] < 5e-3


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 0)], ids=["parallel", "perpendicular"])
def test_3d_pair_gap_05R(direction):
    # brief: 1-2% at a moderate gap; measured 3e-4 both ways, we assert 1%
    p = pair(0.5)  # along x
    f = mf.UniformField("100 mT", direction=direction)
    r, ref = fem(p, f, geometry="3d"), mp(p, f)
    assert r.converged
    assert force_err(r, ref) < 1e-2
    assert np.sign(r.forces[0, 0]) == np.sign(ref.forces[0, 0])  # attract / repel
    Fmax = np.max(np.linalg.norm(ref.forces, axis=1))
    assert np.linalg.norm(r.forces.sum(axis=0)) < 5e-3 * Fmax  # sum of forces ~ 0
    # isotropic linear spheres carry no torque about their centres
    assert np.max(np.abs(r.sphere_torques)) < 5e-3 * Fmax * R
    assert np.allclose(r.moments, ref.moments, rtol=2e-3)


def test_3d_row_at_45_degrees_torque():
    # rigid pair at 45 deg to the field: assembly torque vs multipole (measured 3e-4),
    # forces within 1% of the largest force (measured 0.17%)
    c = 3 * R / np.sqrt(2)
    p = mf.Particles([[0, 0, 0], [c, c, 0]], radius=R, material={"mu_r": 1000})
    f = mf.UniformField("100 mT", direction=(1, 0, 0))
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "3d"
    assert force_err(r, ref) < 1e-2
    assert np.isclose(r.torque[2], ref.torque[2], rtol=1e-2)
    assert abs(r.torque[2]) > 100 * np.linalg.norm(r.torque[:2])


def test_gradient_field_single_sphere():
    # a uniform-gradient field is represented exactly by the quadratic boundary potential;
    # the net force is a small difference of large stresses: measured 0.43% at default
    # settings, so we assert 1%
    G = np.diag([1.0, -0.5, -0.5]) * 20.0  # T/m
    f = mf.GradientField("100 mT", direction=(1, 0, 0), gradient=G)
    p = single({"mu_r": 1000})
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "3d"
    assert np.isclose(r.forces[0, 0], ref.forces[0, 0], rtol=1e-2)
    assert np.isclose(r.moments[0, 0], ref.moments[0, 0], rtol=1e-3)


# --------------------------------------------------------------------------------------
# saturating materials
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("B,geometry", [(0.1, "auto"), (2.0, "auto"), (2.0, "3d")])
def test_saturating_isolated_sphere_exact(B, geometry):
    # exact: uniform interior field; box truncation ~(R/half-size)^3 (measured axisymmetric
    # 3e-6 at 0.1 T, 3D 2e-4 at 0.1 T / 1e-5 at 2 T where the moment is nearly saturated)
    H0 = B / MU0
    r = fem(single(FK), mf.UniformField(B), geometry=geometry)
    assert r.converged, r.message
    assert 1 <= r.iterations <= 10 and r.residual < 1e-8
    m_ex = fk_sphere_exact(H0)
    assert np.isclose(r.moments[0, 0], m_ex, rtol=1e-3)
    assert r.moments[0, 0] < 4 / 3 * np.pi * R ** 3 * FK.Ms
    # nonlinear co-energy at fixed applied field: W' = mu0 int_0^H0 m(h) dh
    W = MU0 * quad(fk_sphere_exact, 0.0, H0, limit=200)[0]
    assert np.isclose(r.coenergy, W, rtol=1e-3)


def test_saturating_pair_high_field_vs_effective_permeability():
    # 2 T along the line of centres, gap 0.2R: the multipole solver uses one secant
    # permeability per sphere (an approximation); FEM resolves the saturated poles.
    p = mf.Particles(pair(0.2, direction=(0, 0, 1)).positions, radius=R, material=FK)
    f = mf.UniformField("2 T", direction=(0, 0, 1))
    r, ref = fem(p, f), mp(p, f)
    assert r.converged, r.message
    assert r.iterations <= 10
    Msat = 4 / 3 * np.pi * R ** 3 * FK.Ms
    assert np.all(np.linalg.norm(r.moments, axis=1) < Msat)
    dF = r.forces[0, 2] / ref.forces[0, 2] - 1
    dm = r.moments[0, 2] / ref.moments[0, 2] - 1
    print(f"\nFEM vs multipole effective permeability at 2 T, gap 0.2R: force {dF:+.2%}, "
          f"moment {dm:+.3%}")
    # measured: FEM force 12.0% below the uniform-permeability estimate (the saturated poles
    # carry less of the attraction than a uniform secant permeability), moments within 0.04%;
    # the bound only guards against gross errors (the approximation is what is tested)
    assert abs(dF) < 0.3 and abs(dm) < 5e-3
    assert r.forces[0, 2] > 0  # still attractive


def test_saturating_pair_low_field_matches_linear():
    # at 10 mT the iron stays far below saturation: FK must agree with mu_r = 1 + chi0
    # on the same mesh (FK FEM vs multipole measured 4e-5; we assert 1e-3)
    p_fk = mf.Particles(pair(0.2, direction=(0, 0, 1)).positions, radius=R, material=FK)
    p_lin = pair(0.2, mu=1001.0, direction=(0, 0, 1))
    f = mf.UniformField("10 mT", direction=(0, 0, 1))
    r, rl = fem(p_fk, f), fem(p_lin, f)
    assert r.converged and rl.converged
    assert np.isclose(r.forces[0, 2], rl.forces[0, 2], rtol=1e-3)
    assert np.allclose(r.moments, rl.moments, rtol=1e-3)
    assert np.isclose(r.coenergy, rl.coenergy, rtol=1e-3)


def test_bh_table_matches_frohlich_kennelly():
    # a B-H table sampled from the FK law must give the FK answer up to the table's
    # interpolation error (reported; measured force difference 6e-6)
    Hs = np.geomspace(100.0, 5e7, 40)
    bh = BHTable(Hs, FK.B(Hs))
    z = pair(0.2, direction=(0, 0, 1)).positions
    f = mf.UniformField("2 T", direction=(0, 0, 1))
    rb = fem(mf.Particles(z, radius=R, material=bh), f)
    rf = fem(mf.Particles(z, radius=R, material=FK), f)
    assert rb.converged, rb.message
    assert rb.info["bh_sampling_error"] < 1e-3
    assert np.isclose(rb.forces[0, 2], rf.forces[0, 2], rtol=1e-3)
    assert np.allclose(rb.moments, rf.moments, rtol=1e-3)


def test_newton_non_convergence_is_reported_not_raised():
    p = mf.Particles(pair(0.2, direction=(0, 0, 1)).positions, radius=R, material=FK)
    r = fem(p, mf.UniformField("2 T", direction=(0, 0, 1)), max_newton=1)
    assert r.converged is False
    assert "not converge" in r.message and r.iterations == 1 and r.residual > 1e-8


# --------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------
def test_zero_field():
    r = fem(pair(0.5), mf.UniformField("0 T"))
    assert r.converged and np.all(r.forces == 0) and np.all(r.moments == 0)


@pytest.mark.parametrize("kw,match", [
    ({"geometry": "2d"}, "geometry"),
    ({"geometry": "axisymmetric", "_field": (0, 1, 0)}, "axisymmetric"),
    ({"force": "energy"}, "force"),
    ({"order": 0}, "order"),
    ({"order": 2.5}, "order"),
    ({"maxh": -1e-5}, "maxh"),
    ({"maxh": "20 s"}, "maxh"),
    ({"box": 1.0}, "box"),
    ({"rtol": 0.0}, "rtol"),
    ({"max_newton": 0}, "max_newton"),
    ({"shell": 0.9}, "shell"),
    ({"unknown_option": 1}, "not understood"),
])
def test_bad_input(kw, match):
    kw = dict(kw)
    direction = kw.pop("_field", (1, 0, 0))
    with pytest.raises(MagflexInputError, match=match):
        fem(pair(0.5), mf.UniformField("100 mT", direction=direction), **kw)


def test_unsupported_material():
    class Custom(MagneticMaterial):
        name = "custom"

        def M(self, H):
            return np.tanh(np.asarray(H) / 1e4) * 1e6

    p = mf.Particles([[0, 0, 0]], radius=R, material=Custom())
    with pytest.raises(MagflexInputError, match="not supported by method='fem'"):
        fem(p, mf.UniformField("100 mT"))
