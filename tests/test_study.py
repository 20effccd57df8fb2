"""`magflex sweep` (magflex.study): values equal the direct commands, resume after SIGKILL
recomputes only the missing points, failing points are recorded (exit 3), bad input is a
clear error (exit 2), LHS stays within bounds and is reproducible."""
import json
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
pytest.importorskip("xarray")
pytest.importorskip("zarr")

import magflex as mf                                  # noqa: E402
from magflex.cli import main                          # noqa: E402
from magflex.study import load_study, run_study       # noqa: E402
from magflex.study.store import StudyStore            # noqa: E402
from magflex.study.points import points               # noqa: E402

from conftest import magflex_cli, small_rod_design    # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "src" / "magflex" / "examples"


@pytest.fixture(scope="module")
def client():
    """An in-process Dask client (one worker, one thread): no process start-up per test."""
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                            dashboard_address=":0") as c:   # a free port: no clash with -n 2
        yield c


def write(tmp, name, text):
    f = tmp / name
    f.write_text(text)
    return f


def study_file(tmp, parameters, measures, name="s", design="small.toml", head=""):
    write(tmp, "small.toml", small_rod_design())
    return write(tmp, f"{name}.toml", f'[study]\nname = "{name}"\ndesign = "{design}"\n{head}\n'
                 f"[parameters]\n{parameters}\n{measures}")


FORCES = '[[measure]]\ncommand = "forces"\noutput = "force_x"\nparticle = 0\nat = ["40 mT", "80 mT"]\n'


def cli(args, env_extra=None, timeout=300):
    return magflex_cli("sweep", args, env_extra, timeout)


# -- values ----------------------------------------------------------------------------
def test_forces_sweep_equals_direct_solves(tmp_path, client):
    f = study_file(tmp_path, '"particles.layout.gap" = ["0.5 R", "1 R", "2 R"]\n', FORCES +
                   '[[measure]]\ncommand = "forces"\noutput = "torque_z"\n')
    s = run_study(f, out=tmp_path / "out", client=client, plots=False)
    assert s["converged"] and s["points_total"] == 3 and s["points_computed"] == 3
    ds = StudyStore(tmp_path / "out" / "s", load_study(f), points(load_study(f))).dataset()
    assert ds["force_x"].attrs["units"] == "N" and ds["B"].attrs["units"] == "T"
    assert ds["gap"].attrs["units"] == "R" and ds["gap"].attrs["key_path"] == "particles.layout.gap"
    for gap in (0.5, 1.0, 2.0):
        p = mf.Particles.row(3, gap=f"{gap} R", radius="180 um", material="iron")
        for B in (0.04, 0.08):
            ref = mf.solve_magnetics(p, mf.UniformField(B, direction=[1, 0, 0])).forces[0, 0]
            got = float(ds["force_x"].sel(gap=gap, B=B))
            assert ref > 0 and got == pytest.approx(ref, rel=1e-12)
        # torque_z without `at`: at the design's own field (150 mT along the row: ~0)
        ref = mf.solve_magnetics(p, mf.UniformField(0.15, direction=[1, 0, 0])).torque[2]
        assert float(ds["torque_z"].sel(gap=gap)) == pytest.approx(ref, abs=1e-20)


def test_deform_sweep_equals_direct_deform(tmp_path, client):
    f = study_file(tmp_path, '"field.B" = ["60 mT", "120 mT"]\n',
                   '[[measure]]\ncommand = "deform"\noutput = "length_change"\n'
                   '[[measure]]\ncommand = "deform"\noutput = "min_gap"\n')
    s = run_study(f, out=tmp_path / "out", client=client)
    assert s["converged"] and s["points_computed"] == 2
    rows = (tmp_path / "out" / "s" / "study.csv").read_text().splitlines()
    assert rows[0].split(",")[:1] == ["field_B_T"] and "length_change_m" in rows[0]
    assert len(rows) == 3 and (tmp_path / "out" / "s" / "plots" / "length_change_lines.png").stat().st_size > 5000
    d = mf.load_design(tmp_path / "small.toml")
    for k, B in enumerate((0.06, 0.12)):
        _, ref = mf.deform.run(d, [B], out=tmp_path / f"direct{k}", vtu=False, plot=False, progress=False)
        st = ref["steps"][0]
        assert st["converged"] and st["length_change"] < -1e-7
        head, row = rows[0].split(","), rows[1 + k].split(",")
        assert float(row[0]) == B
        assert float(row[head.index("length_change_m")]) == pytest.approx(st["length_change"], rel=1e-10)
        assert float(row[head.index("min_gap_m")]) == pytest.approx(st["min_gap"], rel=1e-10)


# -- resume ----------------------------------------------------------------------------
def test_resume_after_sigkill_recomputes_only_the_missing_points(tmp_path):
    f = study_file(tmp_path, '"field.B" = { start = "20 mT", stop = "150 mT", num = 8 }\n',
                   '[[measure]]\ncommand = "deform"\noutput = "length_change"\n')
    out = tmp_path / "out"
    killed = cli([f, "--out", out, "--workers", "1", "--json"], {"MAGFLEX_KILL_AT": "study:2"})
    assert killed.returncode == -9, killed.stderr[-2000:]      # SIGKILL after 2 committed points
    study = load_study(f)
    before = StudyStore(out / "s", study, points(study)).dataset()
    done = np.flatnonzero(before["status"].values == 1)
    assert 2 <= done.size < 8
    again = cli([f, "--out", out, "--workers", "1", "--json"])
    assert again.returncode == 0, again.stderr[-2000:]
    s = json.loads(again.stdout)
    assert (s["points_reused"], s["points_computed"], s["points_total"]) == (done.size, 8 - done.size, 8)
    after = StudyStore(out / "s", study, points(study)).dataset()
    assert np.all(after["status"].values == 1) and np.all(after["length_change"].values < 0)
    np.testing.assert_array_equal(after["length_change"].values[done], before["length_change"].values[done])
    s2 = cli([f, "--out", out, "--workers", "1", "--json"])
    assert s2.returncode == 0 and json.loads(s2.stdout)["points_computed"] == 0


# -- failures --------------------------------------------------------------------------
def test_failing_point_is_recorded_and_not_retried(tmp_path, client, capsys):
    # gap 4 R puts the row (2.52 mm) outside the 2.2 mm strip: that point's design is invalid
    f = study_file(tmp_path, '"particles.layout.gap" = ["1 R", "4 R"]\n', FORCES)
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1", "--json"]) == 3
    s = json.loads(capsys.readouterr().out)
    assert (s["converged"], s["points_failed"], s["points_computed"]) == (False, 1, 2)
    bad = s["failed"][0]
    assert bad["status"] == "failed" and bad["gap"] == 4.0 and "DesignFileError" in bad["message"]
    ds = StudyStore(out / "s", load_study(f), points(load_study(f))).dataset()
    assert list(ds["status"].values) == [1, 3] and "strip" in str(ds["message"].values[1])
    assert np.all(np.isnan(ds["force_x"].values[1])) and np.all(np.isfinite(ds["force_x"].values[0]))
    s = run_study(f, out=out, client=client, plots=False)
    assert (s["points_computed"], s["points_failed"]) == (0, 1)
    s = run_study(f, out=out, client=client, plots=False, retry_failed=True)
    assert (s["points_computed"], s["points_failed"]) == (1, 1)
    # another study in the same folder: a fresh store, the old one kept aside
    f.write_text(f.read_text().replace('"4 R"]', '"2 R"]'))
    s = run_study(f, out=out, client=client, plots=False)
    assert (s["points_computed"], s["points_failed"]) == (2, 0) and "another study" in s["notes"][0]
    assert any(p.name.startswith("superseded-") for p in (out / "s").iterdir())


# -- bad input -------------------------------------------------------------------------
@pytest.mark.parametrize("parameters, measures, fragments", [
    ('"particles.layout.gapp" = ["1 R"]\n', FORCES,
     ["parameters.\"particles.layout.gapp\"", "nearest valid keys: particles.layout.gap"]),
    ('"matrix.width" = { start = "20 mT", stop = "0.8 mm", num = 3 }\n', FORCES,
     ["parameters.\"matrix.width\".start", "length", '"20 mT"', "magnetic flux density"]),
    ('"matrix.width" = ["0.6 mm"]\n', '[[measure]]\ncommand = "deform"\noutput = "bend_angle"\n',
     ["measure[0].output", "bending_angle", '"bend_angle"']),
    ('"matrix.width" = ["0.6 mm"]\n', '[[measure]]\ncommand = "robot"\noutput = "opening"\n',
     ["measure[0].command", '"robot"']),
    ('"field.direction" = [1]\n', FORCES, ["parameters.\"field.direction\"", "scalar"]),
])
def test_bad_study_is_exit_2_naming_the_entry(tmp_path, capsys, parameters, measures, fragments):
    f = study_file(tmp_path, parameters, measures)
    assert main(["sweep", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("magflex: error: study file entry"), err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert not (tmp_path / "out").exists()


def test_unreachable_scheduler_is_exit_2(tmp_path, capsys):
    f = study_file(tmp_path, '"particles.layout.gap" = ["1 R"]\n', FORCES)
    t = time.perf_counter()
    assert main(["sweep", str(f), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert time.perf_counter() - t < 30
    err = capsys.readouterr().err
    assert "Input --scheduler must be the address of a running Dask scheduler" in err
    assert "tcp://127.0.0.1:1" in err


# -- LHS -------------------------------------------------------------------------------
def test_lhs_within_bounds_and_reproducible(tmp_path, client):
    params = ('"particles.layout.gap" = { bounds = ["0.5 R", "2 R"] }\n'
              '"field.B" = { bounds = ["20 mT", "120 mT"] }\n')
    meas = '[[measure]]\ncommand = "forces"\noutput = "force"\n'
    a = load_study(study_file(tmp_path, params, meas, name="a", head="lhs = { samples = 8, seed = 7 }"))
    b = load_study(study_file(tmp_path, params, meas, name="b", head="lhs = { samples = 8, seed = 7 }"))
    c = load_study(study_file(tmp_path, params, meas, name="c", head="lhs = { samples = 8, seed = 8 }"))
    s = run_study(a, out=tmp_path / "out", client=client)
    assert s["converged"] and s["points_total"] == 8
    ds = StudyStore(tmp_path / "out" / "a", a, points(a)).dataset()
    gap, B = ds["gap"].values, ds["field_B"].values
    assert ds["gap"].dims == ("point",) and ds["field_B"].attrs["units"] == "T"
    assert np.all((gap >= 0.5) & (gap <= 2.0)) and np.all((B >= 0.02) & (B <= 0.12))
    # one sample in each of the 8 strata of each parameter (Latin hypercube)
    assert sorted(np.floor((gap - 0.5) / 1.5 * 8).astype(int)) == list(range(8))
    assert sorted(np.floor((B - 0.02) / 0.1 * 8).astype(int)) == list(range(8))
    ref = [pt.coords for pt in points(b)]
    assert [pt.coords for pt in points(a)] == ref and [pt.coords for pt in points(c)] != ref
    for k in (0, 5):
        p = mf.Particles.row(3, gap=f"{float(gap[k])!r} R", radius="180 um", material="iron")
        F = mf.solve_magnetics(p, mf.UniformField(B[k], direction=[1, 0, 0])).forces[-1]
        assert float(ds["force"].values[k]) == pytest.approx(np.linalg.norm(F), rel=1e-12)
    assert (tmp_path / "out" / "a" / "plots" / "force_lhs.png").stat().st_size > 5000


def test_example_study_loads_with_twenty_points():
    s = load_study(EXAMPLES / "study.toml")
    assert len(points(s)) >= 20 and s.design_path.name == "bending.toml"


# -- robot and simulate measures --------------------------------------------------------
GRIPPER = """name = "g"
[robot]
template = "gripper"
field = "0:60 mT:4"
local_compliance = "stokes"
joints = "rigid"
[robot.parameters]
n_elements = 24
jaw_length = "3 mm"
[program]
B = "60 mT"
direction = [1, 0, 0]
"""


def test_robot_sweep_equals_direct_robot_runs(tmp_path, client):
    """A `robot` study over the gripper's arm length: the opening at two fields equals the
    direct `magflex robot` sweep's (the study runs one traced sweep through the fields)."""
    from magflex.robots.designfile import load_robot
    from magflex.robots.sweep import run as robot_run

    write(tmp_path, "g.toml", GRIPPER)
    f = write(tmp_path, "rs.toml", '[study]\nname = "rs"\ndesign = "g.toml"\n[parameters]\n'
              '"robot.parameters.jaw_length" = ["2.5 mm", "3 mm"]\n'
              '[[measure]]\ncommand = "robot"\noutput = "opening"\nat = ["30 mT", "60 mT"]\n')
    s = run_study(f, out=tmp_path / "out", client=client, plots=False)
    assert s["converged"] and s["points_computed"] == 2
    st = load_study(f)
    ds = StudyStore(tmp_path / "out" / "rs", st, points(st)).dataset()
    assert ds["opening"].attrs["units"] == "m"
    for L in (2.5e-3, 3e-3):
        text = GRIPPER.replace('jaw_length = "3 mm"', f'jaw_length = "{L * 1e3:g} mm"')
        d = load_robot(write(tmp_path, f"g{L * 1e3:g}.toml", text))
        _, ref = robot_run(d, np.array([0.03, 0.06]), out=tmp_path / f"direct{L}", progress=False,
                           vtu=False, plot=False)
        for B, step in zip((0.03, 0.06), ref["steps"]):
            assert step["converged"]
            got = float(ds["opening"].sel(jaw_length=L, B=B))
            assert got == pytest.approx(step["opening"], rel=1e-10)
    # the jaws close more with the field, and a longer arm opens wider at rest and closes more
    op = ds["opening"]
    assert float(op.sel(jaw_length=3e-3, B=0.06)) < float(op.sel(jaw_length=3e-3, B=0.03))


def test_simulate_sweep_equals_direct_simulate_runs(tmp_path, client):
    """A `simulate` study over the program's period: the net displacement, the speed and the
    opening at a time equal the direct runs', and speed = net displacement / duration."""
    from conftest import simple_swimmer_toml
    from magflex.robots.designfile import load_robot
    from magflex.robots.simulate import run as sim_run

    text = simple_swimmer_toml("sw", program='waveform = "square"\nB = "100 mT"\ndirection = [1, 0, 0]\n'
                               'period = "0.2 s"\nrise_time = "0.02 s"',
                               fluid='model = "stokes"', environment="floor = true",
                               simulation="cycles = 1\nframes_per_cycle = 6")
    write(tmp_path, "sw.toml", text)
    f = write(tmp_path, "ss.toml", '[study]\nname = "ss"\ndesign = "sw.toml"\n'
              '[parameters]\n"program.period" = ["0.2 s", "0.3 s"]\n'
              '[[measure]]\ncommand = "simulate"\noutput = "net_displacement_x"\n'
              '[[measure]]\ncommand = "simulate"\noutput = "speed"\n'
              '[[measure]]\ncommand = "simulate"\noutput = "opening"\nat = ["0.05 s", "0.1 s"]\n')
    s = run_study(f, out=tmp_path / "out", client=client, plots=False)
    assert s["converged"] and s["points_computed"] == 2, s
    st = load_study(f)
    ds = StudyStore(tmp_path / "out" / "ss", st, points(st)).dataset()
    assert ds["speed"].attrs["units"] == "m/s" and ds["net_displacement_x"].attrs["units"] == "m"
    for P in (0.2, 0.3):
        d = load_robot(write(tmp_path, f"sw{P:g}.toml", text.replace('period = "0.2 s"', f'period = "{P} s"')))
        ref = sim_run(d, out=tmp_path / f"direct{P:g}", progress=False, resume=False, animate=False,
                      vtu=False, plot=False)
        assert ref["converged"]
        dx = float(ds["net_displacement_x"].sel(period=P))
        assert dx == pytest.approx(ref["net_displacement"][0], rel=1e-9, abs=1e-15)
        assert float(ds["speed"].sel(period=P)) == pytest.approx(dx / P, rel=1e-9, abs=1e-15)
        t = np.array([r["t"] for r in ref["trajectory"]])
        o = np.array([r["opening"] for r in ref["trajectory"]])
        for tt in (0.05, 0.1):
            assert float(ds["opening"].sel(period=P, t=tt)) == pytest.approx(np.interp(tt, t, o), rel=1e-9)


def _trim_threshold():
    import os

    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_local_workers_keep_glibc_malloc_defaults_and_the_users_own_setting(monkeypatch):
    # Dask's default MALLOC_TRIM_THRESHOLD_=65536 made every array above 128 KB an mmap:
    # a robot's run 1.4-1.9x slower in a worker (magflex.study.run.WORKER_CONFIG)
    from magflex.study.run import dask_client

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with dask_client(workers=1) as c:
        assert c.submit(_trim_threshold, pure=False).result() is None
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    with dask_client(workers=1) as c:
        assert c.submit(_trim_threshold, pure=False).result() == "131072"
