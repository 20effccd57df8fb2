"""Magnetic solve with stiffness dF/dX of the planar robots' eight particles (issue: the
time integration needs thousands of these calls).

Methods: "coplanar dense" (the default for centres in one plane: one pair kernel scaled
per pair, parity blocks in real form; GMRES with BLAS products for the forces, one LU
shared by every stiffness column) against "rotations + GMRES" (the general 3D path the
solver took before: pair rotations, one GMRES per stiffness column), forced here by
declaring the centres non-coplanar.  Calls:
adaptive degree (a first call), and the kept degree with the last permeabilities that
MagneticLoad passes along a path, all 24 columns or the 16 in-plane ones (what a planar
rod network asks for).  Times: CPU seconds (process_time, BLAS on one thread as in the
coupled solve), the minimum of ``REPEAT`` calls, so that a busy machine does not inflate
them.  Errors: largest difference of the forces / stiffness from the previous path's,
relative to its largest entry.  Memory: peak traced MB of one call.

Run: PYTHONPATH=src .venv/bin/python benchmarks/bench_magnetic_stiffness.py
"""
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).parent))
from _table import table  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.magnetics import multipole  # noqa: E402
from magflex.magnetics import solve  # noqa: E402
from magflex.robots import gripper, swimmer  # noqa: E402

REPEAT = 7


def cpu_min(fn, repeat=REPEAT):
    """(minimum CPU seconds over ``repeat`` warm calls, result, peak traced MB of one call)."""
    fn()
    best = np.inf
    for _ in range(repeat):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return best, out, peak


def run(method, fn):
    """Call fn with the coplanar path on, or forced off (the previous GMRES path)."""
    if method == "coplanar dense":
        return fn()
    saved = multipole.coplanar_normal
    multipole.coplanar_normal = lambda X: None
    try:
        return fn()
    finally:
        multipole.coplanar_normal = saved


rows = []
with threadpool_limits(1, user_api="blas"):
    for rob in (swimmer(), gripper()):
        X = np.vstack([a.to_body(a.particles.positions[:, :2]) for a in rob.arms])
        p = mf.Particles(np.column_stack([X, np.zeros(len(X))]), radius="180 um", material="iron")
        f = mf.UniformField("100 mT", (1, 0, 0))
        first = solve(p, f, stiffness=True)
        kept = dict(degree=first.degree, error_check=False, mu_guess=first.info["mu_effective"])
        inplane = [3 * k + c for k in range(len(X)) for c in range(2)]
        calls = [("adaptive, forces", dict(stiffness=False)),
                 ("adaptive, forces + stiffness", dict(stiffness=True)),
                 ("kept degree, forces", dict(stiffness=False, **kept)),
                 ("kept degree, forces + stiffness", dict(stiffness=True, **kept)),
                 ("kept degree, forces + in-plane stiffness", dict(stiffness=inplane, **kept))]
        for label, kw in calls:
            ref = None
            for method in ("rotations + GMRES", "coplanar dense"):
                t, r, mem = run(method, lambda: cpu_min(lambda: solve(p, f, **kw)))
                if ref is None:
                    ref, err, t_ref = r, "reference", t
                else:
                    eF = float(np.abs(r.forces - ref.forces).max() / np.abs(ref.forces).max())
                    err = f"F {eF:.1e}"
                    if r.stiffness is not None:
                        eK = float(np.abs(r.stiffness - ref.stiffness).max()
                                   / np.abs(ref.stiffness).max())
                        err += f", K {eK:.1e}"
                    err += f"; x{t_ref / t:.1f} faster"
                rows.append({"case": f"{rob.name}: 8 particles, 100 mT, degree {r.degree}: {label}",
                             "method": method, "time_s": f"{t:.4f}", "error": err,
                             "memory_MB": f"{mem:.0f}"})

table(rows, ["case", "method", "time_s", "error", "memory_MB"])
