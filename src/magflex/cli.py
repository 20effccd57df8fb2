"""Command-line interface: ``magflex <command> ...`` (``magflex -h`` lists them)."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .errors import MagflexInputError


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


def cmd_figures(args):
    if args.which == "magnetics":
        from .figures.magnetics import make_all

        written = make_all(args.out, n=args.points)
        for name, paths in written.items():
            print(f"{name}: {paths['png']}  {paths['csv']}")
        print(f"summary: {args.out.rstrip('/')}/magnetics_summary.json")
        return 0
    raise MagflexInputError(f"unknown figure set {args.which!r}")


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

    g = sub.add_parser("figures", help="reproduce the paper's figures")
    g.add_argument("which", choices=["magnetics"], help="figure set (magnetics: Figs. 9-12)")
    g.add_argument("--out", default="out", help="output folder (created)")
    g.add_argument("--points", type=int, default=19, help="points per curve")
    g.set_defaults(func=cmd_figures)
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as exc:  # our errors derive from these
        print(f"magflex: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
