"""Our coupled solve against a COMSOL-like fully coupled FEM, side by side in 3D (issue 3).

Case: examples/compression.toml -- four iron spheres (R = 180 um, saturating Froehlich-
Kennelly iron) in a row with surface gap R, in a 3 mm x 0.6 mm x 0.5 mm silicone strip
(Mooney-Rivlin, nu 0.49), ends free (particle 0 held), field along the row; a short sweep
of FIELDS values 0..250 mT.  Both methods use the *same* 3D mechanics: FEMMechanics, mixed
u-p Taylor-Hood P2/P1, finite strain, rigid particles (mesh: see MECH below, printed).

(a) ours: :func:`magflex.coupled.trace` (pseudo-arclength continuation, modified Newton
    with the exact multipole magnetic stiffness), multipole forces at rtol 1e-5.
(b) reference: :func:`magflex.validation.staggered.staggered` -- for each field a segregated
    iteration (Aitken-relaxed) of NGSolve 3D magnetostatics with the air meshed around the
    spheres at their current (deformed) positions (box 20x the row, curved elements,
    nonlinear B-H by Newton, Maxwell-stress forces) and the FEM mechanics under those
    forces, until the particle positions change by < RTOL of their displacement: what
    COMSOL's "Solid Mechanics + Magnetic Fields, No Currents" with a meshed air domain does.

Same accuracy: the FEM magnetics order/mesh is chosen so that its forces agree with the
multipole to about the accuracy of the 3D mechanics mesh; both are measured and printed
(force difference at every converged state of (b), at the same positions; mechanics mesh
error from a finer mesh under the same forces with --mesh-check).

Each method runs in its own subprocess (clean peak RSS, no shared caches).  Another FEM
job may share the 2 cores: wall times are noisy (the script prints the load average).

    python benchmarks/bench_fully_coupled.py [--fields 5] [--order 2] [--rtol 1e-3]
                                             [--mesh-check]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _table import rss_mb, table  # noqa: E402

EX = HERE.parent / "examples" / "compression.toml"
R = 180e-6
# 3D mechanics mesh used by both methods (bulk size, particle-surface size; the gaps get
# min(h_particle, gap/3) along the centre lines)
MECH = {"maxh": "250 um", "h_particle": "120 um"}
MECH_FINE = {"maxh": "150 um", "h_particle": "60 um"}
MP_OPTS = {"rtol": 1e-5}


def build(mech):
    from magflex.design.designfile import load_design
    from magflex.mechanics.fem import FEMMechanics, Strip

    d = load_design(EX)
    m = d.matrix
    model = FEMMechanics(Strip(m["length"], m["width"], m["thickness"]), d.particles, dim=3,
                         bc=m["bc"], material=m["material"], **mech)
    return d, model


def part_ours(fields, mech):
    from magflex.coupled import MagneticLoad, trace

    t0 = time.perf_counter()
    d, model = build(mech)
    load = MagneticLoad(d.particles, direction=d.field.direction, method="multipole", options=MP_OPTS)
    path = trace(model, load, B_max=max(fields), B_targets=fields, gap_floor="0.05 R",
                 newton_rtol=1e-4)
    return {"time_s": time.perf_counter() - t0, "build_s": model.info["setup_time_s"],
            "ndof": model.info["ndof"], "n_elements": model.info["n_elements"],
            "converged": bool(path.converged and all(p.converged for p in path.loading)),
            "message": path.message, "states": len(path.points),
            "magnetic_solves": path.info["magnetic_evaluations"],
            "mechanics_solves": model.stats["solves"],
            "dL": [p.observables["length_change"] for p in path.loading],
            "q": [p.q.tolist() for p in path.loading],
            "positions": [p.positions.tolist() for p in path.loading],
            "forces": [p.forces.tolist() for p in path.loading],
            "events": [e["kind"] for e in path.events], "maxrss_MB": rss_mb()}


def part_reference(fields, mech, order, rtol, air_mesh):
    import magflex as mf
    from magflex.coupled import MagneticLoad
    from magflex.validation.staggered import staggered

    t0 = time.perf_counter()
    d, model = build(mech)
    opts = {"order": order, "rtol": 1e-6}
    if air_mesh == "remesh":
        opts["geometry"] = "3d"
    load = MagneticLoad(d.particles, direction=d.field.direction, method="fem", options=opts)
    log = []

    def cb(st):
        log.append(st)
        print(f"  [reference] B = {st.B * 1e3:6.1f} mT: {st.message} "
              f"(t = {time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    def mon(B, k, change, w):
        print(f"  [reference]   B = {B * 1e3:6.1f} mT, iteration {k}: relative position change "
              f"{change:.2e} (t = {time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    res = staggered(model, load, fields, rtol=rtol, gap_floor="0.05 R", air_mesh=air_mesh,
                    coupling_stiffness="dipole", callback=cb, monitor=mon)
    # force agreement at the converged states: the multipole at the positions the FEM
    # magnetics saw last (the state's forces), not counted in the timing
    t_run = time.perf_counter() - t0
    ferr = []
    for st in res.states:
        if st.B == 0 or not np.all(np.isfinite(st.forces)):
            ferr.append(None)
            continue
        X_mag = st.positions   # converged: within rtol of the positions the FEM saw
        mp = mf.solve_magnetics(d.particles.moved(X_mag), mf.UniformField(B=st.B, direction=d.field.direction),
                                rtol=1e-8)
        ferr.append({"max_rel": float(np.max(np.linalg.norm(st.forces - mp.forces, axis=1)) /
                                      np.max(np.linalg.norm(mp.forces, axis=1))),
                     "outer_rel": float(np.max(np.abs(st.forces[[0, -1], 0] - mp.forces[[0, -1], 0]) /
                                               np.abs(mp.forces[[0, -1], 0]))),
                     "inner_rel": float(np.max(np.abs(st.forces[[1, 2], 0] - mp.forces[[1, 2], 0]) /
                                               np.abs(mp.forces[[1, 2], 0])))})
    mi = next((st.magnetic_info for st in reversed(res.states) if st.magnetic_info), {})
    return {"time_s": t_run, "build_s": model.info["setup_time_s"], "ndof": model.info["ndof"],
            "n_elements": model.info["n_elements"], "converged": bool(res.converged),
            "message": res.message, "iterations": res.iterations,
            "magnetic_solves": res.info["magnetic_solves"],
            "magnetic_time_s": res.info["magnetic_time_s"],
            "magnetic_setup_s": res.info.get("magnetic_setup_s", 0.0),
            "coupling_s": res.info["coupling_stiffness_time_s"],
            "mechanics_time_s": res.info["mechanics_time_s"],
            "mechanics_solves": model.stats["solves"],
            "fem_ndof": mi.get("ndof"), "fem_elements": mi.get("n_elements"),
            "fem_solve_s": res.info["magnetic_time_s"] / max(res.info["magnetic_solves"], 1),
            "dL": [st.observables.get("length_change", float("nan")) for st in res.states],
            "B": [st.B for st in res.states], "force_err": ferr,
            "history": [[c for c, _ in st.history] for st in res.states], "maxrss_MB": rss_mb()}


def part_staggered_multipole(fields, mech, rtol):
    """The same partitioned scheme with our multipole forces: separates the cost of the
    scheme from the cost of the FEM magnetics."""
    from magflex.coupled import MagneticLoad
    from magflex.validation.staggered import staggered

    t0 = time.perf_counter()
    d, model = build(mech)
    load = MagneticLoad(d.particles, direction=d.field.direction, method="multipole", options=MP_OPTS)
    res = staggered(model, load, fields, rtol=rtol, gap_floor="0.05 R", coupling_stiffness="dipole")
    return {"time_s": time.perf_counter() - t0, "converged": bool(res.converged),
            "message": res.message, "iterations": res.iterations,
            "magnetic_solves": res.info["magnetic_solves"],
            "magnetic_time_s": res.info["magnetic_time_s"],
            "mechanics_solves": model.stats["solves"],
            "dL": [st.observables.get("length_change", float("nan")) for st in res.states],
            "maxrss_MB": rss_mb()}


def part_mesh_check(fields, q_ours, forces_ours):
    """Mechanics mesh error: length change of the benchmark mesh and a finer one under the
    same (multipole) forces of (a)'s states, as dead loads."""
    from magflex.validation.mechanics import equilibrium

    out = []
    for mech in (MECH, MECH_FINE):
        _, model = build(mech)
        row = []
        for q, F in zip(q_ours, forces_ours):
            F = np.asarray(F)
            if not np.any(F):
                row.append(0.0)
                continue
            # Newton from (a)'s state (same particle DOFs on both meshes): the compressed
            # chain under *dead* loads is close to buckling (the magnetic torque that keeps
            # it straight in the coupled problem is frozen here), so no load stepping from 0
            qe = equilibrium(model, F=F, steps=1, tol=1e-9, q_start=np.asarray(q))
            row.append(model.observables(qe)["length_change"])
        out.append({"mesh": mech, "ndof": model.info["ndof"], "dL": row})
    return out


def run_part(args, part, extra=None):
    cmd = [sys.executable, __file__, "--part", part, "--fields", str(args.fields), "--bmax",
           str(args.bmax), "--air-mesh", args.air_mesh, "--order",
           str(args.order), "--rtol", str(args.rtol)]
    if extra:
        cmd += ["--extra", extra]
    t = time.perf_counter()
    out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["wall_s"] = time.perf_counter() - t
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=int, default=5, help="number of field values 0..bmax")
    ap.add_argument("--bmax", type=float, default=0.2, help="largest field (T)")
    ap.add_argument("--order", type=int, default=3, help="FEM magnetics order (curved, H1)")
    ap.add_argument("--rtol", type=float, default=1e-4, help="staggered position tolerance")
    ap.add_argument("--air-mesh", choices=("moving", "remesh"), default="moving",
                    help="air mesh of the reference: moved with the particles or rebuilt")
    ap.add_argument("--mesh-check", action="store_true", help="also run the finer mechanics mesh")
    ap.add_argument("--part", choices=("ours", "reference", "stag-mp", "mesh"), help=argparse.SUPPRESS)
    ap.add_argument("--extra", help=argparse.SUPPRESS)
    args = ap.parse_args()
    fields = list(np.linspace(0.0, args.bmax, args.fields))
    if args.part:
        from threadpoolctl import threadpool_limits  # noqa: F401  (imported like the solvers do)
        if args.part == "ours":
            res = part_ours(fields, MECH)
        elif args.part == "reference":
            res = part_reference(fields, MECH, args.order, args.rtol, args.air_mesh)
        elif args.part == "stag-mp":
            res = part_staggered_multipole(fields, MECH, args.rtol)
        else:
            a = json.loads(Path(args.extra).read_text())
            res = part_mesh_check(fields, a["q"], a["forces"])
        print(json.dumps(res, default=float))
        return

    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores; another FEM job may be running)")
    a = run_part(args, "ours")
    c = run_part(args, "stag-mp")
    b = run_part(args, "reference")
    print(f"load average after:  {os.getloadavg()[0]:.2f}\n")
    print(f"case: compression.toml, 4 iron spheres R = 180 um, gap R, strip 3 x 0.6 x 0.5 mm, free;"
          f" 3D mechanics maxh {MECH['maxh']}, h_particle {MECH['h_particle']}: {a['ndof']} dofs, "
          f"{a['n_elements']} tets (P2/P1 mixed)")
    mesh_note = (f"air mesh built once ({b['magnetic_setup_s']:.0f} s) and moved"
                 if args.air_mesh == "moving" else "air remeshed every solve (included)")
    print(f"reference magnetics: NGSolve 3D, order {args.order}, R/4 on spheres, box 20x: "
          f"{b['fem_ndof']} dofs, {b['fem_elements']} tets, {b['fem_solve_s']:.1f} s per solve, "
          f"{mesh_note}; coupling stiffness: point dipoles; staggered rtol {args.rtol:g}\n")
    rows = []
    nB = len(fields)
    for label, r in (("ours: trace + multipole", a), ("staggered, multipole forces", c),
                     ("reference: staggered FEM air + FEM", b)):
        dl = r["dL"] + [float("nan")] * (nB - len(r["dL"]))
        row = {"case": "compression 3D", "method": label, "time_s": f"{r['time_s']:.0f}",
               "mag_solves": r["magnetic_solves"], "maxRSS_MB": f"{r['maxrss_MB']:.0f}",
               "converged": r["converged"]}
        for B, v in zip(fields, dl):
            row[f"dL@{B * 1e3:.0f}mT_um"] = f"{v * 1e6:.3f}"
        rows.append(row)
    for label, r in (("difference (staggered mp - ours) / ours", c),
                     ("difference (reference - ours) / ours", b)):
        diff = {"case": "", "method": label, "time_s": "", "mag_solves": "", "maxRSS_MB": "",
                "converged": ""}
        for B, x, y in zip(fields, a["dL"], r["dL"] + [float("nan")] * (nB - len(r["dL"]))):
            diff[f"dL@{B * 1e3:.0f}mT_um"] = f"{(y - x) / x:+.2%}" if x else "0"
        rows.append(diff)
    table(rows, list(rows[0].keys()))
    print()
    for B, fe, h in zip(b["B"], b["force_err"], b["history"]):
        if fe:
            print(f"B = {B * 1e3:5.1f} mT: FEM vs multipole forces at the same positions: max "
                  f"{fe['max_rel']:.2%} of the largest force; end particles {fe['outer_rel']:.2%}, "
                  f"inner {fe['inner_rel']:.2%}; staggered changes {', '.join(f'{c:.1e}' for c in h)}")
    print(f"\nreference: {b['magnetic_solves']} FEM magnetic solves ({b['magnetic_time_s']:.0f} s), "
          f"mechanics {b['mechanics_time_s']:.0f} s ({b['mechanics_solves']} FEM mechanics solves); "
          f"ours: {a['states']} traced states, {a['mechanics_solves']} FEM mechanics solves")
    print(f"ours: {a['message']}; reference: {b['message']}")
    print(f"staggered with multipole forces: {c['message']}; iterations {c['iterations']}, "
          f"{c['magnetic_solves']} multipole solves ({c['magnetic_time_s']:.1f} s), "
          f"{c['mechanics_solves']} FEM mechanics solves")
    print(f"\ntime ratio reference / ours: {b['time_s'] / a['time_s']:.1f}x "
          f"(the FEM magnetics alone: {b['magnetic_time_s'] / a['time_s']:.1f}x our whole solve); "
          f"reference / same scheme with multipole forces: {b['time_s'] / c['time_s']:.1f}x")
    if args.mesh_check:
        tmp = Path(os.environ.get("TMPDIR", "/tmp")) / "bench_fully_coupled_a.json"
        tmp.write_text(json.dumps(a))
        mc = run_part(args, "mesh", str(tmp))
        c, f = mc[0], mc[1]
        print(f"\nmechanics mesh check (same multipole forces, dead load): {c['ndof']} vs {f['ndof']} dofs")
        for B, x, y in zip(fields, c["dL"], f["dL"]):
            if y:
                print(f"  B = {B * 1e3:5.1f} mT: dL {x * 1e6:.3f} um vs fine {y * 1e6:.3f} um ({(x - y) / y:+.2%})")


if __name__ == "__main__":
    main()
