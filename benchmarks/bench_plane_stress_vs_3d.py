"""Error of the 2D plane-stress reduction against the 3D matrix (issue 3).

A strip (3 mm x 0.6 mm x 0.5 mm, ends free) with two iron spheres (R = 180 um, surface gap
R) pulled together by equal and opposite dead forces of 0.2 mN (the magnetic attraction at
about 150 mT): the change of the gap from the 2D model (each sphere a rigid cylinder through
the sheet) and from the 3D model (spheres), and from the rod model.
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.mechanics.fem import FEMMechanics, Strip, equilibrium  # noqa: E402
from magflex.mechanics.rod import RodModel  # noqa: E402

R = 180e-6
p = mf.Particles.row(2, "1.0 R", radius=R, material="iron")
F = np.array([[2e-4, 0, 0], [-2e-4, 0, 0]])   # pulls the spheres together
rows = []
gaps = {}
for label, dim, maxh in (("2D plane stress", 2, None), ("3D mixed u-p (coarse)", 3, "120 um"),
                         ("3D mixed u-p (fine)", 3, "80 um")):
    t = time.perf_counter()
    m = FEMMechanics(Strip("3 mm", "0.6 mm", "0.5 mm"), p, dim=dim, bc="free", maxh=maxh)
    q = equilibrium(m, F=F, steps=2)
    X = m.particle_positions(q)
    gaps[label] = np.linalg.norm(X[1] - X[0]) - 2 * R
    rows.append({"model": label, "ndof": m.info.get("ndof", "?") if hasattr(m, "info") else "?",
                 "time_s": f"{time.perf_counter() - t:.1f}", "gap_change_um": f"{(gaps[label] - R) * 1e6:.4f}",
                 "maxRSS_MB": f"{rss_mb():.0f}"})
rod = RodModel(p, "3 mm", "0.6 mm", "0.5 mm", bc="free")
q, _ = rod.solve(lambda q: rod.generalized_load(q, F, np.zeros((2, 3))))
X = rod.particle_positions(q)
gaps["rod"] = np.linalg.norm(X[1] - X[0]) - 2 * R
rows.append({"model": "rod", "ndof": rod.n, "time_s": "-", "gap_change_um": f"{(gaps['rod'] - R) * 1e6:.4f}",
             "maxRSS_MB": f"{rss_mb():.0f}"})
table(rows, ["model", "ndof", "time_s", "gap_change_um", "maxRSS_MB"])
ref = gaps["3D mixed u-p (fine)"] - R
for k in ("2D plane stress", "rod"):
    print(f"{k} vs fine 3D: {(gaps[k] - R) / ref - 1:+.1%}")
