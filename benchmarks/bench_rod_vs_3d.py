"""The rod model against the 3D FEM on the three example designs (issue 3: "a fast reduced
model for slender strips ... validated against the FEM within 10% over the paper's field
ranges where both apply").

For each example (compression: free ends, field along the row; bending: cantilever, field
at 45 deg; compressive bending: cantilever, row along one side, field along it) both models
are swept over the same fields with multipole forces: the rod (default: FEM-calibrated
sections and local compliance, Mooney-Rivlin stretching) and the 3D matrix (mixed u-p
Taylor-Hood, default mesh: h_particle = R/2, about 1% softer than its converged value).
The fields stop below the 3D model's fold (pull-in: past it no 3D equilibrium exists, see
bench_deform_3d.py); the table gives length change and bending angle of both and their
differences.  ``build_s`` of the rod includes its linear 3D calibration.

Run: .venv/bin/python benchmarks/bench_rod_vs_3d.py [--cases compression,bending,...]
(about 15 minutes on 2 cores: the 3D sweeps).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

from magflex.coupled import MagneticLoad, trace  # noqa: E402
from magflex.deform import build_model  # noqa: E402
from magflex.design.designfile import load_design  # noqa: E402

CASES = {"compression": np.arange(0, 171, 10) * 1e-3,
         "bending": np.arange(0, 101, 10) * 1e-3,
         "compressive_bending": np.arange(0, 151, 10) * 1e-3}
ap = argparse.ArgumentParser()
ap.add_argument("--cases", default=",".join(CASES))
args = ap.parse_args()
EX = Path(__file__).resolve().parents[1] / "examples"

summary, detail = [], []
for name in args.cases.split(","):
    d = load_design(EX / f"{name}.toml")
    Bs = CASES[name]
    res = {}
    for model in ("rod", "fem3d"):
        t = time.perf_counter()
        mech = build_model(d, model)
        t_build = time.perf_counter() - t
        load = MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5})
        t = time.perf_counter()
        path = trace(mech, load, B_max=float(Bs.max()), B_targets=Bs, gap_floor="0.05 R",
                     newton_rtol=1e-4, max_unstable=3)
        dt = time.perf_counter() - t
        res[model] = {round(p.B * 1e3): p.observables for p in path.loading if p.converged}
        summary.append({"case": name, "model": model,
                        "ndof": getattr(mech, "info", {}).get("ndof", mech.n),
                        "build_s": f"{t_build:.1f}", "sweep_s": f"{dt:.1f}",
                        "last_conv_mT": max(res[model]), "maxRSS_MB": f"{rss_mb():.0f}"})
        print(f"  {name} {model}: build {t_build:.1f} s, sweep {dt:.1f} s; {path.message}", flush=True)
    cal = build_model(d, "rod").calibration   # (cached: no second 3D solve)
    both = sorted(set(res["rod"]) & set(res["fem3d"]))
    for B in [b for b in both if b > 0]:
        r, f = res["rod"][B], res["fem3d"][B]
        row = {"case": name, "B_mT": B,
               "dL_rod_um": f"{r['length_change'] * 1e6:.3f}", "dL_3d_um": f"{f['length_change'] * 1e6:.3f}",
               "dL_diff": f"{r['length_change'] / f['length_change'] - 1:+.1%}"}
        if name != "compression":
            row.update(angle_rod_deg=f"{r['bending_angle']:.3f}", angle_3d_deg=f"{f['bending_angle']:.3f}",
                       angle_diff=f"{r['bending_angle'] / f['bending_angle'] - 1:+.1%}")
        else:
            row.update(angle_rod_deg="-", angle_3d_deg="-", angle_diff="-")
        detail.append(row)
    print(f"  {name} rod calibration: EA x{cal['EA_factor']:.3f}, EI x{cal['EI_factor']:.3f}, "
          f"neutral-axis shift {cal['neutral_axis_shift']:.3f}, 3D dofs {cal['ndof_3d']}", flush=True)
table(summary, ["case", "model", "ndof", "build_s", "sweep_s", "last_conv_mT", "maxRSS_MB"])
print()
table(detail, ["case", "B_mT", "dL_rod_um", "dL_3d_um", "dL_diff", "angle_rod_deg", "angle_3d_deg",
               "angle_diff"])
