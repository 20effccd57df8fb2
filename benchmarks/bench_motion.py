"""Robots in time (issue: ten swimmer cycles under 30 s on 2 cores; a 20-point frequency
sweep of the swimmer under 5 minutes; the transporter's 10 mm run; the time per magnetic
solve inside the loop).

Cases (examples/swimmer_motion.toml: rod network, quasi-steady water, floor on, free base;
examples/transporter_motion.toml): the network build with its 3D calibrations, timed apart
(one per process with the disk cache off, as a first run; in-process reuse after);
10 swimmer cycles; 20 periods 0.1..2 s (2 cycles each, two Dask workers); the transporter from its static
grip until its centroid has moved 10 mm (its gradient: --gradient, default 0.1 T/m).
Errors: the swimmer's net displacement after 2 cycles against a run at rtol / 10, relative
to the tails' stroke (the change of the opening); the sweep and transporter rows: the energy
or reference checks live in the tests (no reference here: "-").

Run: .venv/bin/python benchmarks/bench_motion.py [--quick] [--gradient 0.1]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

from magflex.examples import path as example  # noqa: E402
from magflex.robots.designfile import load_robot  # noqa: E402
from magflex.robots.simulate import build_system, run  # noqa: E402
from magflex.robots.timesweeps import sweep_periods  # noqa: E402

rows = []


def row(case, method, t, err, counters=None):
    c = counters or {}
    per = (c.get("magnetic_time_s", 0.0) / c["magnetic_solves"] * 1e3) if c.get("magnetic_solves") else None
    rows.append({"case": case, "method": method, "time_s": f"{t:.1f}", "error": err,
                 "steps": c.get("steps", "-"), "magnetic_ms_per_solve": "-" if per is None else f"{per:.1f}",
                 "memory_MB": f"{rss_mb():.0f}"})


def main():
    # (a function: the sweep's Dask workers are spawned processes, which import this file)
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the sweep and the reference run")
    ap.add_argument("--gradient", type=float, default=0.1, help="the transporter's gradient, T/m")
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="bench_motion_")

    sw = load_robot(example("swimmer_motion"))
    t0 = time.perf_counter()
    build_system(sw)
    row("swimmer network + 3D calibrations", "rod", time.perf_counter() - t0, "-")

    t0 = time.perf_counter()
    s10 = run(sw, cycles=10, out=out, progress=False, animate=False, vtu=False, plot=False)
    t10 = time.perf_counter() - t0
    tr = s10["trajectory"]
    t = np.array([r["t"] for r in tr])
    x = np.array([r["centroid"][0] for r in tr])
    op = np.array([r["opening"] for r in tr])
    P = s10["period"]
    x2 = float(np.interp(2 * P, t, x) - x[0])
    stroke = float(op.max() - op.min())
    err = "-"
    if not args.quick:
        ref_d = load_robot(example("swimmer_motion"))
        ref_d.simulation["rtol"] = sw.simulation["rtol"] / 10
        ref_d.name = "swimmer_ref"
        ref = run(ref_d, cycles=2, out=out, progress=False, animate=False, vtu=False, plot=False)
        err = f"{abs(x2 - ref['net_displacement'][0]) / stroke:.1e} of the stroke"
        print(f"2-cycle net displacement: {x2 * 1e6:.4f} um (rtol {sw.simulation['rtol']:g}), "
              f"{ref['net_displacement'][0] * 1e6:.4f} um (rtol {ref_d.simulation['rtol']:g}); stroke {stroke * 1e6:.2f} um")
    row("swimmer: 10 cycles (2 Hz, water, floor)", "rod + BDF2", t10, err, s10["counters"])
    print(f"10 cycles: net {s10['net_displacement'][0] * 1e6:.3f} um, {s10['speed']['body_lengths_per_cycle']:.3g} "
          f"body lengths per cycle, converged {s10['converged']}")

    if not args.quick:
        periods = np.geomspace(0.1, 2.0, 20)
        t0 = time.perf_counter()
        sp = sweep_periods(sw, periods, out=out, progress=False, workers=2)
        row("swimmer: 20 periods 0.1-2 s, 2 cycles each", "rod + BDF2, 2 Dask workers", time.perf_counter() - t0, "-")
        print("frequency sweep converged:", sp["converged"])

    tp = load_robot(example("transporter_motion"))
    ax = np.array([1.0, 0.0, 0.0])
    tp.robot.program.G = tp.robot.program.G * (args.gradient / float(ax @ tp.robot.program.G @ ax))
    tp.name = "transporter_10mm"
    t0 = time.perf_counter()
    build_system(tp)
    row("transporter network + 3D calibrations", "rod", time.perf_counter() - t0, "-")
    # the duration that moves it 10 mm: a first run, extended once from its speed
    tp.simulation["duration"] = 0.3
    t0 = time.perf_counter()
    s = run(tp, out=out, progress=False, animate=False, vtu=False, plot=False)
    v = (s["transport"] or {}).get("speed_m_per_s") or 0.0
    moved = s["net_displacement"][0]
    if moved < 10e-3 and v > 0:
        tp.simulation["duration"] = 0.3 + (10e-3 - moved) / v
        tp.name = "transporter_10mm_b"
        t0 = time.perf_counter()             # the row times this run alone
        s = run(tp, out=out, progress=False, animate=False, vtu=False, plot=False)
    row(f"transporter: {s['net_displacement'][0] * 1e3:.1f} mm at {args.gradient:g} T/m "
        f"(held {s['transport']['held_at_end']})", "rod + BDF2", time.perf_counter() - t0, "-", s["counters"])
    table(rows, ["case", "method", "time_s", "error", "steps", "magnetic_ms_per_solve", "memory_MB"])


if __name__ == "__main__":
    main()
