"""FEM contact with rigid obstacles against independent truth: a cantilever propped on a
rigid disc carries the Timoshenko beam's reaction, the contact's distance functions are the
robots' (numpy) ones, the FEM robot closes mirror-symmetrically on a bead and grips it as the
rod network does (within the README's 15%), and bad obstacles are refused."""
import sys
from pathlib import Path

import ngsolve as ngs
import numpy as np
import pytest

import magflex as mf
from magflex.errors import MagflexInputError
from magflex.mechanics.fem import FEMMechanics, Strip
from magflex.mechanics.fem.contact import outline_self_overlap, signed_distance_cf
from magflex.robots import RigidObject

sys.path.insert(0, str(Path(__file__).parent))
from test_network import newton  # noqa: E402

L, W, T, R = 6e-3, 0.3e-3, 0.5e-3, 30e-6
A, B = 4e-3, 5.5e-3            # support and load, from the clamp


def propped(stiffness=None):
    x0 = -L / 2
    p = mf.Particles([[x0 + B, 0, 0]], radius=R, material="iron")
    disc = RigidObject("disc", (x0 + A, -W / 2 - 0.5e-3), radius=0.5e-3)
    m = FEMMechanics(Strip(L, W, T), p, dim=2, bc="clamped", obstacles=[disc], maxh=W / 3,
                     h_contact=10e-6, contact_stiffness=stiffness)
    E = 2 * m.G * (1 + m.matrix_law.nu)
    EI, kGA = E * T * W ** 3 / 12, 5 / 6 * m.G * W * T
    P = 3 * EI / B ** 3 * 1e-2 * L                    # a free tip deflection of 1e-2 L
    q = newton(m, np.array([[0, -P, 0.0]]), increments=5, tol=1e-12)
    # Timoshenko cantilever (shear factor 5/6): the prop's reaction from compatibility at A
    N_ref = P * (A * A * (3 * B - A) / (6 * EI) + A / kGA) / (A ** 3 / (3 * EI) + A / kGA)
    return m, m.contact_report(q), N_ref, E


def test_cantilever_propped_on_a_disc_carries_the_beam_reaction():
    m, rep, N_ref, E = propped()
    # measured -0.32% with the default penalty (100 E per length: the prop gives a little),
    # -0.09% with a 10x stiffer one; Euler-Bernoulli would be 0.18% higher still
    assert rep["n_active"] == 1
    assert rep["object_normal_force"] == pytest.approx(N_ref, rel=6e-3)
    # the disc carries the force downwards, the contact's normal is vertical there
    F = np.array(rep["object_force"][0])
    assert F[1] == pytest.approx(-rep["object_normal_force"], rel=1e-3)
    assert abs(F[0]) < 5e-3 * rep["object_normal_force"]
    stiff = propped(stiffness=1e3 * E)[1]["object_normal_force"]
    assert abs(stiff / N_ref - 1) < 0.4 * abs(rep["object_normal_force"] / N_ref - 1)


@pytest.mark.parametrize("obj", [
    RigidObject("disc", (0.3e-3, -0.2e-3), radius=0.25e-3),
    RigidObject("box", (0.1e-3, 0.2e-3), size=("0.4 mm", "0.2 mm", "1 mm"), angle="30 deg"),
])
def test_distance_functions_are_the_objects_own(obj):
    mesh = ngs.Mesh(ngs.unit_square.GenerateMesh(maxh=0.2))
    ell = 1e-3
    X = ngs.CF((ngs.x, ngs.y))
    d, n = signed_distance_cf(ngs, obj, X, 2, ell)
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.02, 0.98, (40, 2))
    mp = mesh(pts[:, 0], pts[:, 1])
    dn = np.asarray(d(mp)).ravel() * ell
    nn = np.asarray(n(mp)).reshape(-1, 2)
    d_ref, n_ref, _ = obj.signed_distance(pts * ell)
    np.testing.assert_allclose(dn, d_ref, atol=1e-15)
    np.testing.assert_allclose(nn, n_ref, atol=1e-12)


def test_fem_robot_grips_like_the_rod_network(tmp_path, capsys):
    from magflex.cli import main
    from magflex.examples import path as example

    out = {}
    for model in ("rod", "fem"):
        assert main(["robot", str(example("gripper")), "--model", model, "--field", "0:100 mT:3",
                     "--out", str(tmp_path / model), "--json"]) == 0
        import json

        out[model] = json.loads(capsys.readouterr().out)
    rod, fem = out["rod"], out["fem"]
    assert fem["model"] == "fem-2d" and fem["converged"]
    assert fem["steps"][0]["opening"] == pytest.approx(rod["steps"][0]["opening"], rel=1e-12)
    last_r, last_f = rod["steps"][-1], fem["steps"][-1]
    # measured: opening at 100 mT 4.053 (FEM 2D) vs 4.064 mm, grip 0.188 vs 0.200 mN (-6%)
    assert last_f["opening"] == pytest.approx(last_r["opening"], rel=0.02)
    assert last_f["grip_force"] == pytest.approx(last_r["grip_force"], rel=0.15)
    # mirror symmetry: the bead is pushed along the axis only
    Fo = fem["hold"]["object_force_N"]
    assert abs(Fo[1]) < 1e-3 * abs(Fo[0])
    assert fem["hold"]["squeezed_out"] == rod["hold"]["squeezed_out"]
    assert 0 < fem["hold"]["hold_force_back_N"] <= np.sqrt(1 + 0.5 ** 2) * last_f["grip_force"]
    for name in ("steps.json", "robot.png", "robot.pvd", "robot_02.vtu"):
        assert (tmp_path / "fem" / "gripper" / name).exists(), name


def test_bad_obstacles_are_refused():
    p = mf.Particles([[0, 0, 0]], radius=R, material="iron")
    inside = RigidObject("disc", (0.0, W / 2), radius=0.1e-3)        # cuts the strip's edge
    with pytest.raises(MagflexInputError, match=r"obstacles\[0\].*clear of the body"):
        FEMMechanics(Strip(L, W, T), p, dim=2, bc="clamped", obstacles=[inside])
    with pytest.raises(MagflexInputError, match="obstacles"):
        FEMMechanics(Strip(L, W, T), p, dim=2, bc="clamped", obstacles=["bead"])
    with pytest.raises(MagflexInputError, match="contact_stiffness"):
        FEMMechanics(Strip(L, W, T), p, dim=2, bc="clamped", contact_stiffness=-1.0,
                     obstacles=[RigidObject("disc", (0.0, 1e-3), radius=0.1e-3)])


def test_outline_self_overlap():
    square = [[[0, 0], [1, 0]], [[1, 0], [1, 1]], [[1, 1], [0, 1]], [[0, 1], [0, 0]]]
    assert not outline_self_overlap(square)
    bow = [[[0, 0], [1, 1]], [[1, 1], [1, 0]], [[1, 0], [0, 1]], [[0, 1], [0, 0]]]
    assert outline_self_overlap(bow)
