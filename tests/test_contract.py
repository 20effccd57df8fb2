"""The honest result contract of the coupled solve, and the model interface robots need:
every reported state's flags computed for it, magnetic non-convergence reported, only the
expected failures caught, the exact coupled Jacobian in contact, the stable matrix law
followed through pull-in into contact, mass matrices and rigid-body modes."""
import json

import numpy as np
import pytest

import magflex as mf
from magflex.coupled import MagneticLoad, trace
from magflex.coupled.system import _correct_at_B, _System
from magflex.geometry import pair_gaps
from magflex.mechanics.spring import SpringModel

from conftest import R, dipole_law, small_rod_design



def stokes_rod(n=2, gap="0.5 R", bc="clamped"):
    p = mf.Particles.row(n, gap, radius=R, material={"mu_r": 1000})
    return p, mf.RodModel(p, "2 mm", "0.6 mm", "0.5 mm", bc=bc, local_compliance="stokes", n_elements=24)


def test_reported_stability_is_the_jacobians_own():
    p, model = stokes_rod()
    load = MagneticLoad(p, force_law=dipole_law)
    path = trace(model, load, B_max=0.2, B_targets="0:200 mT:9")
    sysm = _System(model, load, 0.05 * R, None)
    sysm.kc = 100.0 * np.max(np.linalg.norm(dipole_law(p.positions, 0.2)[0], axis=1)) / (0.05 * R)
    for pt in path.loading + path.unloading:
        if not pt.converged:
            continue
        ev = sysm.evaluate(pt.q, pt.B)          # an independent evaluation at the state
        H = 0.5 * (ev["Gq"] + ev["Gq"].T)
        assert pt.stable == bool(np.linalg.eigvalsh(H)[0] > -1e-10 * np.abs(H).max())
        assert np.linalg.norm(ev["G"]) <= 1e-5 * ev["scale"] + sysm.noise     # and an equilibrium


def test_coupled_jacobian_is_exact_in_contact():
    # a rod with local offsets (X nonlinear in q) pressed into contact: the contact forces
    # act through the offsets' kinematics too (their geometric stiffness)
    p, model = stokes_rod(gap="0.2 R", bc="free")
    load = MagneticLoad(p, force_law=dipole_law)
    sysm = _System(model, load, 0.1 * R, None)
    sysm.kc = 1e3
    q = model.q0.copy()
    q[-4] = 0.12 * R                  # particle 0 pushed along the row: gap 0.08 R < floor 0.1 R
    q[-3] = 0.01 * R
    X = model.particle_positions(q)
    assert pair_gaps(X, p.radii)[2][0] < 0.1 * R
    B = 0.05
    ev = sysm.evaluate(q, B)
    assert ev["contact"]
    Gfd = np.zeros((model.n, model.n))
    h = 1e-7 * R
    for j in range(model.n):
        e = np.zeros(model.n)
        e[j] = h
        Gfd[:, j] = (sysm.evaluate(q + e, B, jac=False)["G"] - sysm.evaluate(q - e, B, jac=False)["G"]) / (2 * h)
    scale = np.abs(Gfd).max()
    assert np.abs(ev["Gq"] - Gfd).max() <= 1e-6 * scale


def test_magnetic_non_convergence_is_an_event_and_fails_the_path():
    p = mf.Particles.row(2, "0.05 R", radius=R, material="iron-linear")
    model = SpringModel(p, 50.0, fixed=[0], axes=[[1, 0, 0]])
    # degree capped far below what a gap of 0.05 R needs for rtol 1e-9
    load = MagneticLoad(p, options={"rtol": 1e-9, "max_degree": 8})
    path = trace(model, load, B_max=0.01, B_targets="0:10 mT:3", gap_floor="0.01 R")
    assert not path.converged and path.status == "not_converged"
    bad = [pt for pt in path.loading if pt.B > 0]
    assert bad and all(not pt.converged for pt in bad)
    assert all(any(e["kind"] in ("magnetics_not_converged", "no_convergence") for e in pt.events) for pt in bad)
    assert "did not converge" in path.message


def test_a_bug_in_the_force_law_is_not_turned_into_no_convergence():
    p, model = stokes_rod()

    def broken(X, B):
        raise TypeError("a bug, not a convergence failure")

    with pytest.raises(TypeError, match="a bug"):
        trace(model, MagneticLoad(p, force_law=broken), B_max=0.1)


def test_corrector_returns_the_state_it_evaluated():
    p, model = stokes_rod()
    load = MagneticLoad(p, force_law=dipole_law)
    sysm = _System(model, load, 0.05 * R, None)
    ev0 = sysm.evaluate(model.q0, 0.15)
    # three Newton iterations allowed (3 x max_newton) from a perturbed start, to a tolerance
    # they cannot reach: the loop ends after a step, and the answer is the evaluated state
    start = model.q0.copy()
    start[-4:] += 0.02 * R
    q, ev, its, res, conv = _correct_at_B(sysm, start, 0.15, 1e-15, 1, ev0)
    again = sysm.evaluate(q, 0.15, jac=False)
    np.testing.assert_array_equal(ev["G"], again["G"])          # the residual is that of q
    assert res == pytest.approx(np.linalg.norm(again["G"]) / sysm.fscale, rel=1e-14)


def test_kept_multipole_degree_carries_an_error_estimate():
    # along a path the load keeps the adaptive degree and checks it at degree + 2 whenever
    # the gap moved by more than CHECK_FRACTION; every solve records its estimate
    p = mf.Particles.row(2, "0.5 R", radius=R, material="iron-linear")
    load = MagneticLoad(p, options={"rtol": 1e-6})
    X0 = p.positions.copy()
    estimates = []
    for k, opening in enumerate(np.linspace(0, 0.2, 7)):     # gap 0.5 R -> 0.7 R: kept degree
        X = X0.copy()
        X[1, 0] += opening * R
        load(X, 0.1)
        estimates.append(load.last["error_estimate"])
    assert load.checks >= 2
    assert all(e is not None and 0 <= e <= 1e-6 for e in estimates)
    # a fixed-degree solve reports its error against degree + 2 and is converged only within rtol
    r = mf.solve_magnetics(p, mf.UniformField("100 mT"), degree=4, rtol=1e-6)
    assert r.error_estimate is not None and r.error_estimate > 1e-6 and not r.converged
    r = mf.solve_magnetics(p, mf.UniformField("100 mT"), degree=40, rtol=1e-6)
    assert r.converged and r.status == "converged" and r.error_estimate < 1e-6
    r = mf.solve_magnetics(p, mf.UniformField("100 mT"), degree=40, error_check=False)
    assert r.status == "unchecked" and r.error_estimate is None


def test_dipole_converged_only_at_the_requested_residual():
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 40 * R, (60, 3))
    pos = pos[np.argsort(pos[:, 0])]
    keep = [0]
    for i in range(1, len(pos)):
        if np.min(np.linalg.norm(pos[keep] - pos[i], axis=1)) > 2.6 * R:
            keep.append(i)
    p = mf.Particles(pos[keep], radius=R, material="iron-linear")
    for rtol in (1e-6, 1e-10, 1e-13):
        r = mf.solve_magnetics(p, mf.UniformField("50 mT"), method="dipole", rtol=rtol)
        assert r.converged == (r.residual <= rtol)
        assert r.converged


def test_stable_law_is_followed_through_pull_in_into_contact(tmp_path, capsys):
    design = tmp_path / "small_stable.toml"
    design.write_text(small_rod_design("small-stable", "silicone-stable", "250 mT", "0:250 mT:11"))
    from magflex.cli import main

    assert main(["deform", str(design), "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["converged"]
    dl = np.array([st["length_change"] for st in s["steps"]])
    assert np.all(np.diff(dl) < 0)                                  # monotone compression
    last = s["steps"][-1]
    kinds = {e["kind"] for e in last["events"]}
    assert "contact" in kinds and last["min_gap"] < 0.05 * R        # pressed through a thin layer
    # the paper's law loses every stable state past its fold; the stable one snaps into
    # contact (a traced limit point) and levels off there
    assert any(e["kind"] == "limit_point" for e in s["events"])
    assert s["hysteresis_T"] is not None and s["hysteresis_T"][0] < s["hysteresis_T"][1]
    B = np.array([st["B"] for st in s["steps"]])
    snapped = B > s["hysteresis_T"][1]
    assert snapped.sum() >= 1 and all(st["stable"] for st in s["steps"])


def test_rod_mass_matrix_and_rigid_modes():
    p = mf.Particles.row(4, "1 R", radius="180 um", material="iron")
    rod = mf.RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="none", local_compliance="stokes")
    M, Z = rod.mass_matrix(rod.q0), rod.rigid_modes(rod.q0)
    assert Z.shape == (rod.n, 3)
    V = 4 / 3 * np.pi * (180e-6) ** 3
    total = 1030 * 3e-3 * 0.6e-3 * 0.5e-3 + 4 * (7870 - 1030) * V      # matrix + excess iron
    assert Z[:, 0] @ M @ Z[:, 0] == pytest.approx(total, rel=1e-12)
    assert Z[:, 1] @ M @ Z[:, 1] == pytest.approx(total, rel=1e-12)
    # the elastic forces do not see rigid motions: K Z = 0, f(q0 + rigid) = 0
    f, K = rod.internal(rod.q0 + 1e-6 * Z[:, 2])
    assert np.abs(K @ Z).max() <= 1e-9 * np.abs(K).max()
    assert np.abs(f).max() <= 1e-9 * np.abs(K).max() * 1e-6
    assert mf.RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="free", local_compliance="stokes").rigid_modes(rod.q0).shape[1] == 0
    with pytest.raises(mf.MagflexInputError, match="supported"):
        trace(rod, MagneticLoad(p), B_max=0.01)


def test_fem_mass_matrix_is_the_kinetic_energy_of_the_quasi_static_field():
    import ngsolve as ngs

    p = mf.Particles([[0, 0, 0]], radius=R, material="iron")
    T = 3 * R
    m = mf.FEMMechanics(mf.Strip(8 * R, 4 * R, T), p, dim=2, bc="clamped-all")
    M = m.mass_matrix(m.q0)
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
    # independently: solve the matrix for a small particle translation and integrate rho |u|^2
    eps = 1e-6 * R
    q = np.zeros(3)
    q[0] = eps
    m.internal(q)
    kinetic = ngs.Integrate(ngs.InnerProduct(m.ufield, m.ufield), m.mesh) * m.ell ** 4 * T / eps ** 2 * 1030
    m_particle = 7870 * 4 / 3 * np.pi * R ** 3
    assert M[0, 0] - m_particle == pytest.approx(kinetic, rel=1e-6)
    assert M[2, 2] >= 0.4 * m_particle * R ** 2                    # rotary inertia 2/5 m R^2 at least


def test_a_net_magnetic_torque_on_a_free_body_is_reported():
    # a free strip in a field at 45 deg to its row: the row is torqued towards the field,
    # which a free body cannot resist statically (the held point reacts it)
    p, model = stokes_rod(n=3, gap="0.5 R", bc="free")
    path = trace(model, MagneticLoad(p, direction=[1, 1, 0]), B_max=0.03, B_targets="0:30 mT:3")
    on = [pt for pt in path.loading if pt.B > 0]
    assert on and all(any(e["kind"] == "unbalanced_load" and e["net_torque"] > 0.1 for e in pt.events)
                      for pt in on)
    # along the row: no net load, no event
    path = trace(model, MagneticLoad(p, direction=[1, 0, 0]), B_max=0.03, B_targets="0:30 mT:3")
    assert not any(e["kind"] == "unbalanced_load" for pt in path.loading for e in pt.events)
