"""Multipole solver: speed and accuracy on the issue's reference cases.

Targets (issue 11): two spheres at gap 0.2R (mu_r 1000, rtol 1e-6) under 1 ms; the
four-sphere row of Fig. 9 under 3 ms per configuration.  Errors are against the same solver at
rtol 1e-10 (its own convergence check; FEM comparisons are in bench_fem_vs_multipole).
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import magflex as mf  # noqa: E402
from _table import table, timed  # noqa: E402

R = 180e-6
rows = []


def case(name, p, field, **kw):
    ref = mf.solve_magnetics(p, field, rtol=1e-10)
    t, r, peak = timed(lambda: mf.solve_magnetics(p, field, rtol=1e-6, **kw))
    err = np.max(np.linalg.norm(r.forces - ref.forces, axis=1)) / np.max(np.linalg.norm(ref.forces, axis=1))
    rows.append({"case": name, "method": "multipole rtol 1e-6", "time_ms": f"{t * 1e3:.2f}",
                 "degree": r.degree, "force_err": f"{err:.1e}", "peak_MB": f"{peak:.1f}",
                 "F_max_mN": f"{np.abs(r.forces).max() * 1e3:.5g}"})


lin = {"mu_r": 1000}
for gap in (0.2, 0.05, 0.01):
    case(f"2 spheres gap {gap}R, B || axis", mf.Particles.row(2, f"{gap} R", radius=R, material=lin),
         mf.UniformField("100 mT"))
case("2 spheres gap 0.2R, B perp", mf.Particles.row(2, "0.2 R", radius=R, material=lin),
     mf.UniformField("100 mT", [0, 1, 0]))
for gap in (0.2, 1.0, 2.0):
    case(f"Fig.9 row of 4, gap {gap}R", mf.Particles.row(4, f"{gap} R", radius=R, material=lin),
         mf.UniformField("100 mT"))
case("Fig.11 row of 4, gap 0.25R at 45 deg", mf.Particles.row(4, "0.25 R", radius=R, material=lin,
                                                             direction=[1, 1, 0]),
     mf.UniformField("50 mT"))
case("Fig.9 row, saturating iron, gap 0.2R", mf.Particles.row(4, "0.2 R", radius=R, material="iron"),
     mf.UniformField("100 mT"))
tri = np.array([[0, 0, 0], [2.2, 0, 0], [1.1, 1.9, 0], [1.1, 0.63, 1.8]]) * R
case("tetrahedron of 4 (general 3D), gaps ~0.2R", mf.Particles(tri, radius=R, material=lin),
     mf.UniformField("100 mT", [1, 0.5, 0.2]))
table(rows, ["case", "method", "time_ms", "degree", "force_err", "peak_MB", "F_max_mN"])
