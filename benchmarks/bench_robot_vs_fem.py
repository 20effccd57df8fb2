"""The gripper's rod network against the FEM of the same body (issue: within 10% on the
opening at three fields).

The FEM body is the robot's outline (the union of the jaws and the base, as `magflex
fabricate` draws it) with the same eight spheres, clamped on the base's back face
(x = x_min); the rod network clamps each jaw at its root on a rigid base.  Both carry the
multipole forces of the same particles (field along the axis) and are traced with the same
coupled solver.  Compared: the distance between the two jaws' outermost particles (the
"particle opening", defined alike in both models) and its change from rest.  No object.

Run: .venv/bin/python benchmarks/bench_robot_vs_fem.py [--dim 3] [--fields 40,70,100]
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
from magflex.mechanics.fem import FEMMechanics, Outline  # noqa: E402
from magflex.robots import gripper  # noqa: E402
from magflex.robots.fabricate import body_outline  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--dim", type=int, default=3)
ap.add_argument("--fields", default="40,70,100", help="mT")
ap.add_argument("--maxh", default=None, help="FEM bulk mesh size, e.g. '0.3 mm'")
args = ap.parse_args()
B = np.array([float(b) for b in args.fields.split(",")]) * 1e-3

rob = gripper()
outer = [3, 7]                      # the jaws' outermost particles (upper, lower)


def particle_opening(X):
    return float(np.linalg.norm(X[outer[0], :2] - X[outer[1], :2]))


rows, res = [], {}
for name in ("rod network", "rod network, calibrated joints", f"FEM {args.dim}D"):
    t0 = time.perf_counter()
    if name == "rod network":
        model = rob.network(contact=False)
    elif name.startswith("rod network"):
        model = rob.network(contact=False, joints="calibrated")
    else:
        opts = {"maxh": args.maxh} if args.maxh else {}
        model = FEMMechanics(Outline(body_outline(rob), rob.arms[0].thickness), model_particles,
                             dim=args.dim, bc="clamped", **opts)
    t_build = time.perf_counter() - t0
    if name == "rod network":
        model_particles = model.particles
    load = MagneticLoad(model_particles, field=program_field(rob.program, 0.0))
    t0 = time.perf_counter()
    path = trace(model, load, B_max=float(B.max()), B_targets=np.concatenate([[0.0], B]))
    t = time.perf_counter() - t0
    X0 = model.particle_positions(model.q0)
    res[name] = [particle_opening(p.positions) - particle_opening(X0) for p in path.loading[1:]]
    rows.append({"case": f"gripper, {name}", "method": "trace", "time_s": f"{t:.1f} (+{t_build:.1f} build)",
                 "error": "reference" if name.startswith("FEM") else "",
                 "memory_MB": f"{rss_mb():.0f}", "converged": path.converged,
                 "opening_change_um": ", ".join(f"{v * 1e6:.1f}" for v in res[name])})
ref = res[f"FEM {args.dim}D"]
for row, name in zip(rows, res):
    if name.startswith("rod"):
        row["error"] = ", ".join(f"{a / b - 1:+.1%}" for a, b in zip(res[name], ref))
print(f"particle opening change at {', '.join(f'{b * 1e3:g}' for b in B)} mT (um); error = rod / FEM - 1")
table(rows, ["case", "method", "time_s", "opening_change_um", "error", "memory_MB", "converged"])
