"""`magflex optimize` (magflex.study.optimize): the best design re-run through deform gives
the reported value, an unreachable target is exit 3 with the best found, bad input is exit
2 naming the entry, and the optimiser agrees with brute-force scans of the same problems.

Cost: a 3-sphere clamped strip of 40 rod elements (a few seconds of 3D calibration per
geometry, cached for the session); the continuous parameter of the differential-evolution
test is the spheres' permeability, which the rod's calibration does not depend on."""
import json
import math

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from magflex import deform                                # noqa: E402
from magflex.cli import main                              # noqa: E402
from magflex.design.designfile import load_design         # noqa: E402
from magflex.study.goal import load_goal                  # noqa: E402
from magflex.study.optimize import optimize               # noqa: E402

from conftest import magflex_cli                             # noqa: E402

DESIGN = """name = "small"
[particles]
radius = "180 um"
material = { mu_r = 1000 }
layout = { kind = "row", count = 3, gap = "1.0 R", direction = [1, 0, 0], center = [0.1e-3, 0, 0] }
[field]
B = "100 mT"
direction = [1, 1, 0]
[matrix]
material = "silicone"
length = "2.2 mm"
width = "0.6 mm"
thickness = "0.5 mm"
bc = "clamped"
model = "rod"
n_elements = 40
[deform]
field = "0:100 mT:6"
"""


@pytest.fixture(scope="module")
def client():
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                            dashboard_address=":0") as c:   # a free port: no clash with -n 2
        yield c


def goal_file(tmp, target='value = "5 deg"\ntolerance = "0.2 deg"\nat = "150 mT"',
              parameters='"particles.layout.count" = { bounds = [2, 3], integer = true }',
              minimize="field", extra=""):
    (tmp / "small.toml").write_text(DESIGN)
    f = tmp / "goal.toml"
    f.write_text(f'[goal]\nname = "g"\ndesign = "small.toml"\nminimize = "{minimize}"\n'
                 f'[goal.target]\noutput = "bending_angle"\n{target}\n[parameters]\n{parameters}\n{extra}')
    return f


def rerun(design_file, B, tmp):
    """The bending angle (deg) of the design file deformed at field B (its own sweep)."""
    d = load_design(design_file)
    _, s = deform.run(d, d.deform["field"], out=tmp, progress=False, vtu=False, plot=False)
    step = min(s["steps"], key=lambda st: abs(st["B"] - B))
    assert step["converged"] and step["B"] == pytest.approx(B, rel=1e-12)
    return step["bending_angle"]


def test_least_field_best_design_reruns_to_the_reported_value(tmp_path, client):
    s = optimize(goal_file(tmp_path), out=tmp_path / "out", client=client)
    assert s["converged"] and s["particles"] == 3          # 3 spheres bend more: less field
    assert abs(s["achieved"] - 5.0) <= 0.2 and s["field_T"] < 0.15
    again = rerun(s["design_file"], s["field_T"], tmp_path / "re")
    assert again == pytest.approx(s["achieved"], abs=1e-6)
    folder = tmp_path / "out" / "g"
    for f in ("evaluations.csv", "pareto.csv", "pareto.png", "best_design.toml"):
        assert (folder / f).is_file()
    rows = (folder / "evaluations.csv").read_text().splitlines()
    assert len(rows) - 1 == s["evaluations"] and "feasible" in rows[0] and "reason" in rows[0]
    # brute force (an independent check of the root find): a fine sweep of the best design
    d = load_design(s["design_file"])
    fields = np.linspace(0, 0.15, 61)
    _, scan = deform.run(d, fields, out=tmp_path / "scan", progress=False, vtu=False, plot=False)
    ang = np.array([st["bending_angle"] for st in scan["steps"]])
    B_scan = float(np.interp(5.0, ang, [st["B"] for st in scan["steps"]]))   # (angle grows with B)
    reached = fields[np.abs(ang - 5.0) <= 0.2]
    assert reached.size and reached.min() >= s["field_T"] - 0.0025 - 1e-12   # no grid field much lower
    assert s["field_T"] == pytest.approx(B_scan, rel=0.02)


def test_infeasible_candidates_carry_their_reason(tmp_path, client):
    f = goal_file(tmp_path, parameters='"particles.layout.count" = { bounds = [3, 6], integer = true }',
                  extra='[fabrication]\nmin_gap = "0.3 R"\n')
    s = optimize(f, out=tmp_path / "out", client=client, plots=False)
    text = (tmp_path / "out" / "g" / "evaluations.csv").read_text()
    assert s["infeasible"] >= 1 and "inside the strip" in text     # 6 spheres: not in 2.2 mm
    assert s["converged"] and s["particles"] >= 3


def test_differential_evolution_agrees_with_a_brute_force_scan(tmp_path, client):
    # one continuous parameter (mu_r), fixed count: the fewest particles trivially; the
    # error at 60 mT minimised over mu_r.  Brute force: the same evaluations on a grid.
    from magflex.study.optimize import evaluate_candidate

    f = goal_file(tmp_path, target='value = "3 deg"\ntolerance = "0.3 deg"\nat = "60 mT"',
                  parameters='"particles.layout.count" = { bounds = [3, 3], integer = true }\n'
                             '"particles.material.mu_r" = { bounds = [3, 30] }',
                  minimize="particles", extra="[optimizer]\nmaxiter = 2\npopsize = 3\n")
    s = optimize(f, out=tmp_path / "out", client=client, plots=False)
    goal = load_goal(f)
    mus = np.linspace(3, 30, 10)
    ang = [evaluate_candidate(goal, {"particles.layout.count": 3, "particles.material.mu_r": m})["achieved"]
           for m in mus]
    assert np.all(np.diff(ang) > 0) and ang[0] < 2.7 and ang[-1] > 3.3   # the scan brackets the target
    lo, hi = np.interp([2.7, 3.3], ang, mus)         # where the scan says the target is reached
    mu = s["parameters"]["particles.material.mu_r"]
    assert s["converged"] and s["error"] <= 0.3 and s["particles"] == 3
    assert lo - 0.5 <= mu <= hi + 0.5, (mu, lo, hi)   # (0.5: the scan's linear interpolation)
    again = rerun(s["design_file"], 0.06, tmp_path / "re")
    assert again == pytest.approx(s["achieved"], abs=1e-6)


def test_unreachable_target_is_exit_3_with_the_best_found(tmp_path, capsys):
    f = goal_file(tmp_path, target='value = "60 deg"\ntolerance = "0.5 deg"\nat = "20 mT"')
    assert main(["optimize", str(f), "--out", str(tmp_path / "out"), "--workers", "1", "--json"]) == 3
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    assert s["converged"] is False and s["achieved"] < 60 and math.isfinite(s["achieved"])
    assert s["particles"] == 3 and (tmp_path / "out" / "g" / "best_design.toml").is_file()
    assert "no design within the bounds reaches the target" in cap.err


@pytest.mark.parametrize("target, parameters, fragments", [
    ('value = "5 deg"\ntolerance = "0.2 deg"\nat = "150 mT"',
     '"particles.layout.cnt" = { bounds = [2, 3], integer = true }',
     ['parameters."particles.layout.cnt"', "particles.layout.count"]),
    ('value = "5 mm"\ntolerance = "0.2 deg"\nat = "150 mT"',
     '"particles.layout.count" = { bounds = [2, 3], integer = true }', ["goal.target.value", "angle"]),
    ('value = "5 deg"\ntolerance = "0.2 deg"\nat = "150 mm"',
     '"particles.layout.count" = { bounds = [2, 3], integer = true }', ["goal.target.at", "flux density"]),
    ('value = "5 deg"\ntolerance = "0.2 deg"\nat = "150 mT"',
     '"matrix.width" = { bounds = ["0.5 mm", "20 mT"] }', ['parameters."matrix.width".bounds[1]', "length"]),
    ('value = "5 deg"\ntolerance = "0.2 deg"\nat = "150 mT"',
     '"particles.layout.count" = { bounds = [2, 3] }', ['"particles.layout.count".integer', "true"]),
])
def test_bad_goal_is_exit_2_naming_the_entry(tmp_path, capsys, target, parameters, fragments):
    f = goal_file(tmp_path, target=target, parameters=parameters)
    assert main(["optimize", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("magflex: error: goal file entry"), err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("output, fragments", [
    ("body_lengths_per_cycle", ["not supported yet", "simulate"]),
    ("speed", ["an output of `simulate`", "design file with [matrix]", "bending_angle"]),
    ("grip_force", ["an output of `robot`", "design file with [matrix]", "bending_angle"]),
])
def test_unsupported_target_output_is_exit_2(tmp_path, capsys, output, fragments):
    f = goal_file(tmp_path)
    f.write_text(f.read_text().replace('output = "bending_angle"', f'output = "{output}"'))
    assert main(["optimize", str(f)]) == 2
    err = capsys.readouterr().err
    assert "goal.target.output" in err, err
    for frag in fragments:
        assert frag in err, (frag, err)


def test_example_goal_loads():
    from pathlib import Path

    g = load_goal(Path(__file__).resolve().parents[1] / "examples" / "optimize_bending.toml")
    assert g.minimize == "field" and g.target == 20.0 and g.at == pytest.approx(0.1)


def optimize_cli(args, env_extra=None):
    return magflex_cli("optimize", args, env_extra)


def test_killed_optimisation_resumes_evaluating_only_the_missing_candidates(tmp_path):
    import json

    f = goal_file(tmp_path, minimize="particles", target='value = "5 deg"\ntolerance = "1 deg"\nat = "80 mT"')
    out = tmp_path / "out"
    args = [f, "--out", out, "--workers", "1", "--json"]
    killed = optimize_cli(args, {"MAGFLEX_KILL_AT": "optimize:1"})      # after the first journal line
    assert killed.returncode == -9, killed.stderr
    journal = (out / "g" / "candidates.jsonl").read_text().splitlines()
    assert len(journal) == 1 and not (out / "g" / "summary.json").exists()
    again = optimize_cli(args)
    assert again.returncode in (0, 3), again.stderr
    s = json.loads(again.stdout)
    assert s["candidates"] == 2 and s["candidates_reused"] == 1
    assert len((out / "g" / "candidates.jsonl").read_text().splitlines()) == 2
    # the same answer as a run from scratch (--restart evaluates both again)
    fresh = optimize_cli(args + ["--restart"])
    t = json.loads(fresh.stdout)
    assert t["candidates_reused"] == 0 and t["particles"] == s["particles"]
    assert t["achieved"] == s["achieved"] and t["field_T"] == s["field_T"]
    # a changed goal does not reuse the journal's candidates
    f.write_text(f.read_text().replace('at = "80 mT"', 'at = "90 mT"'))
    u = json.loads(optimize_cli(args).stdout)
    assert u["candidates_reused"] == 0
