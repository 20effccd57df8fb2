"""`magflex optimize` with robot targets (magflex.study.goal TARGETS: grip_force, opening,
...): the least field against the field where a direct `magflex robot` sweep crosses the
target, the fewest particles against direct runs of every count, the best design re-run
through `magflex robot`, fabrication limits of robot templates, bad input (exit 2 naming
the entry), an unreachable goal (exit 3 with the best found), an unreachable scheduler.

Cost: the gripper template with 16 rod elements per jaw, rigid roots and the Stokes local
compliance (no 3D calibration): 0.5-3 s per traced run."""
import json
import math
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from magflex.cli import main                                   # noqa: E402
from magflex.study.candidate import fabrication_reason         # noqa: E402
from magflex.study.goal import load_goal                       # noqa: E402
from magflex.study.optimize import optimize                    # noqa: E402

GRIPPER = """name = "{name}"
[robot]
template = "gripper"
field = "0:150 mT:7"
local_compliance = "stokes"
joints = "rigid"
[robot.parameters]
n_elements = 16
count = {count}
[program]
B = "150 mT"
direction = [1, 0, 0]
"""
BEAD = '[object]\nshape = "sphere"\nradius = "1.3 mm"\ncenter = ["2.0 mm", 0, 0]\nfriction = 0.5\n'


@pytest.fixture(scope="module")
def client():
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                            dashboard_address=":0") as c:
        yield c


def goal_file(tmp, output="grip_force", target='value = "0.1 mN"\ntolerance = "0.005 mN"\nat = "150 mT"',
              parameters='"robot.parameters.count" = { bounds = [4, 4], integer = true }',
              minimize="field", bead=True, extra=""):
    (tmp / "grip.toml").write_text(GRIPPER.format(name="grip", count=4) + (BEAD if bead else ""))
    f = tmp / "goal.toml"
    f.write_text(f'[goal]\nname = "g"\ndesign = "grip.toml"\nminimize = "{minimize}"\n'
                 f'[goal.target]\noutput = "{output}"\n{target}\n[parameters]\n{parameters}\n{extra}')
    return f


def robot_cli(tmp, text, name, capsys, field=None):
    """The summary of `magflex robot` of the design ``text`` (``--json``)."""
    f = tmp / f"{name}.toml"
    f.write_text(text)
    args = ["robot", str(f), "--out", str(tmp / "direct"), "--json"] + (["--field", field] if field else [])
    assert main(args) == 0
    return json.loads(capsys.readouterr().out)


def crossing(steps, output, target):
    """The field (T) where a direct sweep's output first crosses ``target`` (linear
    interpolation between the two sweep fields around it)."""
    B = np.array([s["B"] for s in steps])
    y = np.array([s[output] for s in steps])
    k = int(np.argmax(np.sign(y - target) != np.sign(y[0] - target)))
    assert k > 0
    return float(B[k - 1] + (target - y[k - 1]) * (B[k] - B[k - 1]) / (y[k] - y[k - 1]))


def test_least_field_grip_force_equals_the_direct_sweeps_crossing(tmp_path, client, capsys):
    f = goal_file(tmp_path, target='value = "0.1 mN"\ntolerance = "0.005 mN"\nat = "120 mT"',
                  extra="[optimizer]\nfield_points = 4\n")
    s = optimize(f, out=tmp_path / "out", client=client)
    assert s["converged"] and s["command"] == "robot" and s["reach"] == "at_least"
    assert s["particles"] == 8 and s["units"] == "N"
    assert s["achieved"] == pytest.approx(1e-4, abs=5e-6) and s["error"] <= 5e-6
    # independent truth: a direct sweep, 5 mT apart, of the same design by `magflex robot`;
    # the grip force is convex in B past contact, so the chord's crossing lies at most a few
    # tenths of a mT past the true one
    scan = robot_cli(tmp_path, GRIPPER.format(name="scan", count=4) + BEAD, "scan", capsys,
                     field="80:120 mT:9")
    B_scan = crossing(scan["steps"], "grip_force", 1e-4)
    assert 0.08 < s["field_T"] < 0.12
    assert s["field_T"] == pytest.approx(B_scan, abs=0.5e-3)
    # the written best design, run by `magflex robot`, ends on the reported field and value
    again = robot_cli(tmp_path, (tmp_path / "out" / "g" / "best_design.toml").read_text(), "again", capsys)
    last = again["steps"][-1]
    assert last["converged"] and last["B"] == pytest.approx(s["field_T"], rel=1e-12)
    assert last["grip_force"] == pytest.approx(s["achieved"], rel=1e-6)


def test_least_field_opening_at_most_equals_the_direct_sweeps_crossing(tmp_path, client, capsys):
    f = goal_file(tmp_path, output="opening", target='value = "4.8 mm"\ntolerance = "5 um"\nat = "150 mT"',
                  parameters='"robot.parameters.count" = { bounds = [3, 3], integer = true }', bead=False)
    s = optimize(f, out=tmp_path / "out", client=client, plots=False)
    assert s["converged"] and s["reach"] == "at_most" and s["particles"] == 6
    assert s["achieved"] == pytest.approx(4.8e-3, abs=5e-6)
    scan = robot_cli(tmp_path, GRIPPER.format(name="scan", count=3), "scan", capsys, field="0:150 mT:31")
    assert s["field_T"] == pytest.approx(crossing(scan["steps"], "opening", 4.8e-3), abs=0.5e-3)


def test_fewest_particles_agrees_with_direct_runs_of_every_count(tmp_path, client, capsys):
    f = goal_file(tmp_path, target='value = "0.1 mN"\ntolerance = "0.005 mN"\nat = "125 mT"',
                  parameters='"robot.parameters.count" = { bounds = [2, 4], integer = true }',
                  minimize="particles")
    s = optimize(f, out=tmp_path / "out", client=client, plots=False)
    grips = {}
    for n in (2, 3, 4):
        d = robot_cli(tmp_path, GRIPPER.format(name=f"c{n}", count=n) + BEAD, f"c{n}", capsys,
                      field="0:125 mT:2")
        grips[n] = d["steps"][-1]["grip_force"]
    fewest = min(n for n, g in grips.items() if g >= 1e-4 - 5e-6)
    assert grips[fewest - 1] < 1e-4 - 5e-6            # the count below does not grip enough
    assert s["converged"] and s["particles"] == 2 * fewest and s["field_T"] == pytest.approx(0.125)
    assert s["achieved"] == pytest.approx(grips[fewest], rel=1e-6)


def test_unreachable_grip_is_exit_3_with_the_best_found(tmp_path, capsys):
    # (on a running scheduler given by --scheduler)
    f = goal_file(tmp_path, target='value = "0.1 mN"\ntolerance = "0.005 mN"\nat = "60 mT"',
                  parameters='"robot.parameters.count" = { bounds = [2, 2], integer = true }')
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  dashboard_address=":0") as cluster:
        assert main(["optimize", str(f), "--out", str(tmp_path / "out"), "--scheduler",
                     cluster.scheduler_address, "--json"]) == 3
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    assert s["converged"] is False and s["achieved"] == 0.0 and s["error"] == pytest.approx(1e-4)
    assert s["particles"] == 4 and (tmp_path / "out" / "g" / "best_design.toml").is_file()
    assert "no design within the bounds reaches the target" in cap.err


def test_fabrication_limits_of_a_robot_template(tmp_path):
    # the example gripper's row of 4 (gap 1 R) leaves its spheres 120 um from the jaw's
    # long sides; 6 at gap 1 R do not fit on a 3 mm jaw (the arm's own check)
    f = goal_file(tmp_path, parameters='"robot.parameters.count" = { bounds = [4, 6], integer = true }\n'
                                       '"robot.parameters.gap" = { bounds = ["0.5 R", "1.5 R"] }',
                  extra='[fabrication]\nmin_gap = "0.8 R"\nmin_edge = "100 um"\n')
    g = load_goal(f)
    assert g.bounds[1].form == "R" and (g.bounds[1].lo, g.bounds[1].hi) == (0.5, 1.5)   # template default "1.0 R"
    ok, n = fabrication_reason(g, {"robot.parameters.count": 4, "robot.parameters.gap": "1.0 R"})
    assert ok == "" and n == 8
    why, _ = fabrication_reason(g, {"robot.parameters.count": 4, "robot.parameters.gap": "0.6 R"})
    assert why.startswith("fabrication.min_gap") and "108 um" in why and "144 um" in why
    why, _ = fabrication_reason(g, {"robot.parameters.count": 6, "robot.parameters.gap": "1.0 R"})
    assert "must be inside the arm" in why
    g2 = load_goal(goal_file(tmp_path, extra='[fabrication]\nmin_edge = "150 um"\n'))
    why, n = fabrication_reason(g2, {"robot.parameters.count": 4})
    assert why.startswith("fabrication.min_edge") and "120 um" in why and n == 8


@pytest.mark.parametrize("edit, fragments", [
    (('value = "0.1 mN"', 'value = "0.1 mm"'), ["goal.target.value", "force"]),
    (('tolerance = "0.005 mN"', 'tolerance = "5 mT"'), ["goal.target.tolerance", "force"]),
    (('value = "0.1 mN"', 'value = "-0.1 mN"'), ["goal.target.value", "positive"]),
    (('output = "grip_force"', 'output = "bending_angle"'), ["goal.target.output", "`robot`", "grip_force"]),
    (('output = "grip_force"', 'output = "hold_force"'), ["goal.target.output", "not supported yet"]),
    (('at = "150 mT"', 'at = "150 mT"\nreach = "above"'), ["goal.target.reach", "at_least"]),
    (('"robot.parameters.count"', '"robot.parameters.cuont"'),
     ['parameters."robot.parameters.cuont"', "robot.parameters.count"]),
    (('"robot.parameters.count" = { bounds = [4, 4], integer = true }', '"robot.field" = { bounds = [0.05, 0.1] }'),
     ['parameters."robot.field"', "must not be the field"]),
])
def test_bad_robot_goal_is_exit_2_naming_the_entry(tmp_path, capsys, edit, fragments):
    f = goal_file(tmp_path)
    f.write_text(f.read_text().replace(*edit))
    assert main(["optimize", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("magflex: error: goal file entry"), err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert not (tmp_path / "out").exists()


def test_min_edge_on_a_deform_design_is_exit_2(tmp_path, capsys):
    from magflex import examples

    f = tmp_path / "goal.toml"
    f.write_text(f'[goal]\ndesign = "{examples.path("bending")}"\n[goal.target]\noutput = "bending_angle"\n'
                 'value = "5 deg"\ntolerance = "1 deg"\nat = "50 mT"\n[parameters]\n'
                 '"particles.layout.count" = { bounds = [2, 3], integer = true }\n'
                 '[fabrication]\nmin_edge = "10 um"\n')
    assert main(["optimize", str(f), "--out", str(tmp_path / "out")]) == 2
    assert "fabrication.min_edge" in capsys.readouterr().err


def test_unreachable_scheduler_is_exit_2(tmp_path, capsys):
    f = goal_file(tmp_path)
    t = time.perf_counter()
    assert main(["optimize", str(f), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert time.perf_counter() - t < 30
    err = capsys.readouterr().err
    assert "Input --scheduler must be the address of a running Dask scheduler" in err
    assert "tcp://127.0.0.1:1" in err and math.isfinite(time.perf_counter())


def test_example_gripper_goal_loads_and_six_spheres_do_not_fit():
    from magflex import examples

    g = load_goal(examples.path("optimize_gripper"))
    assert (g.command, g.design_kind, g.reach, g.minimize) == ("robot", "robot", "at_least", "field")
    assert g.target == pytest.approx(1.5e-4) and g.tolerance == pytest.approx(5e-6)
    assert g.at == pytest.approx(0.12) and g.min_edge == pytest.approx(50e-6) and g.min_gap == ("R", 0.5)
    assert fabrication_reason(g, {"robot.parameters.count": 5}) == ("", 10)
    why, _ = fabrication_reason(g, {"robot.parameters.count": 6})
    assert "upper.particles[5]" in why and "inside the arm" in why
