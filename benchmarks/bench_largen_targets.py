"""Issue 11's speed targets for many spheres and for the small cases, in one run, beside the
figures the issue started from.

Runs ``bench_multipole_largen.py`` (small cases, clouds up to N = 3000) and
``bench_dipole_largen.py --full`` (point dipoles up to 10^6), prints both tables, then one
table of the targets: what the issue measured before the work, the target, the figure now
and whether it is met.  The dipole targets are read at rtol 1e-4 (the tolerance of the
multipole target) and also shown at the default rtol 1e-6.  Takes ~12 minutes on 2 cores.

Usage: python benchmarks/bench_largen_targets.py
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from _table import table

HERE = Path(__file__).parent


def run(args):
    cp = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, cwd=HERE)
    print("\n".join(line for line in cp.stdout.splitlines() if not line.startswith('{"rows"')))
    if cp.returncode != 0:
        sys.exit(f"{args[0]} failed:\n{cp.stderr}")
    return cp.stdout.splitlines()


def main():
    mp = json.loads(run([HERE / "bench_multipole_largen.py", "--json"])[-1])["rows"]
    dp = [json.loads(line) for line in run([HERE / "bench_dipole_largen.py", "--full"])
          if line.startswith("{")]

    def small(case):
        return next(r["cpu_s"] for r in mp if r["case"] == case)

    def cloud(case):
        return next(r["wall_s"] for r in mp if r["case"] == case and "truncated" in r["method"])

    def dipole(n, rtol):
        return next(d for d in dp if d["N"] == n and d["operator"] == "fmm" and d["rtol"] == rtol)

    rows = []

    def add(name, before, target, now, met):
        rows.append({"target": name, "issue's figure before": before, "target value": target,
                     "now": now, "met": "-" if met is None else "yes" if met else "NO"})

    t = small("2 spheres gap 0.2R, mu_r 1000")
    add("two spheres, gap 0.2R, rtol 1e-6 (CPU, median)", "4.5 ms", "1 ms", f"{t * 1e3:.2f} ms", t < 1e-3)
    t = small("Fig. 9 row of 4, gap 0.2R, mu_r 1000")
    add("Fig. 9 row, rtol 1e-6 (CPU, median)", "9 ms", "3 ms", f"{t * 1e3:.2f} ms", t < 3e-3)
    t = cloud("cloud N=1000")
    add("multipole N = 1000, rtol 1e-4", "18 s at N = 100, 190 s at 300 (N^2)", "10 s",
        f"{t:.1f} s", t < 10)
    for n, target, lim in ((100000, "10 s", 10), (1000000, "3 min, 8 GB", 180)):
        d = dipole(n, 1e-4)
        add(f"dipole N = {n:.0e}, rtol 1e-4", "dense: 2.3 s at N = 1e4", target,
            f"{d['time']:.1f} s, {d['rss'] / 1024:.2f} GB", d["time"] < lim and d["rss"] < 8192)
    d = dipole(100000, 1e-6)
    add("dipole N = 1e5, default rtol 1e-6 (for reference)", "-", "-", f"{d['time']:.1f} s", None)
    print()
    table(rows, ["target", "issue's figure before", "target value", "now", "met"])


if __name__ == "__main__":
    main()
