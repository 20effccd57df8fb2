"""Reduced models against the 3D matrix (issue 3): two spheres pulled together.

A strip (3 mm x 0.6 mm x 0.5 mm, ends free) with two iron spheres (R = 180 um) at surface
gaps 0.5R, R and 2R, pulled together by equal and opposite dead forces of 0.2 mN (the
magnetic attraction at about 150 mT for gap R): the change of the gap from
* the 3D model (mixed u-p, spheres; maxh 120 um: within 0.3% of 80 um at gap R),
* the 2D plane-stress model (each sphere a rigid cylinder through the sheet),
* the rod with the analytic Stokes local compliance and the bare rod (the default FEM-calibrated
  rod takes its local compliance from the 3D FEM at the default mesh: see tests/test_rod.py and
  bench_rod_vs_3d.py).
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.mechanics.fem import FEMMechanics, Strip  # noqa: E402
from magflex.validation.mechanics import equilibrium  # noqa: E402
from magflex.mechanics.rod import RodModel  # noqa: E402

R = 180e-6
F = np.array([[2e-4, 0, 0], [-2e-4, 0, 0]])   # pulls the spheres together
rows = []
for gap in (0.5, 1.0, 2.0):
    p = mf.Particles.row(2, f"{gap} R", radius=R, material="iron")
    res = {}
    for label, dim, maxh in (("3D mixed u-p", 3, "120 um"), ("2D plane stress", 2, None)):
        t = time.perf_counter()
        m = FEMMechanics(Strip("3 mm", "0.6 mm", "0.5 mm"), p, dim=dim, bc="free", maxh=maxh)
        q = equilibrium(m, F=F, steps=2)
        X = m.particle_positions(q)
        res[label] = (np.linalg.norm(X[1] - X[0]) - 2 * R - gap * R, m.fes.ndof, time.perf_counter() - t)
    for label, lc in (("rod + Stokes local compliance", "stokes"), ("rod (bare)", "none")):
        t = time.perf_counter()
        rod = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="free", local_compliance=lc)
        q, _ = rod.solve(lambda q: rod.generalized_load(q, F, np.zeros((2, 3))))
        X = rod.particle_positions(q)
        res[label] = (np.linalg.norm(X[1] - X[0]) - 2 * R - gap * R, rod.n, time.perf_counter() - t)
    ref = res["3D mixed u-p"][0]
    for label, (dg, ndof, dt) in res.items():
        rows.append({"gap": f"{gap:g} R", "model": label, "ndof": ndof, "time_s": f"{dt:.2f}",
                     "gap_change_um": f"{dg * 1e6:.4f}", "vs_3D": f"{dg / ref - 1:+.1%}",
                     "maxRSS_MB": f"{rss_mb():.0f}"})
table(rows, ["gap", "model", "ndof", "time_s", "gap_change_um", "vs_3D", "maxRSS_MB"])
