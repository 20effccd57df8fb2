"""Benchmark of the point-dipole solver at robot sizes (what every time step of a
`method = "dipole"` robot calls): the direct path (every pair exact, LU; N <= DIRECT_N)
against the iterative one (CG over the expanded far field, ``near_field=8``), and the
model's exact stiffness against the finite-difference stiffness it replaced (6N solves).

Cases: a swimmer-like double row of 8 spheres (gaps 0.5 R and 1 R), random clouds of 40 and
200 spheres (volume fraction 7.5 %, gaps >= 0.05 R); R = 180 um; "iron-linear" (mu_r 1000)
and saturating "iron" at 300 mT.  Columns: time per call (median of repeated calls, ms),
error: direct against iterative forces (relative), stiffness: exact against central
differences of the forces (relative, N <= 40).

Usage: python benchmarks/bench_dipole_small.py
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402
from bench_dipole import cloud  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.magnetics import solve  # noqa: E402

R = 180e-6


def per_call(fn, n=None):
    fn()
    n = n or 20
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def fd_stiffness(p, f):
    x, h = p.positions, 1e-6 * R
    K = np.zeros((x.size, x.size))
    for c in range(x.size):
        e = np.zeros(x.size)
        e[c] = h
        Fp = solve(p.moved(x + e.reshape(-1, 3)), f, method="dipole").forces
        Fm = solve(p.moved(x - e.reshape(-1, 3)), f, method="dipole").forces
        K[:, c] = ((Fp - Fm) / (2 * h)).ravel()
    return K


def main():
    rows = []
    row8 = np.array([[i * 2.5, j * 3.0, 0.0] for j in range(2) for i in range(4)]) * R
    cases = [("swimmer-like 8", row8), ("cloud 40", cloud(40, seed=1)), ("cloud 200", cloud(200, seed=2))]
    f = mf.UniformField("300 mT", [1, 0.2, 0.1])
    for name, X in cases:
        for mat in ("iron-linear", "iron"):
            p = mf.Particles(X, radius=R, material=mat)
            N = len(X)
            reps = 20 if N <= 40 else 3
            t_dir = per_call(lambda: solve(p, f, method="dipole"), reps)
            t_it = per_call(lambda: solve(p, f, method="dipole", near_field=8.0), reps)
            d, it = solve(p, f, method="dipole"), solve(p, f, method="dipole", near_field=8.0)
            err = np.abs(d.forces - it.forces).max() / np.abs(it.forces).max()
            t_K = per_call(lambda: solve(p, f, method="dipole", stiffness=True), reps)
            rows.append({"case": f"{name} {mat}", "method": "direct (LU)", "time_ms": f"{t_dir * 1e3:.2f}",
                         "error": f"{err:.1e} vs CG", "memory_MB": f"{rss_mb():.0f}"})
            rows.append({"case": f"{name} {mat}", "method": "CG, near_field 8", "time_ms": f"{t_it * 1e3:.2f}",
                         "error": "-", "memory_MB": f"{rss_mb():.0f}"})
            if N <= 40:
                t0 = time.perf_counter()
                Kfd = fd_stiffness(p, f)
                t_fd = time.perf_counter() - t0
                K = solve(p, f, method="dipole", stiffness=True).stiffness
                errK = np.abs(K - Kfd).max() / np.abs(Kfd).max()
                rows.append({"case": f"{name} {mat}", "method": f"stiffness: differences ({6 * N} solves)",
                             "time_ms": f"{t_fd * 1e3:.1f}", "error": "-", "memory_MB": f"{rss_mb():.0f}"})
            else:
                errK = None
            rows.append({"case": f"{name} {mat}", "method": "solve + exact stiffness",
                         "time_ms": f"{t_K * 1e3:.2f}",
                         "error": "-" if errK is None else f"{errK:.1e} vs differences",
                         "memory_MB": f"{rss_mb():.0f}"})
    table(rows, ["case", "method", "time_ms", "error", "memory_MB"])


if __name__ == "__main__":
    main()
