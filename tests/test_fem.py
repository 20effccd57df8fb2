"""NGSolve FEM magnetostatics against independent truths: the closed-form isolated sphere
(linear and saturating), the exact multipole solver (rtol 1e-8), conservation laws and
the co-energy identity.  Every FEM solve here takes < ~5 s on 2 cores.  The FEM is
deterministic for a given mesh: the tolerances are ~2-3x the measured errors."""
import ngsolve  # noqa: F401  (a hard dependency of `make test`: fail, do not skip)
import numpy as np
import pytest
from scipy.integrate import quad

import magflex as mf
from magflex.design.materials import BHTable, FrohlichKennelly, MagneticMaterial
from magflex.errors import MagflexInputError
from magflex.units import MU0

from conftest import R, beta, pair
from oracles import saturating_sphere_moment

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
    return saturating_sphere_moment(FK.M, R, H0)


def assert_rel(actual, expected, rtol):
    """|actual - expected| <= rtol * max|expected| (no absolute floor: moments are ~6e-6 A m^2,
    torques ~1e-8 N m, co-energies ~1e-8 J in SI)."""
    expected = np.asarray(expected, float)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * np.abs(expected).max())


# --------------------------------------------------------------------------------------
# linear
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("geometry,tol,tol_F", [("auto", 1e-5, 1e-5), ("3d", 4e-4, 3e-3)])
def test_isolated_sphere_moment(geometry, tol, tol_F):
    # truncation by the Dirichlet box shifts the moment by ~(R/half-size)^3: half-size 80R
    # axisymmetric (measured 3.4e-6), 20R in 3D (measured 2.0e-4 with the default R/4 mesh)
    r = fem(single({"mu_r": 1000}), mf.UniformField("100 mT"), geometry=geometry)
    m_exact = 4 * np.pi * R ** 3 * beta(1000) * H100
    assert r.converged and r.method == "fem"
    assert r.info["geometry"] == ("axisymmetric" if geometry == "auto" else "3d")
    assert_rel(r.moments[0, 0], m_exact, tol)
    # transverse moment from the mesh asymmetry only (measured 1.9e-6 in 3D, 0 axisymmetric)
    assert np.linalg.norm(r.moments[0, 1:]) < 5e-6 * m_exact
    # co-energy of one sphere: (mu0/2) m H0 (same box error as the moment)
    assert_rel(r.coenergy, 0.5 * MU0 * m_exact * H100, tol)
    # no net force: the 3D stress integral leaves 1.5e-3 mu0 H^2 R^2 of mesh noise (the same
    # absolute level as the pair errors below; the pair force at gap 0.2R is ~9 mu0 H^2 R^2);
    # axisymmetric 3.9e-6
    assert np.linalg.norm(r.forces) < tol_F * MU0 * H100 ** 2 * R ** 2


def test_axial_pair_gap_02R_axisymmetric_within_half_percent():
    # the hard requirement: 0.5%; README: 1.3e-5 (box + mesh; measured 1.34e-5)
    p = pair(0.2, direction=(0, 0, 1))
    f = mf.UniformField("100 mT", direction=(0, 0, 1))
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "axisymmetric"  # chosen automatically
    assert r.converged
    err = force_err(r, ref)
    assert err < 2.5e-5, err
    assert r.forces[0, 2] > 0 and r.forces[1, 2] < 0  # attraction
    assert_rel(r.moments, ref.moments, 1e-5)  # measured 3.4e-6
    assert_rel(r.coenergy, ref.coenergy, 1e-5)  # measured 3.1e-6


def test_axial_pair_gap_02R_3d_within_half_percent():
    # the 3D model at default settings (order 3, R/4 on the spheres, gap/4 in the gap):
    # README 1.5e-4 (measured 1.45e-4); the requirement is 0.5%
    p = pair(0.2, direction=(0, 0, 1))
    f = mf.UniformField("100 mT", direction=(0, 0, 1))
    r, ref = fem(p, f, geometry="3d"), mp(p, f)
    assert r.info["geometry"] == "3d" and r.converged
    assert force_err(r, ref) < 3e-4
    assert_rel(r.moments, ref.moments, 2e-4)   # measured 7.2e-5
    assert_rel(r.coenergy, ref.coenergy, 2e-4)   # measured 7.2e-5
    # momentum balance: in a uniform field the forces sum to zero (measured 3.7e-5 of the
    # pair force)
    Fmax = np.max(np.linalg.norm(ref.forces, axis=1))
    assert np.linalg.norm(r.forces.sum(axis=0)) < 1e-4 * Fmax


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 0)], ids=["parallel", "perpendicular"])
def test_3d_pair_gap_05R(direction):
    # brief: 1-2% at a moderate gap; measured 3.4e-4 / 3.1e-4 (parallel / perpendicular)
    p = pair(0.5)  # along x
    f = mf.UniformField("100 mT", direction=direction)
    r, ref = fem(p, f, geometry="3d"), mp(p, f)
    assert r.converged
    assert force_err(r, ref) < 1e-3
    assert np.sign(r.forces[0, 0]) == np.sign(ref.forces[0, 0])  # attract / repel
    Fmax = np.max(np.linalg.norm(ref.forces, axis=1))
    # sum of forces ~ 0 (measured 1.2e-4 / 2.2e-4)
    assert np.linalg.norm(r.forces.sum(axis=0)) < 6e-4 * Fmax
    # isotropic linear spheres carry no torque about their centres (measured 4.9e-5 / 8.9e-5)
    assert np.max(np.abs(r.sphere_torques)) < 2.5e-4 * Fmax * R
    assert_rel(r.moments, ref.moments, 2e-4)    # measured 6.3e-5 / 5.7e-5
    assert_rel(r.coenergy, ref.coenergy, 2e-4)  # measured 6.2e-5 / 5.4e-5


def test_3d_row_at_45_degrees_torque():
    # rigid pair at 45 deg to the field: assembly torque vs multipole (measured 2.5e-4),
    # forces (measured 2.3e-3 of the largest force), moments (measured 8.3e-5)
    c = 3 * R / np.sqrt(2)
    p = mf.Particles([[0, 0, 0], [c, c, 0]], radius=R, material={"mu_r": 1000})
    f = mf.UniformField("100 mT", direction=(1, 0, 0))
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "3d"
    assert force_err(r, ref) < 6e-3
    assert_rel(r.torque[2], ref.torque[2], 7.5e-4)
    assert_rel(r.moments, ref.moments, 2.5e-4)
    # in-plane problem: the torque is along z (measured |T_xy| = 3.3e-5 |T_z|)
    assert np.linalg.norm(r.torque[:2]) < 1e-4 * abs(r.torque[2])


def test_gradient_field_single_sphere():
    # a uniform-gradient field is represented exactly by the quadratic boundary potential;
    # the net force is a small difference of large stresses: measured 0.43% at default
    # settings, so we assert 1%; moment measured 2.0e-4; transverse force 5.2e-4 of F_x
    G = np.diag([1.0, -0.5, -0.5]) * 20.0  # T/m
    f = mf.GradientField("100 mT", direction=(1, 0, 0), gradient=G)
    p = single({"mu_r": 1000})
    r, ref = fem(p, f), mp(p, f)
    assert r.info["geometry"] == "3d"
    assert_rel(r.forces[0, 0], ref.forces[0, 0], 1e-2)
    assert_rel(r.moments[0, 0], ref.moments[0, 0], 5e-4)
    assert np.abs(r.forces[0, 1:]).max() < 1.5e-3 * abs(ref.forces[0, 0])


# --------------------------------------------------------------------------------------
# saturating materials
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("B,geometry,tol_m,tol_W", [(0.1, "auto", 1e-5, 1e-5), (2.0, "auto", 1e-5, 1e-5),
                                                   (2.0, "3d", 3e-5, 1.2e-4)])
def test_saturating_isolated_sphere_exact(B, geometry, tol_m, tol_W):
    # exact: uniform interior field; box truncation ~(R/half-size)^3.  README: < 1e-5, which
    # holds axisymmetric (measured m / W' 3.4e-6 / 3.4e-6 at 0.1 T, 3.4e-7 / 1.0e-6 at
    # 2 T); the 3D model at 2 T measures 1.3e-5 / 5.3e-5
    H0 = B / MU0
    r = fem(single(FK), mf.UniformField(B), geometry=geometry)
    assert r.converged, r.message
    assert 1 <= r.iterations <= 10 and r.residual < 1e-8
    m_ex = fk_sphere_exact(H0)
    assert_rel(r.moments[0, 0], m_ex, tol_m)
    assert r.moments[0, 0] < 4 / 3 * np.pi * R ** 3 * FK.Ms
    # nonlinear co-energy at fixed applied field: W' = mu0 int_0^H0 m(h) dh
    W = MU0 * quad(fk_sphere_exact, 0.0, H0, limit=200, epsabs=0, epsrel=1e-12)[0]
    assert_rel(r.coenergy, W, tol_W)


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
    # README: the multipole effective-permeability force is 12% too high... measured: the
    # FEM force is 11.96% below it (the saturated poles carry less of the attraction than a
    # uniform secant permeability), i.e. the multipole is 13.6% too high; moments -0.034%
    assert dF == pytest.approx(-0.120, abs=0.003)
    assert ref.forces[0, 2] / r.forces[0, 2] - 1 == pytest.approx(0.136, abs=0.004)
    assert abs(dm) < 4e-4
    assert r.forces[0, 2] > 0  # still attractive


def test_saturating_pair_low_field_tends_to_linear():
    # far below saturation FK tends to mu_r = 1 + chi0: chi(H) = chi0 (1 - chi0 H/Ms + ...),
    # so on the same mesh (the discretisation error cancels) the FK/linear differences of
    # force, moment and co-energy are first order in B: negative, and doubling with B.
    # Measured at 5 / 10 mT: force -1.07e-4 / -2.17e-4 (ratio 2.024), moment -3.82e-5 /
    # -7.72e-5 (2.020), co-energy -2.55e-5 / -5.13e-5 (2.010)
    p_fk = mf.Particles(pair(0.2, direction=(0, 0, 1)).positions, radius=R, material=FK)
    p_lin = pair(0.2, mu=1001.0, direction=(0, 0, 1))
    dev = []
    for B in ("5 mT", "10 mT"):
        f = mf.UniformField(B, direction=(0, 0, 1))
        r, rl = fem(p_fk, f), fem(p_lin, f)
        assert r.converged and rl.converged
        dev.append([r.forces[0, 2] / rl.forces[0, 2] - 1, r.moments[0, 2] / rl.moments[0, 2] - 1,
                    r.coenergy / rl.coenergy - 1])
    dev = np.array(dev)
    assert np.all(dev < 0) and np.all(np.abs(dev) < 3e-4)
    np.testing.assert_allclose(dev[1] / dev[0], 2.0, rtol=0, atol=0.05)


def test_bh_table_sphere_exact_and_pair_matches_frohlich_kennelly():
    # a B-H table: the isolated sphere against the exact root with the table's own M(H)
    # (measured 3.1e-6 at 0.1 T, 2.9e-6 at 2 T: the box error of the FK sphere above) ...
    Hs = np.geomspace(100.0, 5e7, 40)
    bh = BHTable(Hs, FK.B(Hs))
    for B in (0.1, 2.0):
        r = fem(single(bh), mf.UniformField(B))
        assert r.converged, r.message
        assert_rel(r.moments[0, 0], saturating_sphere_moment(bh.M, R, B / MU0), 1e-5)
    # ... and a table sampled from FK gives the FK pair up to the table's interpolation
    # error (2e-4 of Ms; measured force difference 5.6e-6, moments 3.1e-6)
    z = pair(0.2, direction=(0, 0, 1)).positions
    f = mf.UniformField("2 T", direction=(0, 0, 1))
    rb = fem(mf.Particles(z, radius=R, material=bh), f)
    rf = fem(mf.Particles(z, radius=R, material=FK), f)
    assert rb.converged, rb.message
    assert_rel(rb.forces[0, 2], rf.forces[0, 2], 1.5e-5)
    assert_rel(rb.moments, rf.moments, 1e-5)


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
