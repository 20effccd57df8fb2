"""Robot costs (issue: gripper sweep 0-100 mT (rod) under 5 s, with an object under 10 s;
the magnetic solve of the swimmer's eight particles with stiffness, per call).

Cases: the multipole solve of the swimmer's and the gripper's particles (forces; forces and
stiffness dF/dX) per call; the gripper's 0-100 mT sweep (11 fields) with the 3D-calibrated
rod network, without and with the bead of examples/gripper.toml (the calibration is timed
apart: it is one 3D FEM solve per distinct arm, cached in the output folder).  Errors: the
mirror symmetry of the final state (the two jaws), and the gripped state against a rerun
with twice the penalty stiffness (the grip force's sensitivity to the penalty).

Run: .venv/bin/python benchmarks/bench_robots.py
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table, timed  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.coupled import MagneticLoad, trace  # noqa: E402
from magflex.coupled.load import program_field  # noqa: E402
from magflex.magnetics import solve  # noqa: E402
from magflex.robots import RigidObject, gripper, swimmer  # noqa: E402

rows = []
for rob in (swimmer(), gripper()):
    X = np.vstack([a.to_body(a.particles.positions[:, :2]) for a in rob.arms])
    p = mf.Particles(np.column_stack([X, np.zeros(len(X))]), radius="180 um", material="iron")
    f = mf.UniformField("100 mT", (1, 0, 0))
    ref = solve(p, f, rtol=1e-10, stiffness=True)
    for stiff in (False, True):
        t, r, mem = timed(lambda: solve(p, f, stiffness=stiff), repeat=3)
        err = float(np.abs(r.forces - ref.forces).max() / np.abs(ref.forces).max())
        rows.append({"case": f"{rob.name}: 8 particles, 100 mT", "method": "multipole" + (
            " + stiffness" if stiff else ""), "time_s": f"{t:.3f}", "error": f"{err:.1e}",
            "memory_MB": f"{mem:.0f}"})


def sweep(obj=None, stiffness=None):
    rob = gripper(obj=obj)
    t0 = time.perf_counter()
    net = rob.network(contact_stiffness=stiffness)
    t_cal = time.perf_counter() - t0
    load = MagneticLoad(net.particles, field=program_field(rob.program, 0.0))
    t0 = time.perf_counter()
    path = trace(net, load, B_max=0.1, B_targets=np.linspace(0, 0.1, 11))
    return path, net, t_cal, time.perf_counter() - t0


for label, obj in (("no object", None),
                   ("bead r = 1.3 mm at x = 2 mm", RigidObject("sphere", (2.0e-3, 0, 0), radius=1.3e-3))):
    path, net, t_cal, t = sweep(obj)
    X = path.loading[-1].positions
    sym = float(max(np.abs(X[4:, 0] - X[:4, 0]).max(), np.abs(X[4:, 1] + X[:4, 1]).max()) / 3e-3)
    o = path.loading[-1].observables
    err = f"mirror {sym:.0e}"
    if obj is not None:
        E = 2 * net.mat.G * (1 + net.mat.nu)
        p2, *_ = sweep(obj, stiffness=200 * E)
        g1, g2 = o["grip_force"], p2.loading[-1].observables["grip_force"]
        err += f"; grip {g1 * 1e3:.4f} mN, x2 penalty {g2 / g1 - 1:+.1e}"
    rows.append({"case": f"gripper sweep 0-100 mT (11 fields), {label}", "method": "rod network",
                 "time_s": f"{t:.1f} (+{t_cal:.1f} calibration)", "error": err,
                 "memory_MB": f"{rss_mb():.0f} (peak RSS)"})
    rows[-1]["case"] += f"; opening {o['opening'] * 1e3:.3f} mm, converged {path.converged}"

table(rows, ["case", "method", "time_s", "error", "memory_MB"])
