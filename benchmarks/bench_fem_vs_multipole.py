"""FEM (NGSolve) against the exact multipole solver on the issue's reference case.

Two spheres of mu_r = 1000, R = 180 um, surface gap 0.2R, 100 mT along the line of
centres.  Truth: multipole at rtol 1e-8.  Rows: multipole at rtol 1e-6, FEM
axisymmetric (default settings), FEM 3D (default settings: order 3, R/4 on the spheres,
gap/4 in the gap) and one finer 3D setting; the issue requires the FEM force within 0.5%.
Peak memory: tracemalloc sees Python allocations only (NGSolve allocates in C++), so the
process's peak resident set (ru_maxrss, monotone over the run) is printed as well.
"""
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import magflex as mf  # noqa: E402
from _table import rss_mb, table, timed  # noqa: E402

R = 180e-6
p = mf.Particles.row(2, "0.2 R", radius=R, direction=(0, 0, 1), material={"mu_r": 1000})
field = mf.UniformField("100 mT", direction=(0, 0, 1))
ref = mf.solve_magnetics(p, field, method="multipole", rtol=1e-8)
F_ref = ref.forces[1, 2]


def once(fn):
    """(seconds of one run, result, traced peak MB) for the slow FEM solves."""
    tracemalloc.start()
    t = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return dt, out, peak


rows, times = [], {}


def add(name, t, r, peak, extra=""):
    err = np.max(np.linalg.norm(r.forces - ref.forces, axis=1)) / np.max(np.linalg.norm(ref.forces, axis=1))
    times[name] = t
    rows.append({"case": "2 spheres, gap 0.2R, mu_r 1000, 100 mT ||", "method": name,
                 "time_s": f"{t:.4f}", "F_z (mN)": f"{r.forces[1, 2] * 1e3:.6f}",
                 "rel_err": f"{err:.1e}", "ndof": r.info.get("ndof", "-"),
                 "peak_py_MB": f"{peak:.1f}", "maxrss_MB": f"{rss_mb():.0f}", "note": extra})


t, r, peak = timed(lambda: mf.solve_magnetics(p, field, method="multipole", rtol=1e-6))
add("multipole rtol 1e-6", t, r, peak, f"degree {r.degree}")
mf.solve_magnetics(p, field, method="fem")  # warm-up: first NGSolve/OCC use in the process
t, r, peak = once(lambda: mf.solve_magnetics(p, field, method="fem"))
add("fem axisymmetric (auto)", t, r, peak, f"order {r.info['order']}")
t, r, peak = once(lambda: mf.solve_magnetics(p, field, method="fem", geometry="3d"))
add("fem 3d order 3, R/4", t, r, peak, f"CG its {r.iterations}")
t, r, peak = once(lambda: mf.solve_magnetics(p, field, method="fem", geometry="3d", order=4))
add("fem 3d order 4, R/4", t, r, peak, f"CG its {r.iterations}")

print(f"reference: multipole rtol 1e-8, F_z = {F_ref * 1e3:.6f} mN (degree {ref.degree})\n")
table(rows, ["case", "method", "time_s", "F_z (mN)", "rel_err", "ndof", "peak_py_MB", "maxrss_MB",
             "note"])
tm = times["multipole rtol 1e-6"]
print(f"\ntime ratio FEM axisymmetric / multipole: {times['fem axisymmetric (auto)'] / tm:.0f}x;"
      f"  FEM 3D / multipole: {times['fem 3d order 3, R/4'] / tm:.0f}x")
