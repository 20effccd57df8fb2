"""Planar rod model: exact elastica, convergence, consistency of its derivatives."""
import numpy as np
import pytest

import magflex as mf
from magflex.mechanics.rod import RodModel

from conftest import R


def one_particle(x=0.0):
    return mf.Particles([[x, 0, 0]], radius=R)


@pytest.mark.parametrize("angle_deg", [10.0, 60.0, 150.0])
def test_cantilever_end_moment_is_a_circle(angle_deg):
    # exact elastica under an end moment: constant curvature M/EI, tip angle M L/EI
    # (linear axial law: the exact elastica is that of a linear extensible rod; with the
    # paper's Mooney-Rivlin law, a one-step Newton from the straight rod can also land an
    # edge on the law's collapsed zero-stress state at lambda = 0.653)
    m = RodModel(one_particle(), "3 mm", "0.5 mm", "0.2 mm", bc="clamped", n_elements=80,
                 rigid_particles=False, axial_law="linear")
    k = np.radians(angle_deg) / m.L
    q = None
    for frac in np.linspace(0, 1, 6)[1:]:   # load steps: Newton from a straight rod fails past ~120 deg
        q, _ = m.solve(m.end_moment_load(frac * k * m.EI0), q=q)
    tip = m.nodes(q)[-1] + [m.L / 2, 0]
    exact = np.array([np.sin(k * m.L), 1 - np.cos(k * m.L)]) / k
    # the end angle is the sum of the turning angles, M L/EI exactly (measured 2e-15)
    np.testing.assert_allclose(m.end_angle(q), angle_deg, rtol=1e-12, atol=0)
    # the tip: the discrete rod is a polygon inscribed in the circle, off by O((k h)^2) over
    # the length, ~ theta^2/(24 n^2) L = 6.5e-6 theta^2 L at n = 80 (theta in rad; measured
    # 6.5e-6, 6.2e-6, 4.8e-6 theta^2 L at 10, 60, 150 deg: 2e-7, 6.8e-6, 3.3e-5 L)
    theta = np.radians(angle_deg)
    assert np.linalg.norm(tip - exact) < 1.5e-5 * theta ** 2 * m.L


def test_elastica_converges_at_second_order():
    errs = []
    for n in (20, 40, 80):
        m = RodModel(one_particle(), "3 mm", "0.5 mm", "0.2 mm", bc="clamped", n_elements=n,
                     rigid_particles=False, axial_law="linear")
        k = np.radians(60) / m.L
        q, _ = m.solve(m.end_moment_load(k * m.EI0))
        errs.append(np.linalg.norm(m.nodes(q)[-1] + [m.L / 2, 0] - np.array([np.sin(k * m.L), 1 - np.cos(k * m.L)]) / k))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # second order (a first-order clamp would give ~1; measured 2.00009, 2.00002)
    np.testing.assert_allclose(rates, 2.0, rtol=0, atol=0.01)


@pytest.mark.parametrize("bc, coupled", [("clamped", False), ("free", False), ("clamped-both", False),
                                         ("sliding", False), ("clamped", True), ("free", True)])
def test_internal_force_is_energy_gradient_and_tangent_symmetric(bc, coupled):
    # coupled: calibrated (Mooney-Rivlin) particle sections with a shifted neutral axis,
    # whose stretch-bending coupling widens the tangent's band (the coloured differences)
    p = mf.Particles([[-0.5e-3, 0, 0], [0.0, 0.1e-3, 0]], radius=R)
    m = RodModel(p, "3 mm", "0.7 mm", "0.2 mm", bc=bc, n_elements=30, local_compliance="stokes",
                 rigid_particles=(2.0, 1.3) if coupled else True)
    if coupled:
        m._set_neutral_axis(0.4)
        assert m._yc is not None and np.count_nonzero(m._yc) > 0
    q = np.random.default_rng(0).normal(size=m.n) * 2e-6   # (fibre strains ~7%: inside the law)
    f, K = m.internal(q)
    h = 1e-9
    g = np.array([(m.energy(q + h * e) - m.energy(q - h * e)) / (2 * h) for e in np.eye(m.n)])
    # O(h^2) FD of the energy plus round-off (measured 1.1e-10 rigid, 4.1e-9 coupled)
    np.testing.assert_allclose(f, g, rtol=0, atol=1e-8 * np.abs(g).max())
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-14 * np.abs(K).max())   # (measured 0)
    # the coloured tangent is the full Jacobian of f (a band too narrow drops entries;
    # measured 9.7e-10 rigid, 2.7e-9 coupled)
    v = np.random.default_rng(1).normal(size=m.n) * 1e-9   # (rigid edges: O(v^2) terms are 1e3x)
    Kv = (m.internal(q + v, tangent=False)[0] - m.internal(q - v, tangent=False)[0]) / 2
    np.testing.assert_allclose(K @ v, Kv, rtol=0, atol=8e-9 * np.abs(Kv).max())


def test_particle_jacobian_matches_finite_differences():
    p = mf.Particles([[-0.5e-3, 0.15e-3, 0], [0.5e-3, -0.1e-3, 0]], radius=R)
    m = RodModel(p, "3 mm", "0.8 mm", "0.2 mm", bc="clamped", n_elements=30, local_compliance="stokes")
    q = np.random.default_rng(1).normal(size=m.n) * 2e-5
    J = m.particle_jacobian(q)
    h = 1e-10
    Jfd = np.stack([(m.particle_positions(q + h * e) - m.particle_positions(q - h * e)).ravel() / (2 * h)
                    for e in np.eye(m.n)], axis=1)
    # round-off of positions (~1e-3 m) over h = 1e-10: ~1e-9 (measured 4.3e-10)
    np.testing.assert_allclose(J, Jfd, rtol=0, atol=1.5e-9)


def test_particle_outside_strip_is_rejected():
    with pytest.raises(ValueError, match="not inside the strip"):
        RodModel(mf.Particles([[0.0, 0.3e-3, 0]], radius=R), "3 mm", "0.5 mm", "0.2 mm")
    with pytest.raises(ValueError, match="bc must be one of"):
        RodModel(one_particle(), "3 mm", "0.5 mm", "0.2 mm", bc="glued")


@pytest.mark.parametrize("material,stretch,key", [
    # paper's silicone: unstable in compression below l = 0.787, stable in any tension
    ("silicone", 0.75, "min_stretch"),
    # C10 < 0 < C01: P = 2(l - l^-2)(C10 + C01/l) peaks, dP/dl = 0 at l = 1.203 (tension limit)
    ({"C10": "-0.02 MPa", "C01": "0.03 MPa"}, 1.45, "max_stretch"),
])
def test_rod_reports_leaving_the_stable_stretch_range(material, stretch, key):
    from magflex.mechanics.fit import stable_range
    from magflex.design.materials import matrix_material

    p = mf.Particles.row(2, "1.0 R", radius="180 um", material="iron")
    # (Stokes local compliance: the FEM calibration rejects C10 < 0, the tension case here)
    rod = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", material=material, bc="clamped", local_compliance="stokes")
    lo, hi = stable_range(matrix_material(material).C10, matrix_material(material).C01)
    limit = lo if key == "min_stretch" else hi
    # a uniform axial stretch of the whole rod (about the clamped end)
    pad = np.zeros(rod.n - rod.nr)   # the particles' local offsets stay zero
    q = np.concatenate([((stretch - 1.0) * (rod.nodes0 + rod.L / 2) * [1, 0]).ravel()[rod.free], pad])
    ev = rod.check(q)
    assert [e for e in ev if key in e], ev
    e = [e for e in ev if key in e][0]
    assert e["limit"] == pytest.approx(limit)
    assert (e[key] < limit) if key == "min_stretch" else (e[key] > limit)
    # half way between 1 and the limit: inside the range, no event
    q_ok = np.concatenate([(0.5 * (limit - 1.0) * (rod.nodes0 + rod.L / 2) * [1, 0]).ravel()[rod.free], pad])
    assert rod.check(q_ok) == []


def test_stokes_local_compliance_is_in_series_with_the_rod():
    # two spheres pulled together by +-F: the local offsets add exactly M F to the gap
    # change of the bare rod (linear regime), M the in-plane Rotne-Prager-Yamakawa mobility:
    # relative compliance 2 [1/(6 pi G R) - (1 - 2R^2/(3d^2)) / (4 pi G d)] along the line
    Rr = 180e-6
    p = mf.Particles.row(2, "1.0 R", radius=Rr, material="iron")
    F = np.array([[1e-6, 0, 0], [-1e-6, 0, 0]])   # small: geometric nonlinearity ~1e-6
    gaps, obs = {}, {}
    for lc in ("stokes", "none"):
        rod = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="free", local_compliance=lc)
        q, _ = rod.solve(lambda q: rod.generalized_load(q, F, np.zeros((2, 3))))
        X = rod.particle_positions(q)
        gaps[lc] = X[1, 0] - X[0, 0] - 3 * Rr
        obs[lc] = rod.observables(q)
    G = rod.mat.G
    d = 3 * Rr
    extra = 2 * 1e-6 * (1 / (6 * np.pi * G * Rr) - (1 - 2 * Rr ** 2 / (3 * d ** 2)) / (4 * np.pi * G * d))
    # (measured 8.8e-13: the Newton solves are converged, the geometric nonlinearity of the
    # 1 uN load does not show)
    assert gaps["stokes"] - gaps["none"] == pytest.approx(-extra, rel=3e-12)
    # with free ends the length change is that of the end particles' distance (as in the
    # FEM models), which includes the local offsets; the rod's own end-to-end change
    # (strip_length_change) does not
    for lc in ("stokes", "none"):
        assert obs[lc]["length_change"] == pytest.approx(gaps[lc], rel=1e-12)
    # the bare rod's strip is the gap; with the offsets the strip carries a third of it
    # (measured 0.347)
    assert obs["none"]["strip_length_change"] == pytest.approx(gaps["none"], rel=1e-12)
    assert abs(obs["stokes"]["strip_length_change"]) < 0.5 * abs(obs["stokes"]["length_change"])
    with pytest.raises(ValueError, match="local_compliance"):
        RodModel(p, "3 mm", "0.6 mm", "0.5 mm", local_compliance="lubrication")


def _self_equilibrated_displacement(X0, X1):
    """In-plane displacements of the particle centres with their rigid motion removed."""
    from magflex.mechanics.rod.local import rigid_basis as _rigid_basis

    u = (X1 - X0)[:, :2].ravel()
    Q = _rigid_basis(X0[:, :2])
    return u - Q @ (Q.T @ u)


def test_fem_calibrated_rod_matches_the_3d_fem_at_small_loads():
    # three spheres (one off the axis) loaded by a self-equilibrated in-plane force pattern
    # with x and y components: the rod with the FEM-calibrated local compliance must give the
    # 3D FEM's particle displacements (rigid motion removed), both solved by their own
    # nonlinear Newton; small load: geometric/material nonlinearity ~1e-4 relative.  The
    # analytic Stokes model must be measurably off (> 10%) in this confined strip, so the
    # comparison can fail.
    from magflex.mechanics.fem import FEMMechanics, Strip
    from magflex.validation.mechanics import equilibrium

    p = mf.Particles([[-0.6e-3, 0, 0], [0.0, 0.05e-3, 0], [0.6e-3, -0.03e-3, 0]], radius=R)
    F = np.array([[2e-6, 0.5e-6, 0], [-1e-6, -1.5e-6, 0], [-1e-6, 1e-6, 0]])
    F[:, 1] -= F[:, 1].mean()
    # remove the net moment about the origin with a y-force couple on the outer particles
    Mz = float(np.sum(p.positions[:, 0] * F[:, 1] - p.positions[:, 1] * F[:, 0]))
    F[0, 1] += Mz / (2 * 0.6e-3)
    F[2, 1] -= Mz / (2 * 0.6e-3)
    assert abs(np.sum(p.positions[:, 0] * F[:, 1] - p.positions[:, 1] * F[:, 0])) < 1e-18
    fem = FEMMechanics(Strip("3 mm", "0.6 mm", "0.5 mm"), p, dim=3, bc="free")
    u3 = _self_equilibrated_displacement(p.positions, fem.particle_positions(equilibrium(fem, F=F)))
    out, rods = {}, {}
    for lc in ("fem", "stokes"):
        rod = rods[lc] = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="free", local_compliance=lc)
        q, _ = rod.solve(lambda q: rod.generalized_load(q, F, np.zeros((3, 3))))
        out[lc] = _self_equilibrated_displacement(p.positions, rod.particle_positions(q))
    err = lambda u: np.linalg.norm(u - u3) / np.linalg.norm(u3)   # noqa: E731
    # same 3D mesh: exact up to nonlinearity (measured 2.2e-4)
    assert err(out["fem"]) < 6e-4, err(out["fem"])
    assert err(out["stokes"]) > 0.1, err(out["stokes"])   # (measured 0.54)
    # the FEM rod was calibrated on the 2N - 3 = 3 self-equilibrated patterns, none clipped;
    # the Stokes rod has no calibration
    cal = rods["fem"].calibration
    assert cal["clipped"] == 0 and len(cal["eigenvalues_m_per_N"]) == 3
    assert rods["stokes"].calibration == {}


def test_fem_local_compliance_needs_a_meshable_design():
    # spheres of 0.36 mm in a 0.2 mm thick strip: no 3D mesh; the error names the way out
    p = mf.Particles.row(2, "1.0 R", radius=R, material="iron")
    with pytest.raises(ValueError, match="local_compliance='stokes'"):
        RodModel(p, "3 mm", "0.6 mm", "0.2 mm")


@pytest.mark.parametrize("law", ["mooney-rivlin", "linear"])
def test_axial_law_under_an_end_force(law):
    # a clamped strip pulled by an axial end force F: uniform stretch with
    # F = A c P(lambda), c = E / 3G, P the incompressible Mooney-Rivlin uniaxial nominal
    # stress (or F = E A (lambda - 1)); the end moves by (lambda - 1) L.  The paper's law is
    # 13% stiffer than linear at lambda = 1.3 (linear: lambda = 1.338), so the two cases
    # cannot both pass by accident.
    from scipy.optimize import brentq

    m = RodModel(one_particle(-1.2e-3), "3 mm", "0.5 mm", "0.4 mm", bc="clamped", n_elements=40,
                 rigid_particles=False, local_compliance="none", axial_law=law)
    A = m.w * m.t
    c = m.E / (3 * m.mat.G)
    P = (lambda l: c * m.mat.uniaxial_nominal_stress(l)) if law == "mooney-rivlin" else (lambda l: m.E * (l - 1))
    Fend = A * c * m.mat.uniaxial_nominal_stress(1.3)      # the same force for both laws

    def load(q):
        full = np.zeros_like(m.nodes(q))
        full[-1, 0] = Fend
        return full.ravel()[m.free]

    q = None
    for frac in (0.25, 0.5, 0.75, 1.0):
        q, _ = m.solve(lambda q, f=frac: f * load(q), q=q)
    lam = brentq(lambda l: A * P(l) - Fend, 1.0, 2.0, xtol=1e-15)
    # uniform stretch: exact up to the Newton tolerance (measured 4.4e-16)
    assert m.nodes(q)[-1, 0] - m.L / 2 == pytest.approx((lam - 1) * m.L, rel=1e-12)
    if law == "linear":
        assert lam > 1.3 + 0.02       # the linear law is softer in tension: stretches more


def test_fem_calibrated_bending_stiffness_over_particles():
    # the FEM calibration fits EI over the particles to the 3D end rotation under a torque on
    # the farthest particle; checked here with a different load: a transverse force on that
    # particle (a linearly varying moment, reacted at the clamp) against the 3D FEM.  README:
    # the rigid-particle rod's end rotation is 34% too small, the unstiffened one's 12% too
    # large, the calibrated one within 3% (measured -34.0%, +11.9%, +3.13%: the section
    # model has one factor for the whole particle length; +2.59% before the particle frames
    # moved to the chord of their section, so 3.5% here and the README's 3% is out of date);
    # EA x1.9-2.5, EI x1.24-1.48 (measured here 2.10, 1.236).
    from magflex.mechanics.fem import FEMMechanics, Strip
    from magflex.validation.mechanics import equilibrium

    p = mf.Particles.row(4, "1.0 R", radius=R, material="iron", center=[0.1e-3, 0, 0])
    F = np.zeros((4, 3))
    F[3, 1] = 2e-6
    fem = FEMMechanics(Strip("3 mm", "0.6 mm", "0.5 mm"), p, dim=3, bc="clamped")
    th3 = fem.observables(equilibrium(fem, F=F))["bending_angle"]
    err, rods = {}, {}
    for label, kw in (("fem", {}), ("rigid", {"local_compliance": "stokes"}),
                      ("unstiffened", {"local_compliance": "stokes", "rigid_particles": False})):
        rod = rods[label] = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="clamped", **kw)
        q, _ = rod.solve(lambda q: rod.generalized_load(q, F, np.zeros((4, 3))))
        err[label] = rod.end_angle(q) / th3 - 1
    assert abs(err["fem"]) < 0.035, err
    assert err["rigid"] == pytest.approx(-0.34, abs=0.005), err
    assert err["unstiffened"] == pytest.approx(0.12, abs=0.005), err
    cal = rods["fem"].calibration
    assert cal["EI_factor"] == pytest.approx(1.236, abs=0.01), cal
    assert cal["EA_factor"] == pytest.approx(2.10, abs=0.02), cal
    # the fitted factor is the one the rod uses over the particles (rigid: 1e3; none: 1)
    assert rods["fem"].EI_edge.max() / rods["fem"].EI0 == pytest.approx(cal["EI_factor"], rel=1e-12)
    assert rods["rigid"].EI_edge.max() / rods["rigid"].EI0 == pytest.approx(1e3, rel=1e-12)
    assert rods["unstiffened"].EI_edge.max() / rods["unstiffened"].EI0 == pytest.approx(1.0, rel=1e-12)


def test_eccentric_row_stretch_bending_coupling():
    # a row along one side of the strip (the compressive-bending example): the calibration
    # fits EI (end rotation under a torque), EA and the neutral-axis shift (end axial motion
    # under an axial force and under the torque) on the far particle.  The end rotation under
    # the axial force is not fitted: it checks the coupling model against the 3D FEM (the
    # force acts 0.2 mm off the axis).  README: within 1% (measured +0.65%), without the
    # shift +35% (measured +24.6% in this configuration); EA x1.9 (measured 1.891), EI x1.48
    # (measured 1.456), shift 0.43 (0.426).  The 3D reference is an independent linear 3D
    # solve here (not the calibration's own record of it).
    from magflex.mechanics.fem import FEMMechanics, Strip

    p = mf.Particles.row(4, "1.0 R", radius=R, material="iron", center=[0.1e-3, 0.2e-3, 0])
    rod = RodModel(p, "3 mm", "0.8 mm", "0.5 mm", bc="clamped")
    c = rod.calibration
    assert c["neutral_axis_shift"] == pytest.approx(0.43, abs=0.005) and c["clipped"] == 0
    assert c["EA_factor"] == pytest.approx(1.89, abs=0.02)
    assert c["EI_factor"] == pytest.approx(1.456, abs=0.01)
    F = np.zeros((4, 3))
    F[int(np.argmax(p.positions[:, 0])), 0] = 1e-6
    fem = FEMMechanics(Strip("3 mm", "0.8 mm", "0.5 mm"), p, dim=3, bc="clamped")
    _, K3 = fem.internal(fem.q0)
    dq = np.linalg.solve(K3, fem.generalized_load(fem.q0, F, np.zeros((4, 3))))
    # rad/N, central difference (linear: 1 uN moves ~0.06 um; the calibration's own probe
    # moves 1e-3 R = 0.18 um)
    th3 = np.radians(fem.observables(dq)["bending_angle"] - fem.observables(-dq)["bending_angle"]) / 2e-6
    # the calibration saw the same 3D response (measured ...; a one-sided difference was off
    # by 4.8e-5 here and by 3.5e-4 on another machine, from Newton's stopping at a 1e-5 R probe)
    assert c["end_response_3d"]["Fx"][0] == pytest.approx(th3, rel=2e-5)
    thr = c["end_response_rod"]["Fx"][0]
    assert abs(thr / th3 - 1) < 0.01, (thr, th3)
    # the fitted responses are met (least squares on two equations in two unknowns;
    # measured 8.4e-7, 3.4e-7, 1.8e-9)
    for kind, k in (("T", 0), ("T", 1), ("Fx", 1)):
        assert c["end_response_rod"][kind][k] == pytest.approx(c["end_response_3d"][kind][k], rel=3e-6)
    # the same rod without the shift: the off-axis force's rotation is far off
    r0 = RodModel(p, "3 mm", "0.8 mm", "0.5 mm", bc="clamped", local_compliance="none",
                  rigid_particles=(c["EA_factor"], c["EI_factor"]), axial_law="linear")
    _, K0 = r0.internal(r0.q0)
    q0 = np.linalg.solve(K0, r0.generalized_load(r0.q0, F, np.zeros((4, 3))))
    assert np.radians(r0.end_angle(q0)) / 1e-6 / th3 - 1 == pytest.approx(0.246, abs=0.01)
