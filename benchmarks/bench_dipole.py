"""Benchmark of the mutual point-dipole solver (magflex.magnetics.dipole).

Random non-overlapping clouds of N iron spheres (R = 180 um, mu_r = 1000, volume
fraction 7.5 %, minimum gap 0.05 R) in a uniform 100 mT field.  Each case runs in a
fresh subprocess so its peak RSS is its own.  Columns:

  time      wall time of solve() (setup + Krylov + float64 field/force pass)
  traced    peak numpy/Python allocation during solve (tracemalloc, info["peak_memory_bytes"])
  maxRSS    peak resident memory of the whole process (interpreter + cloud + solve)
  residual  float64 relative residual of the symmetrised system
  err m, F  max |x - x_ref| / max |x_ref| against a dense float64 solve written here
            (np.linalg.solve on the full 3N x 3N tensor), for N <= 1000

Usage: python benchmarks/bench_dipole.py [N ...]
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

R = 180e-6
PHI = 0.075


def cloud(n, seed=0, min_gap=0.05):
    """Random sequential addition in a cube (batched with a k-d tree)."""
    rng = np.random.default_rng(seed)
    L = (n * 4 / 3 * np.pi * R ** 3 / PHI) ** (1 / 3)
    dmin = R * (2 + min_gap)
    pts = np.zeros((0, 3))
    while len(pts) < n:
        c = rng.uniform(0, L, (max(2 * (n - len(pts)), 16), 3))
        if len(pts):
            c = c[cKDTree(pts).query(c)[0] > dmin]
        keep = np.ones(len(c), bool)
        for i, j in cKDTree(c).query_pairs(dmin, output_type="ndarray"):
            if keep[i] and keep[j]:
                keep[j] = False
        pts = np.concatenate([pts, c[keep]])[:n]
    return pts


def run_case(n, precision):
    from magflex.design.particles import Particles
    from magflex.fields import UniformField
    from magflex.magnetics import solve

    pos = cloud(n)
    p = Particles(pos, radius=R, material="iron-linear")
    f = UniformField("100 mT", direction=(0, 0, 1))
    solve(Particles(pos[:50], radius=R, material="iron-linear"), f, method="dipole")  # warm-up
    t = time.perf_counter()
    res = solve(p, f, method="dipole", precision=precision)
    wall = time.perf_counter() - t
    out = dict(N=n, precision=res.info["precision"], time=wall, traced=res.info["peak_memory_bytes"],
               rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, residual=res.residual,
               its=res.iterations, converged=res.converged, setup=res.info["setup_s"],
               krylov=res.info["solve_s"], obs=res.info["observables_s"], err_m=None, err_F=None)
    if n <= 1000:
        from magflex.validation.dipole_dense import solve_dense
        m_ref, F_ref = solve_dense(pos, np.full(len(pos), R), np.full(len(pos), 1000.0), f.H(pos))
        out["err_m"] = float(np.abs(res.moments - m_ref).max() / np.abs(m_ref).max())
        out["err_F"] = float(np.abs(res.forces - F_ref).max() / np.abs(F_ref).max())
    print(json.dumps(out))


def main(sizes):
    cases = []
    for n in sizes:
        cases.append((n, "auto"))
        if n <= 1000:
            cases.append((n, "float32"))
    hdr = (f"{'N':>6} {'precision':>9} {'time s':>7} {'setup':>6} {'krylov':>6} {'obs':>6} "
           f"{'its':>4} {'traced MB':>9} {'maxRSS MB':>9} {'residual':>9} {'err m':>8} {'err F':>8}")
    print(hdr)
    print("-" * len(hdr))
    for n, prec in cases:
        cp = subprocess.run([sys.executable, __file__, "--case", str(n), prec],
                            capture_output=True, text=True)
        if cp.returncode != 0:
            print(f"{n:>6} {prec:>9} FAILED: {cp.stderr.strip().splitlines()[-1]}")
            continue
        o = json.loads(cp.stdout.strip().splitlines()[-1])
        fmt = lambda v: f"{v:8.1e}" if v is not None else f"{'-':>8}"  # noqa: E731
        print(f"{o['N']:>6} {o['precision']:>9} {o['time']:7.3f} {o['setup']:6.3f} "
              f"{o['krylov']:6.3f} {o['obs']:6.3f} {o['its']:>4} {o['traced'] / 1e6:9.1f} "
              f"{o['rss'] / 1e6:9.1f} {o['residual']:9.1e} {fmt(o['err_m'])} {fmt(o['err_F'])}"
              + ("" if o["converged"] else "  (not converged)"))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--case":
        run_case(int(sys.argv[2]), sys.argv[3])
    else:
        main([int(float(a)) for a in sys.argv[1:]] or [100, 1000, 10000])
