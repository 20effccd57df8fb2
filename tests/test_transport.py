"""The transporter's motion in time against the static floor balance: below the threshold
gradient of :func:`magflex.robots.sweep.floor_balance` floor friction holds the robot
(it creeps at the regularisation's speed), above it the robot slides; a run started from the
static equilibrium stays there; the transition-aware Newton limit of the floor friction."""
import tomllib

import numpy as np
import pytest

from magflex.robots.designfile import RobotDesign
from magflex.robots.floor import FloorFriction
from magflex.robots.simulate import build_system, equilibrium_start, run
from magflex.robots.sweep import floor_balance

from conftest import simple_swimmer_toml


def design_text(g, T=0.04, name="t"):
    return simple_swimmer_toml(
        name,
        program=('waveform = "constant"\nB = "100 mT"\ndirection = [1, 0, 0]\n'
                 f'gradient = "{g} T/m"\ngradient_on = "0.01 s"\nrise_time = "0.005 s"'),
        fluid='model = "quasi-steady"',
        environment="floor = true\nfriction = 0.5\nfriction_kinetic = 0.5",
        simulation=f'duration = "{T} s"\nstart = "equilibrium"\nframes_per_cycle = 4')


def design(g, T=0.04, name="t"):
    return RobotDesign(tomllib.loads(design_text(g, T, name)))


def test_floor_step_limit_stops_a_reversal_at_its_closest_approach_to_rest():
    f = FloorFriction(0.5, v_stick="1 um/s")
    N = np.array([1e-6])
    assert f.step_limit([[1e-3, 0.0]], [[-3e-3, 0.0]], N) == pytest.approx(1 / 3, rel=1e-12)
    assert f.step_limit([[1e-3, 0.0]], [[-2e-3, 2e-3]], N) == pytest.approx(0.25, rel=1e-12)
    assert f.step_limit([[1e-3, 0.0]], [[-0.5e-3, 0.0]], N) == 1.0          # no reversal
    assert f.step_limit([[0.5e-6, 0.0]], [[-3e-6, 0.0]], N) == 1.0          # inside the stick band
    assert f.step_limit([[1e-3, 0.0]], [[-3e-3, 0.0]], np.array([0.0])) == 1.0   # not on the floor


@pytest.fixture(scope="module")
def threshold():
    d = design(0.0)
    sysm, net = build_system(d)
    z0 = equilibrium_start(d, sysm, net)
    X = sysm.particle_world(z0)
    bal = floor_balance(d.robot, net, X, 0.1, d.environment, "dipole")
    return bal["threshold_gradient_T_per_m"], z0, d, sysm


def test_a_run_from_the_static_equilibrium_stays_there(threshold, tmp_path):
    _, z0, d, _ = threshold
    assert np.abs(z0).max() > 1e-6                  # the tails are bent at 100 mT
    s = run(d, out=str(tmp_path), progress=False, animate=False, vtu=False, plot=False)
    assert s["converged"]
    # the static equilibrium is the dynamics' too: nothing moves (1e-9 m: the step's error)
    c = np.array([r["centroid"] for r in s["trajectory"]])
    op = np.array([r["opening"] for r in s["trajectory"]])
    assert np.abs(c - c[0]).max() < 1e-9 and np.abs(op - op[0]).max() < 1e-9


def test_the_threshold_gradient_of_the_floor_balance_starts_the_motion(threshold, tmp_path, capsys):
    import json

    from magflex.cli import main

    g_star = threshold[0]
    assert 0.01 < g_star < 10
    f = tmp_path / "t.toml"
    f.write_text(design_text(g_star, 0.04, "t"))
    args = ["simulate", str(f), "--out", str(tmp_path), "--gradients", f"{0.7 * g_star}, {1.5 * g_star} T/m",
            "--no-animation", "--json"]
    assert main(args) == 0
    s = json.loads(capsys.readouterr().out)
    held, slides = s["rows"]
    assert held["gradient_T_per_m"] == pytest.approx(0.7 * g_star) and s["converged"]
    # held: creep at v_stick atanh(0.7) = 0.87 um/s over 0.03 s; above: slides along +x
    assert abs(held["net_displacement_x_m"]) < 0.1e-6
    assert slides["net_displacement_x_m"] > 20e-6 and slides["speed_m_per_s"] > 0
    for name in ("transport_vs_gradient.csv", "transport_vs_gradient.png"):
        assert (tmp_path / "t_gradients" / name).exists()
    # a program without a gradient cannot be swept in it
    f.write_text(design_text(0.0, 0.04, "t0"))
    assert main(["simulate", str(f), "--out", str(tmp_path), "--gradients", "0.1"]) == 2
    assert "needs a program with a gradient" in capsys.readouterr().err


def test_stokes_on_a_floor_needs_equal_friction_coefficients(tmp_path):
    text = design_text(0.0, 0.01, "s").replace('model = "quasi-steady"', 'model = "stokes"')
    from magflex.errors import MagflexInputError

    with pytest.raises(MagflexInputError, match="friction_kinetic"):
        build_system(RobotDesign(tomllib.loads(text.replace("friction_kinetic = 0.5", "friction_kinetic = 0.4"))))
    build_system(RobotDesign(tomllib.loads(text)))     # mu_k = mu_s: fine
