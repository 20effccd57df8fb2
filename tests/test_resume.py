"""Resume that always works: a complete run is reused, a run killed with SIGKILL at any
stage (calibration, tracing, load control, writing outputs) resumes and gives the same
steps as an uninterrupted run (to 1e-8 relative), for the rod and the 2D FEM; truncated,
foreign and unwritable output is handled with a clear message."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from magflex.cli import main

from conftest import magflex_cli, small_rod_design

EXAMPLES = Path(__file__).resolve().parents[1] / "src" / "magflex" / "examples"

SMALL_ROD = small_rod_design()

CASES = {   # name -> (design file, extra CLI arguments, output sub-folder)
    "rod": (None, [], "small"),
    "fem2d": (EXAMPLES / "bending.toml", ["--model", "fem", "--field", "0:60 mT:6"], "bending"),
}


def run_cli(design, args, out, kill_at=None):
    # no disk cache: a run killed at its calibration must compute it (not read the
    # reference run's), and each run starts as a fresh machine would
    env = {"MAGFLEX_CACHE_DIR": "off", **({"MAGFLEX_KILL_AT": kill_at} if kill_at else {})}
    return magflex_cli("deform", [design, *args, "--out", out, "--json"], env, timeout=600)


def design_of(case, tmp):
    design, args, sub = CASES[case]
    if design is None:
        design = tmp / "small.toml"
        design.write_text(SMALL_ROD)
    return design, args, sub


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Uninterrupted runs (one per case), computed on demand."""
    cache = {}

    def get(case):
        if case not in cache:
            tmp = tmp_path_factory.mktemp(f"ref-{case}")
            design, args, _ = design_of(case, tmp)
            r = run_cli(design, args, tmp / "out")
            assert r.returncode == 0, r.stderr
            cache[case] = json.loads(r.stdout)
        return cache[case]
    return get


def assert_same_steps(a, b, rtol=1e-8):
    """Same reported states: fields, flags, length change, bending angle, particle
    displacements (relative to the largest displacement of the sweep)."""
    for branch in ("steps", "unloading"):
        A, B = a[branch], b[branch]
        assert [s["B"] for s in A] == [s["B"] for s in B]
        assert [s["converged"] for s in A] == [s["converged"] for s in B]
        assert [s["stable"] for s in A] == [s["stable"] for s in B]
        for key in ("length_change", "bending_angle"):
            x = np.array([s[key] for s in A], float)
            y = np.array([s[key] for s in B], float)
            np.testing.assert_allclose(y, x, rtol=rtol, atol=rtol * np.abs(x).max())
        P = np.array([s["particle_positions"] for s in A])
        Q = np.array([s["particle_positions"] for s in B])
        disp = np.abs(P - P[0]).max()
        assert np.abs(P - Q).max() <= rtol * disp


STAGES = {"rod": ["calibration", "trace:3", "step:3", "outputs", "complete"],
          "fem2d": ["trace:3", "step:3", "outputs", "complete"]}


@pytest.mark.parametrize("case, stage", [(c, s) for c, ss in STAGES.items() for s in ss])
def test_killed_run_resumes_to_the_same_steps(case, stage, tmp_path, reference):
    ref = reference(case)
    design, args, sub = design_of(case, tmp_path)
    out = tmp_path / "out"
    killed = run_cli(design, args, out, kill_at=stage)
    assert killed.returncode == -9, (killed.returncode, killed.stderr[-2000:])   # SIGKILL
    resumed = run_cli(design, args, out)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    res = json.loads(resumed.stdout)
    assert_same_steps(ref, res)
    if stage.startswith(("trace", "step")):
        assert "resuming from" in resumed.stderr
    # and once more: the complete run is reused as it is
    again = run_cli(design, args, out)
    assert again.returncode == 0
    assert json.loads(again.stdout)["resumed"].startswith("complete run reused")
    assert_same_steps(res, json.loads(again.stdout), rtol=0)
    assert json.loads((out / sub / "run.json").read_text())["complete"] is True


def run_inproc(design, out, capsys, *args):
    rc = main(["deform", str(design), *args, "--out", str(out), "--json"])
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def test_complete_run_is_reused_without_computing(tmp_path, capsys, monkeypatch):
    design = tmp_path / "small.toml"
    design.write_text(SMALL_ROD)
    rc, first, _ = run_inproc(design, tmp_path, capsys)
    assert rc == 0 and first["resumed"] is None
    import magflex.deform as deform

    def must_not_run(*a, **k):
        raise AssertionError("a complete run must not be recomputed")

    monkeypatch.setattr(deform, "_run", must_not_run)
    rc, again, err = run_inproc(design, tmp_path, capsys)
    assert rc == 0 and again["resumed"].startswith("complete run reused")
    assert_same_steps(first, again, rtol=0)
    assert "returned without computing" in err


def test_truncated_journal_line_is_dropped_and_the_run_resumes(tmp_path, capsys):
    design = tmp_path / "small.toml"
    design.write_text(SMALL_ROD)
    rc, first, _ = run_inproc(design, tmp_path, capsys)
    folder = tmp_path / "small"
    run = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps(dict(run, complete=False)))
    text = (folder / "journal.jsonl").read_text()
    lines = text.splitlines()
    cut = "\n".join(lines[:8]) + "\n" + lines[8][: len(lines[8]) // 2]    # a write cut by a kill
    (folder / "journal.jsonl").write_text(cut)
    rc, again, err = run_inproc(design, tmp_path, capsys)
    assert rc == 0
    assert "dropped a truncated last line" in err and "resuming from 7 journal records" in err
    assert_same_steps(first, again)


def test_a_run_of_another_design_is_not_resumed(tmp_path, capsys):
    design = tmp_path / "small.toml"
    design.write_text(SMALL_ROD)
    rc, first, _ = run_inproc(design, tmp_path, capsys)
    design.write_text(SMALL_ROD.replace('gap = "1.0 R"', 'gap = "1.2 R"'))
    rc, other, err = run_inproc(design, tmp_path, capsys)
    assert rc == 0 and "holds a run of another design" in err and "starting afresh" in err
    assert other["resumed"] is None
    # a larger gap: less compression at the same field
    assert abs(other["steps"][-1]["length_change"]) < abs(first["steps"][-1]["length_change"])


def test_foreign_journal_is_refused_with_exit_2(tmp_path, capsys):
    design = tmp_path / "small.toml"
    design.write_text(SMALL_ROD)
    rc, first, _ = run_inproc(design, tmp_path, capsys)
    folder = tmp_path / "small"
    run = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps(dict(run, complete=False)))
    (folder / "journal.jsonl").write_text("this is not\na journal\n")
    rc, out, err = run_inproc(design, tmp_path, capsys)
    assert rc == 2 and "journal.jsonl" in err and "line 1 is not JSON" in err


def test_output_folder_that_is_a_file_is_exit_2(tmp_path, capsys):
    f = tmp_path / "out"
    f.write_text("a file")
    rc, out, err = run_inproc(EXAMPLES / "compression.toml", f, capsys, "--field", "0:10 mT:2")
    assert rc == 2 and "must be a folder" in err
    rc, out, err = run_inproc(EXAMPLES / "compression.toml", f / "deeper", capsys, "--field", "0:10 mT:2")
    assert rc == 2 and "is a file" in err
    assert f.read_text() == "a file"                       # nothing lost


def test_unwritable_output_folder_is_exit_2(capsys):
    # /proc accepts no new folders or files (also for root, whom file modes do not stop)
    rc, out, err = run_inproc(EXAMPLES / "compression.toml", "/proc/1", capsys, "--field", "0:10 mT:2")
    assert rc == 2 and "/proc/1" in err


def test_missing_optional_dependency_is_exit_2_and_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['ngsolve'] = None; from magflex.cli import main; "
            f"sys.exit(main(['deform', {str(EXAMPLES / 'bending.toml')!r}, '--model', 'fem', "
            f"'--field', '0:10 mT:2', '--out', {str(tmp_path)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert 'pip install "magflex[fem]"' in r.stderr and "Traceback" not in r.stderr
