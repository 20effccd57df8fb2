"""Resume costs of `magflex deform` (issue: "resume of a finished 26-field sweep under 1 s plus
start-up"): an uninterrupted run, a re-run of the complete run (reused, nothing computed), a
run killed (SIGKILL) while tracing and resumed, and the agreement of the resumed steps with
the uninterrupted ones.  ``startup_s`` is the time of `magflex --help` (Python + imports).

Run: .venv/bin/python benchmarks/bench_resume.py [--example compression] [--model rod]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import table  # noqa: E402

EX = Path(__file__).resolve().parents[1] / "src" / "magflex" / "examples"
ap = argparse.ArgumentParser()
ap.add_argument("--example", default="compression")
ap.add_argument("--model", default="rod")
args = ap.parse_args()


def run(out, *extra, kill=None):
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("MAGFLEX_KILL_AT", None)
    if kill:
        env["MAGFLEX_KILL_AT"] = kill
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "magflex.cli", "deform", str(EX / f"{args.example}.toml"),
                        "--model", args.model, "--out", str(out), "--json", *extra],
                       capture_output=True, text=True, env=env)
    return time.perf_counter() - t, r


def steps(r):
    s = json.loads(r.stdout)
    return np.array([[x["length_change"] or 0.0, x["bending_angle"] or 0.0] for x in s["steps"]])


t0 = time.perf_counter()
subprocess.run([sys.executable, "-m", "magflex.cli", "--help"], capture_output=True)
startup = time.perf_counter() - t0
rows = []
with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    t_full, full = run(tmp / "a")
    rows.append({"case": "uninterrupted run", "time_s": f"{t_full:.2f}", "exit": full.returncode,
                 "max_rel_diff": "-"})
    t_again, again = run(tmp / "a")
    rows.append({"case": "re-run of the complete run", "time_s": f"{t_again:.2f}", "exit": again.returncode,
                 "max_rel_diff": f"{np.abs(steps(again) - steps(full)).max() / np.abs(steps(full)).max():.1e}"})
    t_kill, killed = run(tmp / "b", kill="trace:8")
    t_res, res = run(tmp / "b")
    d = np.abs(steps(res) - steps(full)).max() / np.abs(steps(full)).max()
    rows.append({"case": "killed at the 8th traced state", "time_s": f"{t_kill:.2f}",
                 "exit": killed.returncode, "max_rel_diff": "-"})
    rows.append({"case": "resumed", "time_s": f"{t_res:.2f}", "exit": res.returncode,
                 "max_rel_diff": f"{d:.1e}"})
print(f"{args.example} ({args.model}), 26 fields; start-up (magflex --help) {startup:.2f} s")
table(rows, ["case", "time_s", "exit", "max_rel_diff"])
