"""Multipole solver speed: the small cases called inside coupled solves, and large clouds
with the truncated pair operator (interactions="truncated", magflex.magnetics.largen).

Cases
* two iron spheres (linear mu_r 1000, and the saturating preset "iron") at gap 0.2R,
  100 mT along the axis, rtol 1e-6 -- target < 1 ms;
* the Fig. 9 row: four spheres along x, gap 0.2R, 100 mT along x, rtol 1e-6 -- target < 3 ms;
* random clouds (random sequential addition in a cube, volume fraction 0.1, surface gaps
  >= 0.5R, saturating iron, 100 mT along (1, 0.3, 0.5)) at rtol 1e-4: N = 100 exact and
  truncated, N = 300 exact and truncated, N = 1000 truncated -- target < 10 s; N = 3000
  truncated with the far field by FMM3D (the default above FAR_DENSE_BYTES) and dense.

Errors: largest per-sphere force error over the largest force, against
* small cases: the same solver at rtol 1e-10;
* N = 100: the exact operator at rtol 1e-6;
* N = 300: the exact operator at rtol 1e-4 (the exact rtol 1e-6 solve takes too long here);
* N = 1000: the truncated operator at rtol 1e-6 (no exact solve is feasible);
* N = 3000: the same solve with the dense far field (isolates the FMM's error).

Times: small cases the median of 5 warm runs (wall) with the median and best CPU time of
300 single calls; large cases one warm run (tables cached by a previous case).  ``--small`` runs the small cases only (they
use no new option, so the script also times older versions of the code); ``--json`` ends the
output with the rows as one JSON line (benchmarks/bench_largen_targets.py reads it).  The machine's
load average is printed: the times are wall clock on 2 shared cores.
"""
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import magflex as mf  # noqa: E402
from _table import table, timed  # noqa: E402

R = 180e-6
FIELD = mf.UniformField("100 mT", [1, 0.3, 0.5])
rows = []


def cloud(N, phi=0.1, seed=0, gap=0.5):
    """Random sequential addition of N centres in a cube at volume fraction phi, surface
    gaps >= gap (units of R)."""
    rng = np.random.default_rng(seed)
    side = (N * 4 / 3 * np.pi / phi) ** (1 / 3)
    pts = np.empty((0, 3))
    while len(pts) < N:
        x = rng.uniform(0, side, 3)
        if len(pts) == 0 or np.min(np.linalg.norm(pts - x, axis=1)) >= 2 + gap:
            pts = np.vstack([pts, x])
    return pts * R


def force_err(F, ref):
    return np.linalg.norm(F - ref, axis=1).max() / np.linalg.norm(ref, axis=1).max()


SMALL_REPEAT = 300   # single calls timed per small case (a median of few varies by ~30% here)


def small(name, p, field):
    ref = mf.solve_magnetics(p, field, rtol=1e-10)
    t, r, peak = timed(lambda: mf.solve_magnetics(p, field, rtol=1e-6))
    cpus = []
    for _ in range(SMALL_REPEAT):          # the CPU time of single calls: median and best
        c = time.process_time()
        mf.solve_magnetics(p, field, rtol=1e-6)
        cpus.append(time.process_time() - c)
    cpu, best = float(np.median(cpus)), float(np.min(cpus))
    rows.append({"case": name, "method": "multipole rtol 1e-6", "time": f"{t * 1e3:.2f} ms",
                 "cpu": f"{cpu * 1e3:.2f} ms (best {best * 1e3:.2f})", "degree": r.degree,
                 "force_err": f"{force_err(r.forces, ref.forces):.1e}", "reference": "rtol 1e-10",
                 "peak_MB": f"{peak:.1f}", "cpu_s": cpu})


def large(name, p, interactions, rtol, ref, ref_name):
    tracemalloc.start()
    w, c = time.perf_counter(), time.process_time()
    r = mf.solve_magnetics(p, FIELD, rtol=rtol, interactions=interactions)
    w, c = time.perf_counter() - w, time.process_time() - c
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    err = "-" if ref is None else f"{force_err(r.forces, ref.forces):.1e}"
    rows.append({"case": name, "method": f"{interactions} rtol {rtol:g}", "time": f"{w:.2f} s",
                 "cpu": f"{c:.2f} s", "degree": r.degree, "force_err": err, "reference": ref_name,
                 "peak_MB": f"{peak:.0f}", "wall_s": w})
    return r


print(f"load average at start: {os.getloadavg()}")
lin = {"mu_r": 1000}
for mat, label in ((lin, "mu_r 1000"), ("iron", "saturating iron")):
    small(f"2 spheres gap 0.2R, {label}", mf.Particles.row(2, "0.2 R", radius=R, material=mat),
          mf.UniformField("100 mT"))
    small(f"Fig. 9 row of 4, gap 0.2R, {label}", mf.Particles.row(4, "0.2 R", radius=R, material=mat),
          mf.UniformField("100 mT"))

if "--small" not in sys.argv:
    p = mf.Particles(cloud(100), radius=R, material="iron")
    ref = mf.solve_magnetics(p, FIELD, rtol=1e-6, interactions="exact")
    large("cloud N=100", p, "truncated", 1e-4, ref, "exact rtol 1e-6")   # (also warms the tables)
    large("cloud N=100", p, "exact", 1e-4, ref, "exact rtol 1e-6")
    large("cloud N=100", p, "truncated", 1e-4, ref, "exact rtol 1e-6")
    p = mf.Particles(cloud(300), radius=R, material="iron")
    ref = large("cloud N=300", p, "exact", 1e-4, None, "-")
    large("cloud N=300", p, "truncated", 1e-4, ref, "exact rtol 1e-4")
    p = mf.Particles(cloud(1000), radius=R, material="iron")
    ref = mf.solve_magnetics(p, FIELD, rtol=1e-6, interactions="truncated")
    large("cloud N=1000", p, "truncated", 1e-4, ref, "truncated rtol 1e-6")
    # N = 3000: the far field by FMM3D (27 N^2 dense numbers would take 0.97 GB) against
    # the same solve with the dense far field forced
    from magflex.magnetics import largen

    p = mf.Particles(cloud(3000), radius=R, material="iron")
    limit = largen.FAR_DENSE_BYTES
    largen.FAR_DENSE_BYTES = 10 ** 12
    ref = large("cloud N=3000 (dense far field)", p, "truncated", 1e-4, None, "-")
    largen.FAR_DENSE_BYTES = limit
    large("cloud N=3000 (FMM far field)", p, "truncated", 1e-4, ref, "dense far field")
    del rows[2 * 2]    # the warm-up row

print(f"load average at end: {os.getloadavg()}")
table(rows, ["case", "method", "time", "cpu", "degree", "force_err", "reference", "peak_MB"])
if "--json" in sys.argv:  # the rows for benchmarks/bench_largen_targets.py
    import json

    print(json.dumps({"rows": rows}))
