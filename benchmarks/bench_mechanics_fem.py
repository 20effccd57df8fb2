"""FEM matrix model: cost of one condensed solve internal(q) (Newton + Schur complement).

Targets (issue): a 2D plane-stress strip with a 4-particle row must allow a 26-step field
sweep in < 60 s including magnetics (internal(q) warm ~0.05-0.3 s); a 3D strip with ~1e5
unknowns must work (< 8 GB, minutes).

Cases
-----
1. 2D strip 6 mm x 1 mm x 0.5 mm, 4 particles (gap 0.5R) on the axis, clamped at x_min:
   warm internal(q) for a small change of q (the continuation's typical step), then a full
   coupled trace to 100 mT with the multipole magnetic solver (field along the row).
2. 3D strip 3 mm x 1 mm x 0.6 mm, 4 particles, clamped, mesh sized to ~1e5 unknowns:
   first (cold) and warm internal(q), peak RSS.

Run: .venv/bin/python benchmarks/bench_mechanics_fem.py [--smoke]  (--smoke: 2D only)
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import magflex as mf  # noqa: E402
from _table import rss_mb, table  # noqa: E402
from magflex.mechanics.fem import FEMMechanics, Strip  # noqa: E402

R = 180e-6
rows = []


def warm_time(m, repeat=5, scale=1e-3):
    """Median time of internal(q) for successive small steps (fresh q each time)."""
    rng = np.random.default_rng(0)
    q = m.q0.copy()
    m.internal(q)
    s = m._scale
    times, its = [], []
    for _ in range(repeat):
        q = q + scale * s * rng.standard_normal(m.n)
        t = time.perf_counter()
        m.internal(q)
        times.append(time.perf_counter() - t)
        its.append(m.stats["last_newton"])
    return float(np.median(times)), int(np.median(its))


def case_2d():
    p = mf.Particles.row(4, "0.5 R", radius=R, material="iron-linear")
    t = time.perf_counter()
    m = FEMMechanics(Strip("6 mm", "1 mm", "0.5 mm"), p, dim=2, bc="clamped")
    setup = time.perf_counter() - t
    tw, its = warm_time(m)
    rows.append({"case": "2D strip, 4 particles", "ndof": m.info["ndof"], "setup_s": f"{setup:.2f}",
                 "internal_warm_s": f"{tw:.3f}", "newton_its": its, "peak_RSS_MB": f"{rss_mb():.0f}",
                 "note": ""})
    # full coupled sweep (26 reported fields) with the multipole magnetics
    from magflex.coupled import MagneticLoad, trace

    m2 = FEMMechanics(Strip("6 mm", "1 mm", "0.5 mm"), p, dim=2, bc="clamped")
    load = MagneticLoad(p, direction=(1, 0, 0))
    t = time.perf_counter()
    path = trace(m2, load, B_max=0.1, progress=False)
    dt = time.perf_counter() - t
    last = path.loading[-1]
    rows.append({"case": "2D trace 0..100 mT (26 targets)", "ndof": m2.info["ndof"],
                 "setup_s": "-", "internal_warm_s": f"{m2.stats['solves']} solves",
                 "newton_its": m2.stats["newton_iterations"], "peak_RSS_MB": f"{rss_mb():.0f}",
                 "note": f"total {dt:.1f} s, {len(path.points)} states, "
                         f"dL(100 mT) = {last.observables.get('length_change', float('nan')) * 1e6:.3g} um, "
                         f"{path.message}"})


def case_3d():
    p = mf.Particles.row(4, "0.5 R", radius=R, material="iron-linear")
    t = time.perf_counter()
    m = FEMMechanics(Strip("3 mm", "1 mm", "0.6 mm"), p, dim=3, bc="clamped",
                     maxh="0.09 mm", h_particle="45 um")
    setup = time.perf_counter() - t
    q = m.q0.copy()
    t = time.perf_counter()
    m.internal(q)
    cold = time.perf_counter() - t
    tw, its = warm_time(m, repeat=2)
    rows.append({"case": "3D strip, 4 particles (mixed P2/P1)", "ndof": m.info["ndof"],
                 "setup_s": f"{setup:.1f}", "internal_warm_s": f"{tw:.1f}", "newton_its": its,
                 "peak_RSS_MB": f"{rss_mb():.0f}", "note": f"first internal(q0) {cold:.1f} s"})


case_2d()
if "--smoke" not in sys.argv:
    case_3d()
table(rows, ["case", "ndof", "setup_s", "internal_warm_s", "newton_its", "peak_RSS_MB", "note"])
