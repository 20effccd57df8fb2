"""The gripper's rod network against the FEM of the same body (issue: within 10% on the
opening at three fields, within 15% on the grip force).

The FEM body is the robot's outline (the union of the jaws and the base, as `magflex
fabricate` draws it) with the same eight spheres, clamped on the base's back face
(x = x_min): :class:`magflex.robots.fembody.RobotFEM`; the rod network clamps each jaw at its
root on a rigid base through the calibrated elastic roots (and, for comparison, rigid
roots).  Both carry the multipole forces of the same particles (field along the axis) and
are traced with the same coupled solver.

Part 1 (no object): the distance between the two jaws' outermost particles (the "particle
opening", defined alike in both models), its change from rest.
Part 2 (the example's 1.3 mm bead between the jaws): the grip force (total normal force on
the bead; the same penalty contact law, per length of contact line in the rod and per area
spread over the thickness in the FEM).

Run: .venv/bin/python benchmarks/bench_robot_vs_fem.py [--dim 3] [--fields 40,70,100]
     [--grip-fields 70,85,100] [--part opening|grip|both]
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

from magflex.coupled import MagneticLoad, trace  # noqa: E402
from magflex.coupled.load import program_field  # noqa: E402
from magflex.robots import RigidObject, gripper  # noqa: E402
from magflex.robots.fembody import RobotFEM  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--dim", type=int, default=3)
ap.add_argument("--fields", default="40,70,100", help="mT, part 1")
ap.add_argument("--grip-fields", default="70,85,100", help="mT, part 2")
ap.add_argument("--part", default="both", choices=["opening", "grip", "both"])
ap.add_argument("--maxh", default=None, help="FEM bulk mesh size, e.g. '0.3 mm'")
args = ap.parse_args()

outer = [3, 7]                      # the jaws' outermost particles (upper, lower)


def particle_opening(X):
    return float(np.linalg.norm(X[outer[0], :2] - X[outer[1], :2]))


def models(rob, contact):
    yield "rod network, rigid roots", lambda: rob.network(contact=contact, joints="rigid")
    yield "rod network, calibrated roots", lambda: rob.network(contact=contact, joints="calibrated")
    opts = {"maxh": args.maxh} if args.maxh else {}
    yield f"FEM {args.dim}D", lambda: RobotFEM(rob, dim=args.dim, contact=contact, **opts)


def compare(rob, B, measure, label, unit, scale, contact):
    rows, res = [], {}
    for name, build in models(rob, contact):
        t0 = time.perf_counter()
        model = build()
        t_build = time.perf_counter() - t0
        load = MagneticLoad(model.particles, field=program_field(rob.program, 0.0))
        t0 = time.perf_counter()
        path = trace(model, load, B_max=float(B.max()), B_targets=np.concatenate([[0.0], B]))
        t = time.perf_counter() - t0
        X0 = model.particle_positions(model.q0)
        res[name] = [measure(p, X0) for p in path.loading[1:]]
        rows.append({"case": f"gripper, {name}", "method": "trace", "time_s": f"{t:.1f} (+{t_build:.1f} build)",
                     "error": "reference" if name.startswith("FEM") else "",
                     "memory_MB": f"{rss_mb():.0f}", "converged": path.converged,
                     label: ", ".join(f"{v * scale:.4g}" for v in res[name])})
    ref = res[f"FEM {args.dim}D"]
    for row, name in zip(rows, res):
        if name.startswith("rod"):
            row["error"] = ", ".join(f"{a / b - 1:+.1%}" for a, b in zip(res[name], ref))
    print(f"\n{label} at {', '.join(f'{b * 1e3:g}' for b in B)} mT ({unit}); error = rod / FEM - 1")
    table(rows, ["case", "method", "time_s", label, "error", "memory_MB", "converged"])


if args.part in ("opening", "both"):
    compare(gripper(), np.array([float(b) for b in args.fields.split(",")]) * 1e-3,
            lambda p, X0: particle_opening(p.positions) - particle_opening(X0),
            "particle opening change", "um", 1e6, contact=False)
if args.part in ("grip", "both"):
    bead = RigidObject("sphere", ("2.0 mm", 0.0), radius="1.3 mm", friction=0.5, name="bead")
    compare(gripper(obj=bead), np.array([float(b) for b in args.grip_fields.split(",")]) * 1e-3,
            lambda p, X0: p.observables["grip_force"], "grip force", "mN", 1e3, contact=True)
