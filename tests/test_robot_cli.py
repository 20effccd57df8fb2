"""`magflex robot`: design files, the sweep's outputs, reuse of a complete run, bad input,
and the transporter's floor balance against hand-computed numbers."""
import json

import numpy as np
import pytest

from magflex.cli import main

GRIPPER = """
name = "{name}"
[robot]
template = "gripper"
field = "0:60 mT:4"
local_compliance = "stokes"
joints = "rigid"
[robot.parameters]
n_elements = 24
{extra}
[program]
B = "60 mT"
direction = [1, 0, 0]
"""


def write(tmp_path, text, name="g"):
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    return f


def test_robot_sweep_json_files_and_reuse(tmp_path, capsys):
    f = write(tmp_path, GRIPPER.format(name="g", extra=""))
    out = tmp_path / "out"
    assert main(["robot", str(f), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["converged"] and [st["B"] for st in s["steps"]] == pytest.approx([0, 0.02, 0.04, 0.06])
    op = [st["opening"] for st in s["steps"]]
    assert op[0] == pytest.approx(2 * (0.5e-3 + 3e-3 * np.sin(np.pi / 4)), rel=1e-12)   # the V at rest
    assert op[3] < op[2] < op[1] < op[0]                   # the jaws close
    assert all(st["grip_force"] == 0.0 and not st["contact"] for st in s["steps"])
    for name in ("steps.json", "steps.csv", "robot.png", "robot.pvd", "robot_03.vtu", "run.json"):
        assert (out / "g" / name).exists(), name
    assert s["units"]["opening"] == "m" and s["units"]["grip_force"] == "N"
    # a second run with the same folder reuses it
    assert main(["robot", str(f), "--out", str(out), "--json"]) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["resumed"].startswith("complete run reused")
    assert [st["opening"] for st in s2["steps"]] == op


def test_gripper_grips_a_bead_and_holds_it(tmp_path, capsys):
    obj = '[object]\nshape = "sphere"\nradius = "1.3 mm"\ncenter = ["2.0 mm", 0, 0]\nfriction = 0.5\n'
    text = GRIPPER.format(name="gb", extra="").replace('field = "0:60 mT:4"', 'field = "0:100 mT:3"')
    f = write(tmp_path, text + obj, "gb")
    assert main(["robot", str(f), "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    last = s["steps"][-1]
    assert last["contact"] and last["grip_force"] > 0
    assert any(e["kind"] == "object_contact" for e in last["events"])
    # these V jaws close on the bead behind its equator: pulled out of the jaws (+x) it is
    # held by nothing (hold 0) and the normal forces alone push it out (a +x resultant);
    # pulled back towards the base each contact gives N (n.e + mu |t.e|) <= N sqrt(1 + mu^2)
    h = s["hold"]
    assert s["hold_force"] == 0.0 and h["squeezed_out"] and h["object_force_N"][0] > 0
    assert any(e["kind"] == "object_squeezed_out" for e in last["events"])
    assert 0 < h["hold_force_back_N"] <= np.sqrt(1 + 0.5 ** 2) * last["grip_force"] * (1 + 1e-12)


@pytest.mark.parametrize("extra, section, match", [
    ("jaw_lenght = \"3 mm\"", "", "robot.parameters.jaw_lenght"),
    ("half_angle = \"100 deg\"", "", "half_angle"),
    ("", '[object]\nshape = "sphere"\nradius = "1 mm"\ncenter = ["1 mm", "1.5 mm", 0]\n', "object.center"),
    ("", '[environment]\nfloor_friction = -1\n', "environment.floor_friction"),
])
def test_robot_bad_input_exits_2_naming_the_entry(tmp_path, capsys, extra, section, match):
    f = write(tmp_path, GRIPPER.format(name="bad", extra=extra) + section, "bad")
    assert main(["robot", str(f), "--out", str(tmp_path)]) == 2
    assert match in capsys.readouterr().err


def test_robot_program_errors_name_the_key(tmp_path, capsys):
    text = GRIPPER.format(name="p", extra="").replace('B = "60 mT"', 'B = "60 mm"')
    assert main(["robot", str(write(tmp_path, text, "p")), "--out", str(tmp_path)]) == 2
    assert "program.B" in capsys.readouterr().err
    text = GRIPPER.format(name="p", extra="") + 'waveform = "square"\nperiod = "-1 s"\n'
    assert main(["robot", str(write(tmp_path, text, "p2")), "--out", str(tmp_path)]) == 2
    assert "program.period" in capsys.readouterr().err


def test_floor_balance_by_hand():
    from magflex.robots import swimmer
    from magflex.robots.sweep import body_mass_volume, floor_balance
    from magflex.robots.objects import RigidObject

    obj = RigidObject("sphere", (2.35e-3, 0, 0), radius=0.35e-3, mass=1e-6)
    rob = swimmer(obj=obj, n_elements=16)
    net = rob.network(local_compliance="none", joints="rigid")
    m, V = body_mass_volume(net)
    # two tails 3 x 0.8 x 0.5 mm and a head 1 x 2.4 x 0.5 mm of silicone, eight iron spheres
    V_ref = 2 * 3e-3 * 0.8e-3 * 0.5e-3 + 1e-3 * 2.4e-3 * 0.5e-3
    m_ref = 1030 * V_ref + 8 * (7870 - 1030) * 4 / 3 * np.pi * 180e-6 ** 3
    assert V == pytest.approx(V_ref, rel=1e-12) and m == pytest.approx(m_ref, rel=1e-12)
    env = {"floor_friction": 0.4, "fluid_density": 1000.0, "gravity": True}
    X = net.particles.positions
    fb = floor_balance(rob, net, X, 0.1, env)
    W = (m_ref + 1e-6 - 1000 * (V_ref + 4 / 3 * np.pi * 0.35e-3 ** 3)) * 9.81
    assert fb["submerged_weight_N"] == pytest.approx(W, rel=1e-12)
    assert fb["threshold_gradient_T_per_m"] == pytest.approx(0.4 * W / abs(fb["force_per_gradient_N_per_T_per_m"]), rel=1e-12)
    # a uniform field pulls nowhere; the gradient force points up the gradient (+x)
    scale = abs(fb["force_per_gradient_N_per_T_per_m"])
    assert np.abs(fb["uniform_field_net_force_N"]).max() < 1e-6 * scale
    assert fb["force_per_gradient_N_per_T_per_m"] > 0


def test_overlapping_arms_and_a_magnet_inside_the_body_are_refused(tmp_path, capsys):
    arms = """
name = "x"
[robot]
local_compliance = "none"
[[robot.arms]]
name = "a"
length = "3 mm"
width = "0.6 mm"
thickness = "0.5 mm"
angle = "10 deg"
row = { count = 2, gap = "1.0 R" }
[[robot.arms]]
name = "b"
length = "3 mm"
width = "0.6 mm"
thickness = "0.5 mm"
angle = "-10 deg"
root = ["0 mm", "0.2 mm"]
row = { count = 2, gap = "1.0 R" }
"""
    assert main(["robot", str(write(tmp_path, arms, "x")), "--out", str(tmp_path)]) == 2
    assert "arms 'a' and 'b' must not overlap" in capsys.readouterr().err
    magnet = GRIPPER.format(name="m", extra="") + (
        '[[program.magnets]]\nshape = "cylinder"\ndiameter = "1 mm"\nheight = "1 mm"\n'
        'polarization = "1 T"\nposition = ["1 mm", "1.5 mm", "0 mm"]\n')
    assert main(["robot", str(write(tmp_path, magnet, "m")), "--out", str(tmp_path)]) == 2
    assert "program.magnets[0].position" in capsys.readouterr().err


def test_fabricate_writes_the_mould_1_to_1(tmp_path, capsys):
    pytest.importorskip("ngsolve")
    import csv

    import ezdxf

    from magflex import examples

    assert main(["fabricate", str(examples.path("swimmer")), "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    folder = tmp_path / "swimmer"
    doc = ezdxf.readfile(folder / "swimmer_mould.dxf")
    polys = [e for e in doc.modelspace() if e.dxftype() == "LWPOLYLINE"]
    circles = [e for e in doc.modelspace() if e.dxftype() == "CIRCLE"]
    assert len(polys) == 1 and polys[0].closed and len(circles) == 8
    P = np.array([tuple(p)[:2] for p in polys[0].get_points()])
    area = 0.5 * abs(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - P[:, 1] * np.roll(P[:, 0], -1)))
    assert area == pytest.approx(1 * 2.4 + 2 * 3 * 0.8, rel=1e-9)          # mm^2: head + tails
    assert all(c.dxf.radius == pytest.approx(0.18) for c in circles)
    rows = list(csv.DictReader((folder / "swimmer_particles.csv").open()))
    assert len(rows) == 8 and {round(abs(float(r["y_mm"])), 9) for r in rows} == {0.6}   # 0.8 - 0.2
    svg = (folder / "swimmer_mould.svg").read_text()
    assert 'width="5.0000mm"' in svg and 'height="3.4000mm"' in svg              # 1:1 plus 0.5 mm margins
    assert s["checks"]["min_wall_clearance_m"] == pytest.approx(20e-6, rel=1e-9)
    # a placing needle that needs 30 um from the wall cannot make it
    assert main(["fabricate", str(examples.path("swimmer")), "--out", str(tmp_path), "--min-edge", "30 um"]) == 2
    assert "from its wall" in capsys.readouterr().err
    assert main(["fabricate", str(examples.path("gripper")), "--out", str(tmp_path), "--min-gap", "0.2 mm"]) == 2
    assert "apart" in capsys.readouterr().err


def test_figures_robots_quick(tmp_path, capsys):
    import csv

    assert main(["figures", "robots", "--quick", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "robots_summary.json").read_text())
    for fig in ("fig13_swimmer", "fig14_transporter", "fig15_gripper"):
        assert (tmp_path / f"{fig}.png").stat().st_size > 20_000 and s[fig]["converged"]
        rows = list(csv.DictReader((tmp_path / f"{fig}.csv").open()))
        op = [float(r["opening_m"]) for r in rows]
        assert op[2] < op[1] < op[0]                       # every robot closes with the field
    assert s["fig15_gripper"]["grip_force_N"] > 0           # the gripper's jaws reach its bead
