"""Coupled field sweeps (issue 3 targets): 26 steps 0-250 mT, 4-particle row, multipole forces.

Targets: 2D plane-stress FEM under 60 s; rod model under 2 s; their difference.  ``sweep_s``
is wall-clock time, ``cpu_s`` the process's CPU time (on a shared machine the wall time is noisy).

The compression example folds (pull-in) in the FEM models: the matrix at the particle poles
leaves the Mooney-Rivlin law's stable range (``stretch_instability``) and the path turns back
at a ``limit_point``; past it the law collapses and no equilibrium is found, so the FEM
reports its last converged field and the rod/FEM comparison is made below the fold.

``--mesh``: mesh-convergence check of the 2D model (length change at 100/150/170 mT and the
fold field for h_particle = R/2, R/3 (the default), R/6, R/12).
``--cases compression,bending`` selects the cases.

Run: .venv/bin/python benchmarks/bench_deform.py [--mesh] [--cases compression]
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

ap = argparse.ArgumentParser()
ap.add_argument("--mesh", action="store_true", help="2D mesh-convergence check (compression)")
ap.add_argument("--cases", default="compression,bending")
args = ap.parse_args()

EX = Path(__file__).resolve().parents[1] / "examples"


def converged_states(path):
    return [p for p in path.loading if p.converged and not any(e["kind"] == "snap" for e in p.events)]


rows = []
results = {}
for name in args.cases.split(","):
    d = load_design(EX / f"{name}.toml")
    Bmax = 0.25 if name == "compression" else 0.1
    Bs = np.linspace(0, Bmax, 26)
    key = "length_change" if name == "compression" else "bending_angle"
    for model in ("rod", "fem"):
        t = time.perf_counter()
        mech = build_model(d, model)
        t_build = time.perf_counter() - t
        load = MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5})
        t, c = time.perf_counter(), time.process_time()
        path = trace(mech, load, B_max=Bmax, B_targets=Bs, gap_floor="0.05 R", newton_rtol=1e-4)
        dt, cpu = time.perf_counter() - t, time.process_time() - c
        ok = converged_states(path)
        results[(name, model)] = {round(p.B, 6): p.observables[key] for p in ok}
        last = ok[-1]
        folds = [e["B"] for e in path.events if e["kind"] == "limit_point"]
        st = getattr(mech, "stats", {})
        rows.append({"case": f"{name} 0-{Bmax * 1e3:.0f} mT x26", "model": model,
                     "ndof": getattr(mech, "info", {}).get("ndof", mech.n),
                     "build_s": f"{t_build:.2f}", "sweep_s": f"{dt:.1f}", "cpu_s": f"{cpu:.1f}",
                     "states": len(path.points),
                     "mag_evals": path.info["magnetic_evaluations"],
                     "fem_solves": st.get("solves", "-"), "factorizations": st.get("factorizations", "-"),
                     "last_conv_mT": f"{last.B * 1e3:.0f}",
                     "dL_um": f"{last.observables['length_change'] * 1e6:.3f}",
                     "angle_deg": f"{last.observables['bending_angle']:.3f}",
                     "fold_mT": ", ".join(sorted({f"{b * 1e3:.1f}" for b in folds})) or "-",
                     "converged": path.converged, "maxRSS_MB": f"{rss_mb():.0f}"})
        print(f"  {name} {model}: {dt:.1f} s, {path.message}", flush=True)
table(rows, ["case", "model", "ndof", "build_s", "sweep_s", "cpu_s", "states", "mag_evals", "fem_solves",
             "factorizations", "last_conv_mT", "dL_um", "angle_deg", "fold_mT", "converged",
             "maxRSS_MB"])
for name in args.cases.split(","):
    key = "length_change" if name == "compression" else "bending_angle"
    a, b = results[(name, "rod")], results[(name, "fem")]
    common = sorted(set(a) & set(b))
    B = common[-1]
    print(f"{name}: rod vs 2D FEM {key} at {B * 1e3:.0f} mT (largest field both converged): "
          f"{a[B]:.6g} vs {b[B]:.6g} ({(a[B] - b[B]) / max(abs(b[B]), 1e-30) * 100:+.1f}%)")

if args.mesh:
    from magflex.mechanics.fem import FEMMechanics, Strip

    class _Fold(Exception):
        pass

    d = load_design(EX / "compression.toml")
    R = float(d.particles.radii.min())
    m_ = d.matrix
    mrows = []
    for hp in (1 / 2, 1 / 3, 1 / 6, 1 / 12):
        kw = {} if hp == 1 / 3 else {"h_particle": hp * R, "maxh": 4.8 * hp * R}
        mk = lambda: FEMMechanics(Strip(m_["length"], m_["width"], m_["thickness"]), d.particles,  # noqa: E731
                                  material=m_["material"], dim=2, bc=m_["bc"], **kw)
        mech = mk()
        t = time.perf_counter()
        p = trace(mech, MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5}),
                  B_max=0.17, B_targets=[0.1, 0.15, 0.17], gap_floor="0.05 R", newton_rtol=1e-4)
        fold = []

        def cb(pt, tt):
            for e in pt.events:
                if e["kind"] == "limit_point":
                    fold.append(e["B"])
                    raise _Fold

        try:
            trace(mk(), MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5}),
                  B_max=0.25, gap_floor="0.05 R", newton_rtol=1e-4, callback=cb)
        except _Fold:
            pass
        mrows.append({"h_particle": f"R/{1 / hp:.0f}" + (" (default)" if hp == 1 / 3 else ""),
                      "ndof": mech.info["ndof"],
                      **{f"dL_{B * 1e3:.0f}mT_um": f"{x.observables['length_change'] * 1e6:.3f}"
                         for B, x in zip((0.1, 0.15, 0.17), p.loading)},
                      "min_stretch_170": f"{p.loading[-1].observables['min_stretch']:.4f}",
                      "fold_mT": f"{fold[0] * 1e3:.2f}" if fold else "-",
                      "time_s": f"{time.perf_counter() - t:.1f}"})
    table(mrows, list(mrows[0]))
