"""Benchmark of the point-dipole solver at large N: dense operator against the FMM.

Cloud: N iron spheres (R = 180 um, "iron-linear", mu_r = 1000) on a jittered simple cubic
lattice at volume fraction 10 % (spacing a = R (4 pi / (3 * 0.10))^(1/3) = 3.47 R, each
centre moved uniformly by up to +-(a - 2.5 R)/2 = 0.49 R per coordinate, so every surface
gap is >= 0.5 R; the lattice is filled in index order, the last layer partly).  A jittered
lattice makes 1e6 non-overlapping spheres in a second, where random sequential addition
would take minutes.  Uniform field 100 mT along z.  Each case runs in a fresh subprocess
so that its peak RSS is its own.

Columns:
  time     wall time of solve(), s (setup + Krylov + field/force pass)
  cpu      CPU time (user + system) of solve(), s: on a shared machine the wall time
           depends on the other jobs; FMM3D's PyPI wheel runs on one thread, so its CPU
           time is close to the wall time of a quiet core
  its      Krylov iterations
  err m/F  max-norm errors: max |x - x_ref| / max |x_ref|.  Reference "dense": a dense-operator float64
           solve at rtol 1e-10 (N <= 1e4).  Reference "direct": for 200 sampled spheres, the
           exact residual of the dipole equations |m_i - alpha (H0 + sum_j T_ij m_j)| by
           direct pair sums (err m, relative to max |alpha H0|), and the force from the same
           moments by direct sums (err F) -- for N where no dense solve is affordable
  eps      the FMM precision used (tightenings after a failed sampled check)
  check    the solver's own sampled check against direct sums (48 spheres): residual
           estimate / forces' rms error (targets rtol / 10 rtol)
  RSS      peak resident memory of the process, MB (interpreter, cloud and solve)
  traced   peak Python/numpy allocation during solve (tracemalloc; FMM3D's Fortran work
           arrays are not traced, RSS includes them)

Usage: python benchmarks/bench_dipole_largen.py [--full]   (--full adds N = 1e6 FMM)
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import numpy as np

from _table import rss_mb, table

R = 180e-6
PHI = 0.10
MIN_GAP = 0.5  # in R
MU_R = 1000.0
#: (N, operator, rtol); rtol None = the solver's default (FMM 1e-6, dense float32 2e-6)
DEFAULT_CASES = [(1000, "dense", None), (1000, "fmm", None), (10000, "dense", None),
                 (10000, "fmm", None), (10000, "fmm", 1e-4), (100000, "fmm", None),
                 (100000, "fmm", 1e-4)]
FULL_CASES = [(1000000, "fmm", 1e-4)]
N_SAMPLE = 200


def jittered_lattice(n, seed=0):
    """n centres (m) at volume fraction PHI with surface gaps >= MIN_GAP R (see above)."""
    a = (4 * np.pi / (3 * PHI)) ** (1 / 3)          # lattice spacing in R
    jitter = 0.5 * (a - 2.0 - MIN_GAP)               # any two cells differ by >= a in one axis
    k = int(np.ceil(n ** (1 / 3) - 1e-9))
    idx = np.stack(np.unravel_index(np.arange(n), (k, k, k)), axis=1)
    rng = np.random.default_rng(seed)
    return (idx * a + rng.uniform(-jitter, jitter, (n, 3))) * R


def direct_check(pos, m, F, H0, alpha, sample):
    """Exact residual and force at the sampled spheres from direct pair sums (SI)."""
    from magflex.units import MU0

    res, Fd = np.zeros((len(sample), 3)), np.zeros((len(sample), 3))
    for k, i in enumerate(sample):
        r = pos[i] - np.delete(pos, i, axis=0)
        mj = np.delete(m, i, axis=0)
        d2 = np.einsum("ja,ja->j", r, r)[:, None]
        rm = np.einsum("ja,ja->j", r, mj)[:, None]
        res[k] = m[i] - alpha * (H0 + np.sum(3 * r * rm / d2 ** 2.5 - mj / d2 ** 1.5, 0) / (4 * np.pi))
        rmi = r @ m[i]
        Fd[k] = 3 * MU0 / (4 * np.pi) * np.sum(
            (rmi[:, None] * mj + rm * m[i] + (mj @ m[i])[:, None] * r) / d2 ** 2.5
            - 5 * (rmi[:, None] * rm) * r / d2 ** 3.5, axis=0)
    err_m = np.abs(res).max() / (alpha * np.linalg.norm(H0))
    err_F = np.abs(F[sample] - Fd).max() / np.abs(Fd).max()
    return float(err_m), float(err_F)


def _cpu_s():
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def run_case(n, operator, rtol):
    from magflex.design.particles import Particles
    from magflex.fields import UniformField
    from magflex.magnetics import solve

    pos = jittered_lattice(n)
    f = UniformField("100 mT", direction=(0, 0, 1))
    p = Particles(pos, radius=R, material="iron-linear")
    solve(Particles(pos[:50], radius=R, material="iron-linear"), f, method="dipole",
          operator=operator)  # warm-up (imports, FMM3D's library)
    t, c = time.perf_counter(), _cpu_s()
    res = solve(p, f, method="dipole", operator=operator, rtol=rtol)
    wall, cpu = time.perf_counter() - t, _cpu_s() - c
    out = dict(N=n, operator=res.info["operator"], precision=res.info["precision"], time=wall, cpu=cpu,
               its=res.iterations, converged=res.converged, residual=res.residual,
               rtol=res.info["target_tol"], rss=rss_mb(),
               traced=res.info["peak_memory_bytes"] / 2 ** 20,
               check=res.info.get("sampled_residual"), check_F=res.info.get("sampled_force_error"),
               eps=res.info.get("fmm_eps"), tightenings=res.info.get("fmm_tightenings"))
    if n <= 10000 and res.info["precision"] == "float64" and res.info["operator"] == "dense":
        out["reference"] = "(is the reference)"  # the dense float64 default is rtol 1e-10
        out["err_m"] = out["err_F"] = 0.0
    elif n <= 10000:
        ref = solve(p, f, method="dipole", operator="dense", precision="float64", rtol=1e-10)
        out["reference"] = "dense"
        out["err_m"] = float(np.abs(res.moments - ref.moments).max() / np.abs(ref.moments).max())
        out["err_F"] = float(np.abs(res.forces - ref.forces).max() / np.abs(ref.forces).max())
    else:
        alpha = 4 * np.pi * R ** 3 * (MU_R - 1) / (MU_R + 2)
        sample = np.random.default_rng(1).choice(n, N_SAMPLE, replace=False)
        out["reference"] = "direct"
        out["err_m"], out["err_F"] = direct_check(pos, res.moments, res.forces,
                                                  f.H(pos[:1])[0], alpha, sample)
    print(json.dumps(out))


def min_gap_R(n):
    from scipy.spatial import cKDTree

    pos = jittered_lattice(n) / R
    return float(cKDTree(pos).query(pos, k=2)[0][:, 1].min() - 2.0)


def main(full):
    import os

    cases = DEFAULT_CASES + (FULL_CASES if full else [])
    load = os.getloadavg()
    print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"on {os.cpu_count()} cores; minimum surface gap of the 1e5 cloud "
          f"{min_gap_R(100000):.3f} R")
    rows = []
    for n, op, rtol in cases:
        cp = subprocess.run([sys.executable, __file__, "--case", str(n), op, str(rtol)],
                            capture_output=True, text=True)
        if cp.returncode != 0:
            print(f"N={n} {op} FAILED: {cp.stderr.strip().splitlines()[-1]}")
            continue
        o = json.loads(cp.stdout.strip().splitlines()[-1])
        rows.append({"case": f"N={n:.0e}", "method": f"{o['operator']} ({o['precision']})",
                     "rtol": f"{o['rtol']:.0e}",
                     "eps": "-" if o["eps"] is None else f"{o['eps']:.0e} ({o['tightenings']})",
                     "time s": f"{o['time']:.2f}", "cpu s": f"{o['cpu']:.2f}",
                     "its": str(o["its"]), "err m": f"{o['err_m']:.1e}",
                     "err F": f"{o['err_F']:.1e}", "reference": o["reference"],
                     "check res/F": "-" if o["check"] is None
                     else f"{o['check']:.1e} / {o['check_F']:.1e}",
                     "RSS MB": f"{o['rss']:.0f}", "traced MB": f"{o['traced']:.0f}",
                     "ok": "yes" if o["converged"] else "NOT CONVERGED"})
        print(json.dumps(o), flush=True)
    load = os.getloadavg()
    table(rows, ["case", "method", "rtol", "eps", "time s", "cpu s", "its", "err m", "err F",
                 "reference", "check res/F", "RSS MB", "traced MB", "ok"])
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--case":
        run_case(int(sys.argv[2]), sys.argv[3], None if sys.argv[4] == "None" else float(sys.argv[4]))
    else:
        main("--full" in sys.argv[1:])
