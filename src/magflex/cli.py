"""Command-line interface: ``magflex <command> ...`` (``magflex -h`` lists them)."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from pathlib import Path

from .errors import MagflexInputError, MissingDependencyError, SolverError


def _direction(text):
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"direction must be x,y,z numbers; got {text!r}") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"direction must have 3 components; got {text!r}")
    return v


def cmd_forces(args):
    from .design.designfile import load_design
    from .fields import UniformField
    from .magnetics import solve

    d = load_design(args.design)
    field = d.field
    if (args.field is not None or args.direction is not None) and not getattr(field, "uniform", False):
        raise MagflexInputError("Input --field/--direction override a uniform field; the design's "
                                f"field is {field!r}: edit the design file instead")
    if args.field is not None or args.direction is not None:
        direction = args.direction if args.direction is not None else getattr(field, "direction", [1, 0, 0])
        B = args.field if args.field is not None else getattr(field, "B0", None)
        field = UniformField(B=B, direction=direction)
    opts = dict(d.solver)
    file_method = opts.pop("method", "multipole")
    method = args.method or file_method
    if method != file_method and opts:
        # the file's [solver] options belong to its own method
        print(f"magflex: note: --method {method} overrides the design file's method "
              f"{file_method!r}; its solver options {sorted(opts)} are not used", file=sys.stderr)
        opts = {}
    res = solve(d.particles, field, method=method, **opts)
    if args.json:
        out = res.to_dict()
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"design: {d.path}  field: {field!r}  method: {res.method}")
        print(f"{'i':>3} {'x (um)':>10} {'y (um)':>10} {'z (um)':>10} "
              f"{'Fx (mN)':>12} {'Fy (mN)':>12} {'Fz (mN)':>12} {'|m| (uA m^2)':>13}")
        for i, (x, F, m) in enumerate(zip(d.particles.positions, res.forces, res.moments)):
            print(f"{i:3d} {x[0] * 1e6:10.2f} {x[1] * 1e6:10.2f} {x[2] * 1e6:10.2f} "
                  f"{F[0] * 1e3:12.6g} {F[1] * 1e3:12.6g} {F[2] * 1e3:12.6g} {np.linalg.norm(m) * 1e6:13.6g}")
        T = res.torque
        print(f"torque about centroid (uN m): {T[0] * 1e6:.6g} {T[1] * 1e6:.6g} {T[2] * 1e6:.6g}")
        print(f"co-energy: {res.coenergy:.6g} J;  converged: {res.converged} ({res.message})"
              + (f"; degree {res.degree}" if res.degree is not None else ""))
    return 0 if res.converged else 3


def cmd_deform(args):
    from . import deform
    from .design.designfile import load_design
    from .units import parse_sweep

    d = load_design(args.design)
    if args.matrix_material is not None:
        d = d.with_matrix_material(args.matrix_material)
    sweep = parse_sweep(args.field or d.deform.get("field", "0:250 mT:26"))
    path, summary = deform.run(d, sweep, out=args.out, model=args.model, method=args.method,
                               gap_floor=args.gap_floor, direction=args.direction,
                               resume=not args.restart, progress=None if not args.json else False)
    folder = Path(args.out) / (d.name or "design")
    for note in summary.get("notes", []):
        print(f"magflex: note: {note}", file=sys.stderr)
    if args.json:
        json.dump(summary, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        print(f"design: {d.path}  model: {summary['model']}  magnetics: {summary['method']}")
        print(f"{'B (mT)':>8} {'dL (um)':>10} {'angle (deg)':>12} {'max |du| (um)':>14} "
              f"{'min gap (um)':>13} {'conv':>5}  events")
        for st in summary["steps"]:
            dl, ang = st["length_change"], st["bending_angle"]
            print(f"{st['B'] * 1e3:8.1f} {_fmt(dl, 1e6, 10, 3)} {_fmt(ang, 1, 12, 4)} "
                  f"{st['max_particle_displacement'] * 1e6:14.3f} {st['min_gap'] * 1e6:13.3f} "
                  f"{str(st['converged']):>5}  {','.join(e['kind'] for e in st['events'])}")
        if summary["hysteresis_T"]:
            lo, hi = summary["hysteresis_T"]
            print(f"hysteresis: snaps at {hi * 1e3:.2f} mT on loading, releases at {lo * 1e3:.2f} mT")
        print(f"{summary['message']}  ({summary['time_s']:.1f} s); results in {folder}/")
    if not summary["converged"]:
        print(f"magflex: not converged: {summary['message'].split('; ')[0]}; the last converged "
              f"field is {summary.get('last_converged_B', 0) * 1e3:g} mT; the unconverged fields "
              f"carry the last good state, flagged (converged = false), in {folder}/steps.json",
              file=sys.stderr)
    return 0 if summary["converged"] else 3


def cmd_robot(args):
    from .robots.designfile import load_robot
    from .robots.sweep import run

    d = load_robot(args.design)
    path, summary = run(d, args.field, out=args.out, method=args.method, resume=not args.restart,
                        progress=None if not args.json else False, model=args.model)
    folder = Path(args.out) / d.name
    if not _notes_and_json(summary, args.json):
        print(f"robot: {d.path}  template: {summary['template']}  model: {summary['model']}  "
              f"magnetics: {summary['method']}")
        print(f"{'B (mT)':>8} {'opening (mm)':>13} {'change (um)':>12} {'grip (mN)':>10} "
              f"{'contact':>8} {'conv':>5}  events")
        for st in summary["steps"]:
            print(f"{st['B'] * 1e3:8.1f} {_fmt(st['opening'], 1e3, 13, 4)} "
                  f"{_fmt(st['opening_change'], 1e6, 12, 2)} {st['grip_force'] * 1e3:10.4f} "
                  f"{str(st['contact']):>8} {str(st['converged']):>5}  "
                  f"{','.join(sorted({e['kind'] for e in st['events']}))}")
        if summary.get("hold"):
            h = summary["hold"]
            print(f"hold force at {h['B'] * 1e3:g} mT: {h['hold_force_N'] * 1e3:.4g} mN out of the "
                  f"jaws, {h['hold_force_back_N'] * 1e3:.4g} mN back towards the base (grip "
                  f"{h['grip_force_N'] * 1e3:.4g} mN)" + ("; the contacts lie behind the object's "
                  "equator and squeeze it out" if h["squeezed_out"] else ""))
        if summary.get("transport"):
            t = summary["transport"]
            print(f"transport: submerged weight {t['submerged_weight_N'] * 1e6:.4g} uN, friction limit "
                  f"{t['friction_limit_N'] * 1e6:.4g} uN, threshold gradient "
                  f"{t['threshold_gradient_T_per_m']:.4g} T/m along the axis; moves: {t['moves']}")
        print(f"{summary['message']}  ({summary['time_s']:.1f} s); results in {folder}/")
    if not summary["converged"]:
        print(f"magflex: not converged: {summary['message'].split('; ')[0]}; the last converged "
              f"field is {summary.get('last_converged_B', 0) * 1e3:g} mT; see {folder}/steps.json",
              file=sys.stderr)
    return 0 if summary["converged"] else 3


def cmd_simulate(args):
    from .robots.designfile import load_robot
    from .robots.simulate import run

    d = load_robot(args.design)
    if args.periods:
        return _simulate_periods(d, args)
    if args.gradients:
        return _simulate_gradients(d, args)
    s = run(d, cycles=args.cycles, out=args.out, resume=not args.restart,
            progress=None if not args.json else False, animate=not args.no_animation)
    folder = Path(args.out) / d.name
    if not _notes_and_json(s, args.json):
        dx = s["net_displacement"]
        print(f"simulate: {d.path}  fluid: {s['fluid']['model']}  floor: {bool(s['floor'])}  "
              f"free: {s['free']}")
        print(f"{s['cycles'] or '-'} cycles of {s['period'] or float('nan'):g} s ({s['duration']:g} s); body "
              f"{s['body_length'] * 1e3:.3g} mm; Re_f = {_num(s['reynolds'])}, Sp = {_num(s['sperm_number'])}")
        print(f"net displacement ({dx[0] * 1e6:.4g}, {dx[1] * 1e6:.4g}) um; speed along the axis "
              f"{s['speed']['along_axis_m_per_s'] * 1e6:.4g} um/s = "
              f"{_num(s['speed']['body_lengths_per_cycle'])} body lengths per cycle")
        print(f"{s['message']} ({s['counters']['steps']} steps, {s['counters'].get('magnetic_solves', 0)} "
              f"magnetic solves, {s['counters']['time_s']:.1f} s); results in {folder}/")
    if not s["converged"]:
        print(f"magflex: not converged: {s['message']}; the last good state is t = {s['last_good']:g} s; "
              f"see {folder}/summary.json", file=sys.stderr)
    return 0 if s["converged"] else 3


def _values(text, unit, quantity, name):
    """A comma-separated list of quantities in SI (a bare number in ``unit``)."""
    from .units import to_si

    return [float(to_si(v.strip() if any(c.isalpha() for c in v) else f"{v.strip()} {unit}", quantity, name))
            for v in text.split(",") if v.strip()]


def _sweep_kwargs(args):
    import os

    from .study.run import DEFAULT_WORKERS

    workers = args.workers if args.workers is not None else min(DEFAULT_WORKERS, os.cpu_count() or 1)
    return {"out": args.out, "resume": not args.restart, "progress": None if not args.json else False,
            "animate": not args.no_animation, "workers": workers}


def _sweep_json(s, as_json):
    """Print a sweep's result as JSON with ``as_json``; True if printed."""
    if as_json:
        json.dump(s, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    return as_json


def _simulate_gradients(d, args):
    from .robots.timesweeps import sweep_gradients

    s = sweep_gradients(d, _values(args.gradients, "T/m", "field_gradient", "--gradients"), **_sweep_kwargs(args))
    if not _sweep_json(s, args.json):
        print(f"{'G (T/m)':>8} {'speed (mm/s)':>13} {'slip (um)':>10} {'held':>5} {'lost at (s)':>11} {'conv':>5}")
        for r in s["rows"]:
            sp = "-" if r["speed_m_per_s"] is None else f"{r['speed_m_per_s'] * 1e3:.4g}"
            sl = "-" if r["object_slip_m"] is None else f"{r['object_slip_m'] * 1e6:.4g}"
            print(f"{r['gradient_T_per_m']:8.4g} {sp:>13} {sl:>10} {str(r['held_at_end']):>5} "
                  f"{str(r['lost_at_s'] if r['lost_at_s'] is None else round(r['lost_at_s'], 4)):>11} "
                  f"{str(r['converged']):>5}")
        print(f"wrote {', '.join(s['files'])}")
    return 0 if s["converged"] else 3


def _simulate_periods(d, args):
    from .robots.timesweeps import sweep_periods

    periods = _values(args.periods, "s", "time", "--periods")
    if d.simulation and args.cycles:
        d.simulation["cycles"] = args.cycles
    s = sweep_periods(d, periods, **_sweep_kwargs(args))
    if not _sweep_json(s, args.json):
        print(f"{'period (s)':>10} {'f (Hz)':>8} {'speed (um/s)':>13} {'BL/cycle':>10} {'conv':>5}")
        for r in s["rows"]:
            print(f"{r['period_s']:10.4g} {r['frequency_Hz']:8.4g} {r['speed_m_per_s'] * 1e6:13.4g} "
                  f"{r['body_lengths_per_cycle']:10.3g} {str(r['converged']):>5}")
        print(f"wrote {', '.join(s['files'])}")
    return 0 if s["converged"] else 3


def _notes_and_json(summary, as_json):
    """Print the run's notes to stderr and, with ``as_json``, the summary to stdout;
    returns ``as_json`` (the caller prints its table otherwise)."""
    for note in summary.get("notes", []):
        print(f"magflex: note: {note}", file=sys.stderr)
    if as_json:
        json.dump(summary, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    return as_json


def _num(v):
    return "n/a" if v is None else f"{v:.4g}"


def cmd_fabricate(args):
    from .robots.designfile import load_robot
    from .robots.fabricate import fabricate

    d = load_robot(args.design)
    s = fabricate(d.robot, out=args.out, name=d.name, min_gap=args.min_gap, min_edge=args.min_edge)
    if args.json:
        json.dump(s, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        (x0, y0), (x1, y1) = s["bounding_box_mm"]
        c = s["checks"]
        print(f"{d.name}: mould {x1 - x0:.3f} x {y1 - y0:.3f} mm, {s['thickness_mm']:.3g} mm deep; "
              f"{s['particles']} spheres; closest gap {c['min_particle_gap_m'] * 1e6:.1f} um, "
              f"closest to the wall {c['min_wall_clearance_m'] * 1e6:.1f} um")
        print(f"wrote {', '.join(s['files'])} to {Path(args.out) / d.name}/")
    return 0


def _fmt(v, scale, width, digits):
    return f"{'nan':>{width}}" if v is None else f"{v * scale:{width}.{digits}f}"


def cmd_fit(args):
    from .mechanics import fit

    if args.law in ("mooney-rivlin", "ogden"):
        lam, P = fit.read_uniaxial_csv(args.data, stress_unit=args.stress_unit)
        if args.law == "mooney-rivlin":
            r = fit.fit_mooney_rivlin(lam, P)
        else:
            alpha = [float(a) for a in args.alpha.split(",")]
            r = fit.fit_ogden(lam, P, alpha=alpha, G=args.shear_modulus)
        out = r.to_dict()
        if args.json:
            json.dump(out, sys.stdout, indent=2)
            sys.stdout.write("\n")
        elif args.law == "mooney-rivlin":
            lo, hi = r.stable_stretch
            print(f"C10 = {r.C10 / 1e6:.5g} MPa, C01 = {r.C01 / 1e6:.5g} MPa, G = 2(C10 + C01) = "
                  f"{r.G / 1e6:.5g} MPa  (R^2 = {r.r2:.5f}, rms residual {r.rms_residual:.3g} Pa)")
            print(f"data stretch range: {r.data_stretch_range[0]:.4g} .. {r.data_stretch_range[1]:.4g}")
            print("stable uniaxial stretch range (dP/dlambda > 0): "
                  f"{'0' if lo is None else f'{lo:.4g}'} .. {'inf' if hi is None else f'{hi:.4g}'}"
                  + (f"; nominal stress returns to zero at {r.zero_stress_stretch:.4g}"
                     if r.zero_stress_stretch and r.zero_stress_stretch < 1 else ""))
        else:
            terms = ", ".join(f"mu = {m / 1e3:.5g} kPa, alpha = {a:g}" for m, a in zip(r.mu, r.alpha))
            print(f"Ogden: {terms}; G = {r.G / 1e6:.5g} MPa  (R^2 = {r.r2:.5f}, stress within "
                  f"{100 * r.max_rel_error:.3g}% (rms {100 * r.rms_rel_error:.3g}%) of the data)")
            print(f"stable for every stretch (every mu alpha >= 0); {r.message}")
        if not r.converged:
            print(f"magflex: not converged: {r.message}", file=sys.stderr)
        return 0 if r.converged else 3
    if args.law == "bh":
        from .io.files import read_csv_columns

        c = read_csv_columns(args.data, "B-H data file", ["H", "B"])
        r = fit.fit_frohlich_kennelly(c["H"], c["B"])
        out = r.to_dict()
        if args.json:
            json.dump(out, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            print(f"Froehlich-Kennelly: chi0 = {r.chi0:.5g}, Ms = {r.Ms / 1e6:.5g} MA/m "
                  f"(mu0 Ms = {out['mu0_Ms_T']:.4g} T), rms residual {r.rms_residual_T:.3g} T")
        if not r.converged:
            print(f"magflex: not converged: {r.message}", file=sys.stderr)
        return 0 if r.converged else 3
    raise MagflexInputError(f"unknown law {args.law!r}")


def cmd_figures(args):
    if args.which == "magnetics":
        from .figures.magnetics import make_all

        written = make_all(args.out, n=args.points)
        for name, paths in written.items():
            print(f"{name}: {paths['png']}  {paths['csv']}")
        print(f"summary: {args.out.rstrip('/')}/magnetics_summary.json")
        summary = json.loads((Path(args.out) / "magnetics_summary.json").read_text())
        bad = summary.get("not_converged", [])
        if bad:
            print(f"magflex: not converged: {len(bad)} points (listed in magnetics_summary.json)",
                  file=sys.stderr)
        return 3 if bad else 0
    if args.which == "deformation":
        from .figures.deformation import make_all

        summary = make_all(args.out, quick=args.quick)
        print(f"Figs. 3b, 6-8: PNG, CSV and VTU in {args.out}; summary: "
              f"{args.out.rstrip('/')}/deformation_summary.json")
        bad = [k for k, v in summary.items() if isinstance(v, dict) and v.get("converged") is False]
        for k in bad:
            print(f"magflex: not converged: {k}: {summary[k]['message'].split('; ')[0]}", file=sys.stderr)
        return 3 if bad else 0
    if args.which == "robots":
        from .figures.robots import make_all

        summary = make_all(args.out, quick=args.quick)
        print(f"Figs. 13-15: PNG and CSV in {args.out}, runs (VTU, PVD) in its subfolders; summary: "
              f"{args.out.rstrip('/')}/robots_summary.json")
        bad = [k for k, v in summary.items() if k != "provenance" and not v["converged"]]
        for k in bad:
            print(f"magflex: not converged: {k}: {summary[k]['message'].split('; ')[0]}", file=sys.stderr)
        return 3 if bad else 0
    raise MagflexInputError(f"unknown figure set {args.which!r}")


def cmd_report(args):
    from .report import build_report

    status = build_report(args.out, runs=args.runs, run="quick" if args.quick else "full" if args.full else None)
    print(f"report: {status['index']}")
    for path in status["missing"]:
        print(f"magflex: missing: {path}", file=sys.stderr)
    for s, why in status["stale"].items():
        print(f"magflex: stale: the {s} figure set was {why}", file=sys.stderr)
    if not status["complete"]:
        print(f"magflex: the report is incomplete: {len(status['missing'])} files are missing (listed in "
              f"the page); run the figure sets, or add --quick to run them", file=sys.stderr)
    elif not status["current"]:
        print(f"magflex: the report shows stale runs ({', '.join(status['stale'])}: listed in the page); "
              f"add --quick or --full to run them again", file=sys.stderr)
    return 0 if status["current"] else 4


def cmd_sweep(args):
    from .study import run_study

    s = run_study(args.study, out=args.out, workers=args.workers, scheduler=args.scheduler,
                  retry_failed=args.retry_failed, progress=None if not args.json else False)
    if not _notes_and_json(s, args.json):
        print(f"study: {args.study}  points: {s['points_total']} ({s['points_computed']} computed, "
              f"{s['points_reused']} reused, {s['points_failed']} failed or not converged)  "
              f"({s['time_s']:.1f} s)")
        for f in s["failed"][:10]:
            print(f"  point {f['point']} {f['status']}: {f['message']}")
        print(f"results in {s['store']} (CSV, plots beside it)")
    if not s["converged"]:
        print(f"magflex: not converged: {s['points_failed']} of {s['points_total']} points failed or did "
              f"not converge (status and message in {s['store']})", file=sys.stderr)
    return 0 if s["converged"] else 3


def cmd_optimize(args):
    from .study.optimize import REACH_SIGN, optimize

    s = optimize(args.goal, out=args.out, workers=args.workers, scheduler=args.scheduler,
                 resume=not args.restart)
    if not _notes_and_json(s, args.json):
        sign = REACH_SIGN[s["reach"]]
        print(f"goal: {args.goal}  {s['command']} {s['output']} {sign} {s['target']:g} {s['units']} "
              f"(tolerance {s['tolerance']:g}): "
              f"achieved {_num(s['achieved'])} at {_num(s['field_T'])} T with {s['particles']} particles "
              f"({s['candidates']} candidates, {s['candidates_reused']} from a previous run, "
              f"{s['evaluations']} evaluations, {s['time_s']:.1f} s)")
        print(f"best design: {s['design_file']} (run it with magflex {s['command']})")
    if not s["converged"]:
        print(f"magflex: not converged: no design within the bounds reaches the target within the "
              f"tolerance; the best found: {s['output']} = {_num(s['achieved'])} {s['units']} "
              f"({s['reason'] or 'feasible'}), in {s['design_file']}", file=sys.stderr)
    return 0 if s["converged"] else 3


def build_parser():
    ap = argparse.ArgumentParser(prog="magflex", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    f = sub.add_parser("forces", help="forces, moments and torque for a design file")
    f.add_argument("design", help="TOML design file")
    f.add_argument("--field", help="override the applied field magnitude, e.g. '100 mT'")
    f.add_argument("--direction", type=_direction, help="override the field direction: x,y,z")
    f.add_argument("--method", choices=["multipole", "dipole", "fem"])
    f.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    f.set_defaults(func=cmd_forces)

    d = sub.add_parser("deform", help="magneto-elastic deformation over a field sweep")
    d.add_argument("design", help="TOML design file with a [matrix] section")
    d.add_argument("--field", help="sweep 'start:stop unit:count', e.g. '0:250 mT:26'")
    d.add_argument("--model", choices=["rod", "fem", "fem3d"], help="mechanics model (default: the file's)")
    d.add_argument("--method", choices=["multipole", "dipole", "fem"], help="magnetic solver")
    d.add_argument("--direction", type=_direction, help="override the field direction: x,y,z")
    d.add_argument("--matrix-material", help="override [matrix] material with a preset, e.g. "
                                             "'silicone-stable'")
    d.add_argument("--gap-floor", help="contact distance, e.g. '0.05 R' or '5 um'")
    d.add_argument("--out", default="out", help="output folder (results go to OUT/<design name>/)")
    d.add_argument("--restart", action="store_true", help="ignore a previous partial run")
    d.add_argument("--json", action="store_true", help="print one JSON object with a `steps` list")
    d.set_defaults(func=cmd_deform)

    r = sub.add_parser("robot", help="quasi-static field sweep of a robot (gripper, swimmer, ...)")
    r.add_argument("design", help="TOML robot design file with a [robot] section")
    r.add_argument("--field", help="sweep 'start:stop unit:count', e.g. '0:100 mT:21' "
                                   "(default: the file's robot.field)")
    r.add_argument("--model", choices=["rod", "fem", "fem3d"], default="rod",
                   help="mechanics model: rod network (default), fem (2D plane stress), fem3d "
                        "(the body clamped on the base's back face; contact with objects, none "
                        "between the arms)")
    r.add_argument("--method", choices=["multipole", "dipole", "fem"], help="magnetic solver")
    r.add_argument("--out", default="out", help="output folder (results go to OUT/<design name>/)")
    r.add_argument("--restart", action="store_true", help="ignore a previous partial run")
    r.add_argument("--json", action="store_true", help="print one JSON object with a `steps` list")
    r.set_defaults(func=cmd_robot)

    sm = sub.add_parser("simulate", help="a robot in time: dynamics in a fluid on a floor")
    sm.add_argument("design", help="TOML robot design file ([robot], [program], [fluid], "
                                   "[environment], [simulation])")
    sm.add_argument("--cycles", type=int, help="periods of the program (default: the file's)")
    sm.add_argument("--periods", help="run at each program period, e.g. '0.2 s, 0.5 s, 1 s' (the rise "
                                      "time scaled with it): speed against frequency (CSV, PNG)")
    sm.add_argument("--gradients", help="run at each gradient along the robot's axis, e.g. '0.1, 0.2, 0.5 T/m' "
                                        "(the program's gradient scaled): transport against gradient (CSV, PNG)")
    sm.add_argument("--workers", type=int, help="with --periods / --gradients: local Dask worker processes, "
                                                "one point each at a time (default 2; 1: in this process)")
    sm.add_argument("--out", default="out", help="output folder (results go to OUT/<design name>/)")
    sm.add_argument("--restart", action="store_true", help="ignore a previous partial run")
    sm.add_argument("--no-animation", action="store_true", help="skip the GIF / MP4")
    sm.add_argument("--json", action="store_true", help="print one JSON object with a `trajectory`")
    sm.set_defaults(func=cmd_simulate)

    fb = sub.add_parser("fabricate", help="mould outline and particle placement (SVG, DXF, CSV)")
    fb.add_argument("design", help="TOML robot design file")
    fb.add_argument("--out", default="out", help="output folder (files go to OUT/<design name>/)")
    fb.add_argument("--min-gap", default="10 um", help="smallest surface gap between spheres")
    fb.add_argument("--min-edge", default="10 um", help="smallest sphere-to-wall clearance")
    fb.add_argument("--json", action="store_true")
    fb.set_defaults(func=cmd_fabricate)

    sw = sub.add_parser("sweep", help="a study: parameters of a design varied, outputs measured (Dask, zarr)")
    sw.add_argument("study", help="TOML study file (see magflex.study)")
    sw.add_argument("--out", default="out", help="output folder (results go to OUT/<study name>/)")
    sw.add_argument("--workers", type=int, help="local Dask worker processes, one thread each (default 2)")
    sw.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://host:8786")
    sw.add_argument("--retry-failed", action="store_true", help="compute failed and unconverged points again")
    sw.add_argument("--json", action="store_true", help="print one JSON object (converged, points_*, store)")
    sw.set_defaults(func=cmd_sweep)

    op = sub.add_parser("optimize", help="inverse design: parameters that reach a deform or robot target "
                                         "with the least field or the fewest particles (scipy, Dask)")
    op.add_argument("goal", help="TOML goal file (see magflex.study.goal)")
    op.add_argument("--out", default="out", help="output folder (results go to OUT/<goal name>/)")
    op.add_argument("--workers", type=int, help="local Dask worker processes, one thread each (default 2)")
    op.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://host:8786")
    op.add_argument("--restart", action="store_true",
                    help="evaluate every candidate again (default: reuse OUT/<name>/candidates.jsonl)")
    op.add_argument("--json", action="store_true", help="print one JSON object (converged, target, achieved, "
                                                        "design_file, ...)")
    op.set_defaults(func=cmd_optimize)

    ft = sub.add_parser("fit", help="fit material laws to measured data")
    ft.add_argument("law", choices=["mooney-rivlin", "ogden", "bh"])
    ft.add_argument("data", help="CSV: strain|stretch + stress columns, or H, B columns")
    ft.add_argument("--stress-unit", default=None, help="unit of a plain 'stress' column (default Pa)")
    ft.add_argument("--alpha", default="2,4", help="ogden: exponents, e.g. '2,4' (even for the FEM)")
    ft.add_argument("--shear-modulus", default=None,
                    help="ogden: fix the initial shear modulus, e.g. '21.4 kPa' (default: fitted)")
    ft.add_argument("--json", action="store_true")
    ft.set_defaults(func=cmd_fit)

    g = sub.add_parser("figures", help="reproduce the paper's figures")
    g.add_argument("which", choices=["magnetics", "deformation", "robots"],
                   help="figure set (magnetics: Figs. 9-12; deformation: Figs. 3b, 6-8; robots: Figs. 13-15)")
    g.add_argument("--quick", action="store_true", help="deformation: coarse and design-only (smoke run)")
    g.add_argument("--out", default="out", help="output folder (created)")
    g.add_argument("--points", type=int, default=19, help="points per curve")
    g.set_defaults(func=cmd_figures)

    rp = sub.add_parser("report", help="the reproduced paper as one HTML page (figures, validation, "
                                       "designs, decisions); exit 4 when files are missing or stale")
    rp.add_argument("--out", default="out/report", help="report folder: index.html, files/, designs/")
    rp.add_argument("--runs", default="out", help="folder of the figure runs (magflex figures ... --out RUNS)")
    mode = rp.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="first run the figure sets with missing files "
                                                           "or stale ones, quick (smoke runs, minutes)")
    mode.add_argument("--full", action="store_true", help="first run the figure sets with missing files "
                                                          "or stale ones, in full")
    rp.set_defaults(func=cmd_report)
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (MagflexInputError, MissingDependencyError) as exc:
        print(f"magflex: error: {exc}", file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"magflex: error: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
