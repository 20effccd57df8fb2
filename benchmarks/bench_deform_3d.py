"""3D compression sweep (issue 3, target 3): the compression example (4 iron spheres in a row,
surface gap R, strip 3 mm x 0.6 mm x 0.5 mm, ends free), 26 fields 0-250 mT along the row,
multipole forces, with the 3D matrix (mixed u-p Taylor-Hood, P2/P1, spherical holes) at about
1e5 unknowns; compared with the rod and the 2D plane-stress models.

Targets: < 15 min and < 8 GB for the 3D sweep.  ``time_s`` is wall-clock time, ``cpu_s`` the
process's CPU time (all threads): on a shared machine the wall time is noisy.

The 3D run uses the model's mirror symmetry (``FEMMechanics(symmetric=True)``): the row lies
on the strip's axis and the field along it, so the planes y = 0 and z = 0 are mirror planes
of the whole problem; the meshed quarter (1/4 of the unknowns of the full strip at the same
resolution) carries one DOF per particle (U_x).  ``ndof`` is the quarter's, ``ndof_full`` that
of the full strip with the same mesh density.  Exact for the symmetric path; the stability of
the states is judged within the symmetric motions only (the full model also sees
asymmetric modes: ``--full`` runs it at its default, coarser mesh as a check).

``--cost`` times internal(q) of the full (non-symmetric) 3D model at ~1e5 unknowns instead of
sweeping it (a sweep takes ~100 such calls).  ``--smoke``: the quarter at the default mesh.
``--max-minutes`` (default 20) stops a sweep that takes longer (reported as a timeout).

Beyond ~165-170 mT the matrix leaves the Mooney-Rivlin law's stable range at the particle
poles (``stretch_instability``) and the path folds (pull-in, ``limit_point``); past the fold
the law collapses and no equilibrium is found: the FEM "length change at 250 mT" is then the
last converged field's, and the comparison is made below the folds.

Run: .venv/bin/python benchmarks/bench_deform_3d.py [--smoke] [--full] [--cost]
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
from magflex.mechanics.fem import FEMMechanics, Strip  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--smoke", action="store_true", help="quarter model at the default (coarse) mesh")
ap.add_argument("--full", action="store_true", help="also sweep the full 3D strip (default mesh)")
ap.add_argument("--cost", action="store_true", help="time internal(q) of the full 3D model at ~1e5")
ap.add_argument("--max-minutes", type=float, default=20.0)
args = ap.parse_args()

EX = Path(__file__).resolve().parents[1] / "examples"
d = load_design(EX / "compression.toml")
R = float(d.particles.radii.min())
m_ = d.matrix
geo = Strip(m_["length"], m_["width"], m_["thickness"])
Bmax = 0.25
Bs = np.linspace(0, Bmax, 26)
# quarter at h_particle = R/4, maxh = 0.35 R: 2.65e4 unknowns = 1.06e5 for the full strip.
# Mesh convergence (quarter, dL at 100/140/150 mT): h_particle R/2: -24.07/-53.39/-64.35 um,
# R/3: -24.19/-53.70/-64.76, R/4 (maxh 0.45 R): -24.27/-53.91/-65.03: R/4 within ~0.3% of
# the next finer level; the default R/2 is 1% soft and misses the stretch peak at the poles
# (smallest stretch at 100 mT 0.875 vs 0.94), which moves its fold 4 mT lower.
QUARTER = dict(h_particle=R / 4, maxh=0.35 * R)


class _Timeout(Exception):
    pass


def sweep(label, mech, B_max=Bmax):
    targets = Bs[Bs <= B_max + 1e-12]
    load = MagneticLoad(d.particles, direction=d.field.direction, options={"rtol": 1e-5})
    t0, c0 = time.perf_counter(), time.process_time()

    def guard(p, t):
        if time.perf_counter() - t0 > 60 * args.max_minutes:
            raise _Timeout

    try:
        path = trace(mech, load, B_max=B_max, B_targets=targets, gap_floor="0.05 R",
                     newton_rtol=1e-4, callback=guard)
    except _Timeout:
        path = None
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    info = getattr(mech, "info", {})
    st = getattr(mech, "stats", {})
    res = {"label": label, "time": dt, "path": path, "info": info, "stats": dict(st)}
    ok = [p for p in path.loading if p.converged and not any(e["kind"] == "snap" for e in p.events)] \
        if path else []
    res["dL"] = {round(p.B, 6): p.observables["length_change"] for p in ok}
    last = ok[-1] if ok else None
    folds = [e["B"] for e in path.events if e["kind"] == "limit_point"] if path else []
    inst = [e["B"] for e in path.events if e["kind"] == "stretch_instability"] if path else []
    dL250 = res["dL"].get(round(Bmax, 6))
    res["row"] = {
        "case": f"compression 0-{B_max * 1e3:.0f} mT x{len(targets)}", "model": label,
        "ndof": info.get("ndof", getattr(mech, "n", "-")),
        "ndof_full": info.get("ndof_full_equivalent", info.get("ndof", "-")),
        "time_s": f"{dt:.1f}" + (" (timeout)" if path is None else ""), "cpu_s": f"{cpu:.1f}",
        "states": len(path.points) if path else "-",
        "fem_solves": st.get("solves", "-"), "factorizations": st.get("factorizations", "-"),
        "dL_250mT_um": f"{dL250 * 1e6:.2f}" if dL250 is not None else "-",
        "last_conv": f"{last.B * 1e3:.0f} mT: {last.observables['length_change'] * 1e6:.2f} um" if last else "-",
        "fold_mT": ", ".join(sorted({f"{b * 1e3:.1f}" for b in folds})) or "-",
        "instab_mT": f"{inst[0] * 1e3:.1f}" if inst else "-",
        "maxRSS_MB": f"{rss_mb():.0f}"}
    print(f"  {label}: {dt:.1f} s, {path.message if path else 'timeout'}", flush=True)
    return res


# the rod only below the FEM folds (its own 0-250 mT sweep, through its fold, is in
# bench_deform.py)
results = [sweep("rod", build_model(d, "rod"), B_max=0.16), sweep("fem (2D)", build_model(d, "fem"))]
if args.smoke:
    results.append(sweep("fem3d quarter (default mesh)",
                         FEMMechanics(geo, d.particles, material=m_["material"], dim=3, bc=m_["bc"],
                                      symmetric=True)))
else:
    results.append(sweep("fem3d quarter (1e5 full-eq.)",
                         FEMMechanics(geo, d.particles, material=m_["material"], dim=3, bc=m_["bc"],
                                      symmetric=True, **QUARTER)))
if args.full:
    results.append(sweep("fem3d full (default mesh)", build_model(d, "fem3d")))
table([r["row"] for r in results], ["case", "model", "ndof", "ndof_full", "time_s", "cpu_s", "states",
                                    "fem_solves", "factorizations", "dL_250mT_um", "last_conv",
                                    "fold_mT", "instab_mT", "maxRSS_MB"])

# differences at the fields where every model has a converged state (below the folds)
common = sorted(set.intersection(*[set(r["dL"]) for r in results]))
ref = results[2]
for B in [b for b in common if b > 0][-3:] + ([Bmax] if Bmax in common else []):
    vals = ", ".join(f"{r['label']} {r['dL'][B] * 1e6:.2f} um" for r in results)
    d3 = ref["dL"][B]
    diffs = ", ".join(f"{r['label']} {(r['dL'][B] / d3 - 1) * 100:+.1f}%" for r in results if r is not ref)
    print(f"length change at {B * 1e3:.0f} mT: {vals}; vs {ref['label']}: {diffs}")
print("at 250 mT: the FEM paths fold (pull-in) before it (see fold_mT): no FEM equilibrium there; "
      "the rod's 0-250 mT sweep is in bench_deform.py")

if args.cost:
    # the full strip at ~1e5 unknowns: cost of one coupled-solver call
    mech = FEMMechanics(geo, d.particles, material=m_["material"], dim=3, bc=m_["bc"],
                        h_particle=R / 4, maxh=0.35 * R)
    rows = []
    q = mech.q0.copy()
    for k, scale in enumerate([0.0, 0.02, 0.021, 0.03]):
        q = np.zeros(mech.n)
        q[0::6] = -scale * R * np.arange(1, len(mech.free) + 1)
        t = time.perf_counter()
        mech.internal(q)
        rows.append({"call": ["reference (cold)", "step 0.02 R", "step 0.001 R", "step 0.01 R"][k],
                     "ndof": mech.info["ndof"], "time_s": f"{time.perf_counter() - t:.1f}",
                     "newton": mech.stats["last_newton"], "factorizations": mech.stats["factorizations"],
                     "maxRSS_MB": f"{rss_mb():.0f}"})
    table(rows, ["call", "ndof", "time_s", "newton", "factorizations", "maxRSS_MB"])
