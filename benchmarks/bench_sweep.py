"""`magflex sweep` on a local Dask cluster: a 1000-point rod study (the tests' 3-sphere free
strip, 10 surface gaps x 100 fields, `deform` length change at each point's field), its
throughput with 1 and 2 worker processes, and a run killed with SIGKILL half-way and
resumed (what was recomputed).  `error` is the largest relative difference of the study's
values from direct `magflex.deform.run` calls at 3 of its points; `memory` the peak RSS of
the largest process of the run (the CLI or a worker).  Each case starts with an empty
calibration disk cache of its own (its workers compute the 10 rod calibrations as a first
run does, and share them through the cache).

Run: .venv/bin/python benchmarks/bench_sweep.py [--quick]   (--quick: 2 gaps x 10 fields)
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _table import table  # noqa: E402
from conftest import small_rod_design  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--quick", action="store_true", help="2 gaps x 10 fields (20 points)")
args = ap.parse_args()
N_GAP, N_FIELD = (2, 10) if args.quick else (10, 100)
TOTAL = N_GAP * N_FIELD

STUDY = f"""[study]
name = "bench"
design = "small.toml"
[parameters]
"particles.layout.gap" = {{ start = "0.8 R", stop = "1.6 R", num = {N_GAP} }}
"field.B" = {{ start = "10 mT", stop = "150 mT", num = {N_FIELD} }}
[[measure]]
command = "deform"
output = "length_change"
"""


def sweep(study, out, *extra, kill=None):
    env = dict(os.environ, MPLBACKEND="Agg", MAGFLEX_CACHE_DIR=str(Path(out).parent / f"cache-{Path(out).name}"))
    env.pop("MAGFLEX_KILL_AT", None)
    if kill:
        env["MAGFLEX_KILL_AT"] = kill
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    r = subprocess.run([sys.executable, "-m", "magflex.cli", "sweep", str(study), "--out", str(out), "--json",
                        *extra], capture_output=True, text=True, env=env)
    mem = max(before, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
    return time.perf_counter() - t, r, mem


def values(out):
    import xarray as xr

    return xr.open_zarr(str(out / "bench" / "study.zarr"), consolidated=False).load()


def error_vs_direct(ds, tmp):
    import magflex as mf
    from magflex.study.keypaths import with_values

    import tomllib
    raw = tomllib.loads((tmp / "small.toml").read_text())
    worst = 0.0
    for i, j in ((0, 0), (N_GAP - 1, N_FIELD // 2), (N_GAP // 2, N_FIELD - 1)):
        gap, B = float(ds["gap"].values[i]), float(ds["field_B"].values[j])
        d = mf.design.designfile.design_from_dict(
            with_values(raw, {"particles.layout.gap": f"{gap!r} R", "field.B": B}), base=tmp)
        _, s = mf.deform.run(d, [B], out=tmp / f"direct-{i}-{j}", progress=False, vtu=False, plot=False)
        ref = s["steps"][0]["length_change"]
        worst = max(worst, abs(float(ds["length_change"].values[i, j]) - ref) / abs(ref))
    return worst


rows = []
load0 = os.getloadavg()
with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    (tmp / "small.toml").write_text(small_rod_design())
    study = tmp / "bench.toml"
    study.write_text(STUDY)
    for w in (1, 2):
        t, r, mem = sweep(study, tmp / f"w{w}", "--workers", str(w))
        s = json.loads(r.stdout)
        err = error_vs_direct(values(tmp / f"w{w}"), tmp)
        rows.append({"case": f"{TOTAL}-point rod sweep", "method": f"LocalCluster, {w} worker{'s' * (w > 1)}",
                     "time": f"{t:.1f} s", "points/s": f"{s['points_computed'] / t:.2f}",
                     "computed/reused": f"{s['points_computed']}/{s['points_reused']}",
                     "error": f"{err:.1e}", "memory": f"{mem:.0f} MB", "exit": r.returncode})
    t1, r1, mem1 = sweep(study, tmp / "k", "--workers", "2", kill=f"study:{TOTAL // 2}")
    committed = int(np.sum(values(tmp / "k")["status"].values == 1))
    rows.append({"case": f"killed (SIGKILL) after {TOTAL // 2} commits", "method": "LocalCluster, 2 workers",
                 "time": f"{t1:.1f} s", "points/s": "-", "computed/reused": f"{committed} committed",
                 "error": "-", "memory": f"{mem1:.0f} MB", "exit": r1.returncode})
    t2, r2, mem2 = sweep(study, tmp / "k", "--workers", "2")
    s2 = json.loads(r2.stdout)
    ref = values(tmp / "w2")["length_change"].values
    diff = np.nanmax(np.abs(values(tmp / "k")["length_change"].values - ref) / np.abs(ref))
    rows.append({"case": "resumed", "method": "LocalCluster, 2 workers", "time": f"{t2:.1f} s",
                 "points/s": f"{s2['points_computed'] / t2:.2f}",
                 "computed/reused": f"{s2['points_computed']}/{s2['points_reused']}",
                 "error": f"{diff:.1e} vs uninterrupted", "memory": f"{mem2:.0f} MB", "exit": r2.returncode})
print(f"machine: {os.cpu_count()} cores; load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f}")
table(rows, ["case", "method", "time", "points/s", "computed/reused", "error", "memory", "exit"])
