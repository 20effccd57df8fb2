"""`magflex optimize` with a `simulate` target (output = "speed"): the least field at which
the tests' cheap swimmer (conftest.simple_swimmer_toml: rigid roots, Stokes local
compliance, dipole magnetics) on the floor, pulled by a 0.3 T/m gradient, slides at 5 mm/s
against direct `magflex simulate` runs on either side of it; the best design file re-run
by `magflex simulate` repeats the reported speed; a speed goal on a design without a
[program] is exit 2 naming the entry.  Cost: 1-8 s per simulate run, ~75 s in all."""
import json

import pytest

distributed = pytest.importorskip("distributed")

from magflex.cli import main                                   # noqa: E402
from magflex.study.optimize import optimize                    # noqa: E402

from conftest import simple_swimmer_toml                      # noqa: E402


def swimmer(B):
    return simple_swimmer_toml(
        "spd",
        program=(f'waveform = "constant"\nB = "{B}"\ndirection = [1, 0, 0]\ngradient = "0.3 T/m"\n'
                 'gradient_on = "0.0 s"\nrise_time = "0.005 s"'),
        fluid='model = "quasi-steady"',
        environment="floor = true\nfriction = 0.5\nfriction_kinetic = 0.5",
        simulation='duration = "0.015 s"\nframes_per_cycle = 4')


GOAL = """[goal]
name = "g"
design = "spd.toml"
minimize = "field"
[goal.target]
output = "speed"
value = "2 mm/s"
tolerance = "0.1 mm/s"
at = "60 mT"
[parameters]
"robot.parameters.count" = { bounds = [4, 4], integer = true }
[optimizer]
field_points = 2
"""


def simulate_speed(path, tmp, capsys):
    assert main(["simulate", str(path), "--out", str(tmp / "direct"), "--json", "--no-animation"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["converged"]
    return s["speed"]["along_axis_m_per_s"]


def test_least_field_for_a_speed_lies_between_direct_runs_and_the_best_design_repeats_it(tmp_path, capsys):
    (tmp_path / "spd.toml").write_text(swimmer("100 mT"))
    f = tmp_path / "goal.toml"
    f.write_text(GOAL)
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0") as c:
        s = optimize(f, out=tmp_path / "out", client=c, plots=False)
    assert s["converged"] and s["command"] == "simulate" and s["reach"] == "within" and s["units"] == "m/s"
    assert s["achieved"] == pytest.approx(2e-3, abs=1e-4) and s["error"] <= 1e-4
    assert 0.03 < s["field_T"] < 0.06
    # independent truth: direct runs 5% below and above the reported field bracket the
    # target speed (the speed rises with the field: held by floor friction, then sliding)
    B = s["field_T"]
    lo, hi = (tmp_path / "lo.toml"), (tmp_path / "hi.toml")
    lo.write_text(swimmer(f"{0.95 * B} T"))
    hi.write_text(swimmer(f"{1.05 * B} T"))
    v_lo, v_hi = simulate_speed(lo, tmp_path, capsys), simulate_speed(hi, tmp_path, capsys)
    assert v_lo < 2e-3 < v_hi
    # the written best design, run by `magflex simulate`, gives the reported speed: the same
    # program.B string, the same run
    v = simulate_speed(tmp_path / "out" / "g" / "best_design.toml", tmp_path, capsys)
    assert v == pytest.approx(s["achieved"], rel=1e-9)


def test_speed_goal_needs_a_program(tmp_path, capsys):
    (tmp_path / "spd.toml").write_text(swimmer("100 mT").split("[program]")[0]
                                       + "[fluid]" + swimmer("100 mT").split("[fluid]")[1])
    f = tmp_path / "goal.toml"
    f.write_text(GOAL)
    assert main(["optimize", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "goal.target.output" in err and "[program]" in err, err
