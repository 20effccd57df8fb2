"""`magflex simulate` against invariants: outputs and reuse, resume after a kill equals the
uninterrupted run, in Stokes flow doubling the viscosity and the period gives the same
motion, a reversed field gives the same motion (soft iron), a slow reciprocal stroke in
Stokes flow gives no net displacement; bad input."""
import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from magflex.cli import main
from magflex.robots.designfile import RobotDesign
from magflex.robots.simulate import run

from conftest import simple_swimmer_toml

def design(name="s", dx=1, period=0.2, rise=0.02, fluid="stokes", mu=1.0, floor="false"):
    return simple_swimmer_toml(
        name,
        program=f'waveform = "square"\nB = "100 mT"\ndirection = [{dx}, 0, 0]\n'
                f'period = "{period} s"\nrise_time = "{rise} s"',
        fluid=f'model = "{fluid}"\nviscosity = "{mu} mPa s"',
        environment=f"floor = {floor}",
        simulation="cycles = 1\nframes_per_cycle = 6")


def simulate(text, tmp_path):
    d = RobotDesign(tomllib.loads(text))
    return run(d, out=str(tmp_path), progress=False, animate=False, vtu=False, plot=False)


def opening_at(s, phases):
    t = np.array([r["t"] for r in s["trajectory"]]) / s["period"]
    return np.interp(phases, t, [r["opening"] for r in s["trajectory"]])


def test_simulate_json_outputs_and_reuse(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(design(fluid="quasi-steady", floor="true"))
    out = tmp_path / "out"
    assert main(["simulate", str(f), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["converged"] and s["cycles"] == 1 and s["period"] == pytest.approx(0.2)
    assert s["body_length"] == pytest.approx(4e-3, rel=1e-9)        # head 1 mm + tails 3 mm
    assert s["reynolds"] == pytest.approx(4e-3 ** 2 / (0.2 * 1e-6), rel=1e-9)
    assert len(s["net_displacement"]) == 3 and s["units"]["net_displacement"] == "m"
    tr = s["trajectory"]
    assert tr[0]["t"] == 0 and tr[-1]["t"] == pytest.approx(0.2)
    assert {"t", "centroid", "opening", "B"} <= set(tr[0])
    # the tails close while the field is on and swing back after it; on the floor (iron
    # particles pressing 1.6 uN each, mu = 0.5) friction holds them where their inertia took
    # them (measured 7 um past rest: the tip's elastic force, 0.15 N/m x 7 um, is below the
    # friction it would have to overcome)
    op = opening_at(s, [0.0, 0.45, 0.98])
    assert op[1] < op[0] - 10e-6 and op[2] > op[1] + 10e-6
    kinds = {e["kind"] for e in s["events"]}
    assert {"floor_stick", "floor_slip"} <= kinds
    for name in ("trajectory.csv", "summary.json", "motion.png", "robot.gif", "robot.mp4", "robot.pvd",
                 "robot_006.vtu", "checkpoint.npz"):
        assert (out / "s" / name).exists(), name
    assert main(["simulate", str(f), "--out", str(out), "--json"]) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["resumed"].startswith("complete run reused") and s2["net_displacement"] == s["net_displacement"]


def test_resume_after_a_kill_repeats_the_run(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(design())
    cmd = [sys.executable, "-m", "magflex.cli", "simulate", str(f), "--no-animation", "--json"]
    ref = subprocess.run(cmd + ["--out", str(tmp_path / "a")], capture_output=True, text=True)
    assert ref.returncode == 0, ref.stderr
    env = dict(os.environ, MAGFLEX_KILL_AT="time:70")
    killed = subprocess.run(cmd + ["--out", str(tmp_path / "b")], capture_output=True, text=True, env=env)
    assert killed.returncode == -9
    again = subprocess.run(cmd + ["--out", str(tmp_path / "b")], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert "resumed at t" in again.stderr
    a, b = json.loads(ref.stdout), json.loads(again.stdout)
    np.testing.assert_allclose(b["net_displacement"], a["net_displacement"], rtol=1e-9, atol=1e-15)
    assert [r["t"] for r in b["trajectory"]] == pytest.approx([r["t"] for r in a["trajectory"]], rel=1e-12)


def test_stokes_doubling_viscosity_and_period_gives_the_same_motion(tmp_path):
    a = simulate(design("a"), tmp_path)
    b = simulate(design("b", period=0.4, rise=0.04, mu=2.0), tmp_path)
    ph = np.linspace(0, 1, 41)
    stroke = np.ptp(opening_at(a, ph))
    assert stroke > 10e-6 and abs(opening_at(a, [1.0])[0] - 1.6e-3) < 1e-3 * stroke   # back at rest
    np.testing.assert_allclose(opening_at(b, ph), opening_at(a, ph), atol=1e-3 * stroke)
    np.testing.assert_allclose(b["net_displacement"], a["net_displacement"], atol=1e-3 * stroke)
    # the scallop theorem: this reciprocal stroke (closing 1000x slower than the tails relax)
    # moves the body by nothing (measured 1.3e-10 m against a 20 um stroke)
    assert np.linalg.norm(a["net_displacement"]) < 1e-4 * stroke


def test_a_reversed_field_gives_the_same_motion(tmp_path):
    a = simulate(design("a", floor="true"), tmp_path)
    b = simulate(design("b", dx=-1, floor="true"), tmp_path)
    np.testing.assert_allclose(b["net_displacement"], a["net_displacement"], rtol=1e-6, atol=1e-12)
    ph = np.linspace(0, 1, 21)
    np.testing.assert_allclose(opening_at(b, ph), opening_at(a, ph), rtol=1e-9)


def test_bad_simulation_input_names_the_key(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(design().replace('model = "stokes"', 'model = "honey"'))
    assert main(["simulate", str(f), "--out", str(tmp_path)]) == 2
    assert "fluid.model" in capsys.readouterr().err
    f.write_text(design().replace("cycles = 1", "cycles = 0"))
    assert main(["simulate", str(f), "--out", str(tmp_path)]) == 2
    assert "simulation.cycles" in capsys.readouterr().err
    for period in ("-1 s", "0.1 us"):          # negative; shorter than the integrator resolves
        f.write_text(design(rise=0.0).replace('period = "0.2 s"', f'period = "{period}"'))
        assert main(["simulate", str(f), "--out", str(tmp_path)]) == 2
        assert "program.period" in capsys.readouterr().err
    f.write_text(design().replace("cycles = 1", 'cycles = 1\nduration = "0.1 s"'))
    assert main(["simulate", str(f), "--out", str(tmp_path)]) == 2      # not silently ignored
    assert "[simulation] duration" in capsys.readouterr().err


def test_the_motion_example_loads_with_its_fluid_floor_and_program():
    from magflex.examples import path
    from magflex.robots.designfile import load_robot

    d = load_robot(path("swimmer_motion"))
    assert d.fluid.model == "quasi-steady" and d.fluid.viscosity == pytest.approx(1e-3)
    assert d.floor.mu_s == 0.5 and d.floor.mu_k == 0.4
    assert d.simulation["cycles"] == 2 and d.simulation["free"] is True
    assert d.robot.program.breakpoints(0, 1.0) == pytest.approx([0.05, 0.25, 0.3, 0.5, 0.55, 0.75, 0.8, 1.0])


def test_energy_balance_over_a_cycle():
    # the field's work on the body = kinetic + strain energy + what drag, friction and
    # damping dissipate, at every accepted step (no fluid: floor friction dissipates); the
    # imbalance is the integrator's error and falls with its tolerance
    from magflex.robots.integrator import integrate
    from magflex.robots.simulate import build_system

    worst = []
    for rtol in (1e-4, 1e-5):
        sysm, _ = build_system(RobotDesign(tomllib.loads(design(fluid="none", floor="true"))))
        steps = []
        res = integrate(sysm, np.zeros(sysm.n), (0, 0.2), rtol=rtol, atol=rtol * 1e-4, h_max=0.01,
                        on_step=steps.append)
        assert res.converged
        t = np.array([s.t for s in steps])
        P = [sysm.powers(s.t, s.z, s.V, s.zdot) for s in steps]
        Pm, Pd = np.array([p["magnetic"] for p in P]), np.array([p["dissipated"] for p in P])
        assert Pd.min() >= 0
        E = np.array([sum(sysm.energies(s.z, s.V)) for s in steps])
        cum = lambda p: np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
        imbalance = cum(Pm) - (E - E[0]) - cum(Pd)
        U_max = max(sysm.energies(s.z, s.V)[1] for s in steps)
        worst.append(np.abs(imbalance).max() / U_max)
    # measured 7.2e-3 and 1.4e-3 of the largest strain energy
    assert worst[1] < 3e-3 and worst[1] < worst[0] / 3


def test_speed_against_frequency(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(design(fluid="quasi-steady", floor="true"))
    assert main(["simulate", str(f), "--out", str(tmp_path), "--periods", "0.2 s, 0.4 s", "--no-animation",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["converged"] and [r["period_s"] for r in s["rows"]] == pytest.approx([0.2, 0.4])
    assert [r["frequency_Hz"] for r in s["rows"]] == pytest.approx([5.0, 2.5])
    for r, run_ in zip(s["rows"], s["runs"]):     # each row is its run's speed over its duration
        assert r["speed_m_per_s"] == pytest.approx(run_["net_displacement"][0] / r["period_s"], rel=1e-9)
    assert (tmp_path / "s_periods" / "speed_vs_frequency.png").exists()
    assert (tmp_path / "s_P0.4s" / "trajectory.csv").exists()
    # the default runs the points on two Dask workers; in this process (--workers 1, from
    # scratch) the same numbers
    assert main(["simulate", str(f), "--out", str(tmp_path / "serial"), "--periods", "0.2 s, 0.4 s",
                 "--no-animation", "--json", "--workers", "1"]) == 0
    s1 = json.loads(capsys.readouterr().out)
    assert [r["speed_m_per_s"] for r in s1["rows"]] == pytest.approx([r["speed_m_per_s"] for r in s["rows"]],
                                                                    rel=1e-9, abs=0)
    assert main(["simulate", str(f), "--out", str(tmp_path), "--periods", "0.2 s, -1 s"]) == 2
    assert main(["simulate", str(f), "--out", str(tmp_path), "--periods", "0.2 s", "--workers", "0"]) == 2


def test_grip_summary_counts_contacts_and_their_forces():
    """The grip block from a hand-made event record: the first touch, the bounces (a contact
    that ends and starts again), the forces summed at the last step; None without objects."""
    from magflex.robots.simulate import grip_summary

    def row(t, forces):
        return {"t": t, "objects": [[0.0, 0.0]],
                "events": [{"kind": "floor_stick"}] + [{"kind": "object_contact", "normal_force_N": f}
                                                       for f in forces]}

    rows = [row(0.0, []), row(1e-3, []), row(2e-3, [1e-4]), row(3e-3, []), row(4e-3, [2e-4, 3e-4])]
    g = grip_summary(rows)
    assert g["closing_time_s"] == 2e-3 and g["contacts"] == 2 and g["held_at_end"]
    assert g["normal_force_end_N"] == pytest.approx(5e-4, rel=1e-12)
    g = grip_summary(rows[:4])
    assert g["contacts"] == 1 and not g["held_at_end"] and g["normal_force_end_N"] == 0.0
    assert grip_summary(rows[:2])["closing_time_s"] is None
    assert grip_summary([{"t": 0.0, "objects": [], "events": []}]) is None


def test_magnetic_newton_matrix_is_the_derivative_of_the_generalized_force(tmp_path):
    """dQ/dz of the linearised magnetics against central differences at a deformed, turned,
    shifted state of the free swimmer: the rod's and the base turn's geometric terms included
    (without the turn's, its column was 120% off and Newton diverged in Stokes flow)."""
    from magflex.robots.simulate import build_system

    sysm, _ = build_system(RobotDesign(tomllib.loads(design(fluid="stokes"))))
    rng = np.random.default_rng(0)
    z = np.zeros(sysm.n)
    z[:sysm.nq] = 2e-6 * rng.standard_normal(sysm.nq)
    z[sysm.nq:sysm.nq + 3] = [1e-5, -2e-5, 0.3]
    sysm.begin_step(0.01, z)
    _, dQ = sysm.magnetic_generalized(z)
    cols = list(np.nonzero(np.abs(dQ[:, :sysm.nq]).max(axis=0))[0][::7]) + [sysm.nq + 2]
    assert len(cols) > 3
    for j in cols:
        e = np.zeros(sysm.n)
        e[j] = 1e-9 if j < sysm.nq else 1e-7
        Qp, _ = sysm.magnetic_generalized(z + e, jacobian=False)
        Qm, _ = sysm.magnetic_generalized(z - e, jacobian=False)
        fd = (Qp - Qm) / (2 * e[j])
        assert np.abs(fd).max() > 0
        assert np.abs(fd - dQ[:, j]).max() <= 1e-5 * np.abs(fd).max(), j


def test_point_force_geometric_term_is_the_derivative_of_the_mapped_forces():
    """sum_k J_k(z)^T G_k with the point forces G held (on the nodes and the base): its
    z-derivative against the integrator's hook (the turning base's terms) by central
    differences."""
    from magflex.robots.simulate import build_system

    sysm, _ = build_system(RobotDesign(tomllib.loads(design(fluid="stokes"))))
    rng = np.random.default_rng(1)
    z = np.zeros(sysm.n)
    z[:sysm.nq] = 2e-6 * rng.standard_normal(sysm.nq)
    z[sysm.nq:sysm.nq + 3] = [1e-5, -2e-5, 0.3]
    G = 1e-6 * rng.standard_normal((sysm.P, 2))
    G[sysm.n_nodes:sysm.n_nodes + sysm.N] = 0.0    # the particles' q-q term is left out (docstring)
    K = sysm.point_geometric_stiffness(z, G)

    def mapped(zz):
        _, J = sysm.kinematics(zz)
        nb = sysm.n_body
        return np.einsum("pdn,pd->n", J[:nb], G[:nb])

    for j in [0, 3, sysm.nq - 1, sysm.nq, sysm.nq + 2]:
        e = np.zeros(sysm.n)
        e[j] = 1e-9 if j < sysm.nq else 1e-7
        fd = (mapped(z + e) - mapped(z - e)) / (2 * e[j])
        scale = max(np.abs(fd).max(), np.abs(K[:, j]).max())
        assert np.abs(fd - K[:, j]).max() <= 1e-5 * scale + 1e-18, j
    assert np.abs(K[:, sysm.nq + 2]).max() > 0


def test_point_jacobian_differentiates_the_points_of_a_turned_free_body():
    """The mass points' world Jacobian (the arms' nodes scattered and turned, the particles,
    the base) against central differences of their positions, at a bent, shifted and turned
    state: every coordinate's column."""
    from magflex.robots.simulate import build_system

    sysm, _ = build_system(RobotDesign(tomllib.loads(design(fluid="stokes"))))
    rng = np.random.default_rng(2)
    z = np.zeros(sysm.n)
    z[:sysm.nq] = 2e-6 * rng.standard_normal(sysm.nq)
    z[sysm.nq:sysm.nq + 3] = [1e-5, -2e-5, 0.4]
    X, J = sysm.kinematics(z)
    for j in range(sysm.n):
        e = np.zeros(sysm.n)
        e[j] = 1e-9 if j < sysm.nq else 1e-7
        fd = (sysm.kinematics(z + e)[0] - sysm.kinematics(z - e)[0]) / (2 * e[j])
        assert np.abs(fd - J[:, :, j]).max() <= 1e-6 * max(np.abs(fd).max(), 1.0), j
    assert np.all(J[:sysm.n_body, 0, sysm.nq] == 1.0) and np.abs(J[:, :, sysm.nq + 2]).max() > 1e-4


@pytest.mark.parametrize("floor", ["true", "false"])
def test_stokes_pull_switched_on_at_t0_slides_at_the_force_balance_speed(floor):
    # a field and gradient switched on at t = 0 (a step: the particles' offsets against their
    # arms, static balances in Stokes flow, jump) pull the swimmer along x; in steady sliding
    # the whole body moves at v = (F_x - mu_k W) / c_x: the field's pull less the floor's
    # kinetic friction on the whole submerged weight, over the resistive-force drag of the
    # deformed body.  The particles press on the floor through their arms (their own points
    # carry no load: with it this run failed at t = 2.5e-8 s, a saturated friction on a point
    # without drag)
    from magflex.robots.dynamics import G_EARTH, _polygon_props, _sphere_radius
    from magflex.robots.integrator import integrate
    from magflex.robots.simulate import build_system

    text = simple_swimmer_toml(
        "pull", program='waveform = "constant"\nB = "50 mT"\ndirection = [1, 0, 0]\ngradient = "0.3 T/m"',
        fluid='model = "stokes"', environment=f"floor = {floor}\nfriction = 0.5",
        simulation='duration = "0.03 s"')
    d = RobotDesign(tomllib.loads(text))
    sysm, net = build_system(d)
    steps = []
    res = integrate(sysm, np.zeros(sysm.n), (0, 0.03), rtol=1e-4, atol=1e-10, h_max=1e-3, on_step=steps.append)
    assert res.converged, res.message
    # the load: all of it, none on the particles' own points
    p = net.particles
    excess = sum((m.density - net.mat.density) * 4 / 3 * np.pi * r ** 3 for m, r in zip(p.materials, p.radii))
    matrix = sum(a.width * a.thickness * a.length for a in net.arms) + \
        _polygon_props(net.base)[0] * max(a.thickness for a in net.arms)
    W = G_EARTH * ((net.mat.density - d.fluid.density) * matrix + excess)
    if floor == "true":
        assert sysm.weight.sum() == pytest.approx(W, rel=1e-12)
    assert np.all(sysm.weight[sysm.n_nodes:sysm.n_nodes + sysm.N] == 0)
    # steady sliding at the end
    a, b = steps[-2], steps[-1]
    v = (sysm.centroid(b.z) - sysm.centroid(a.z)) / (b.t - a.t)
    sysm.begin_step(b.t, b.z, stiffness=False)
    F = sysm.magnetic(b.z)[0]
    X, _ = sysm.kinematics(b.z)
    ex = np.zeros((sysm.n_nodes, 2))
    ex[:, 0] = 1.0
    c_x = -sysm.fluid.arm_forces(ex, sysm.tangents(X), sysm.ds, sysm.widths, sysm.thick, sysm.arm_len)[0][:, 0].sum()
    c_x -= sysm.fluid.sphere_forces(np.array([[1.0, 0.0]]), np.array([_sphere_radius(sysm.base_volume)]))[0][0, 0]
    pull = F[:, 0].sum() - (0.5 * W if floor == "true" else 0.0)
    # measured 2e-4 (floor) and 4e-4 (free) of the speed: 0.0324 and 0.285 m/s
    assert v[0] == pytest.approx(pull / c_x, rel=2e-3)
    assert abs(v[1]) < 1e-9 * abs(v[0])
