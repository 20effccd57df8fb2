"""Coupled field sweeps (issue 3 targets): 26 steps 0-250 mT, 4-particle row, multipole forces.

Targets: 2D plane-stress FEM under 60 s; rod model under 2 s; their difference.
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

from magflex.coupled import MagneticLoad, trace  # noqa: E402
from magflex.deform import build_model  # noqa: E402
from magflex.design.designfile import load_design  # noqa: E402

EX = Path(__file__).resolve().parents[1] / "examples"
rows = []
results = {}
for name in ("compression", "bending"):
    d = load_design(EX / f"{name}.toml")
    Bmax = 0.25 if name == "compression" else 0.1
    Bs = np.linspace(0, Bmax, 26)
    for model in ("rod", "fem"):
        t = time.perf_counter()
        mech = build_model(d, model)
        t_build = time.perf_counter() - t
        load = MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5})
        t = time.perf_counter()
        path = trace(mech, load, B_max=Bmax, B_targets=Bs, gap_floor="0.05 R", newton_rtol=1e-4)
        dt = time.perf_counter() - t
        last = path.loading[-1].observables
        results[(name, model)] = last
        rows.append({"case": f"{name} 0-{Bmax * 1e3:.0f} mT x26", "model": model,
                     "build_s": f"{t_build:.2f}", "sweep_s": f"{dt:.1f}", "states": len(path.points),
                     "mag_evals": path.info["magnetic_evaluations"],
                     "dL_um": f"{last['length_change'] * 1e6:.3f}",
                     "angle_deg": f"{last['bending_angle']:.3f}", "converged": path.converged,
                     "maxRSS_MB": f"{rss_mb():.0f}"})
table(rows, ["case", "model", "build_s", "sweep_s", "states", "mag_evals", "dL_um", "angle_deg",
             "converged", "maxRSS_MB"])
for name, key in (("compression", "length_change"), ("bending", "bending_angle")):
    a, b = results[(name, "rod")][key], results[(name, "fem")][key]
    print(f"{name}: rod vs 2D FEM {key} at the largest field: {a:.6g} vs {b:.6g} "
          f"({abs(a - b) / max(abs(b), 1e-30) * 100:.1f}% difference)")
