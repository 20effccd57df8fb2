"""Analogues of the paper's robot figures: Fig. 13(a-b) (the swimmer), 14(b) (the
transporter gripping its bead) and 15(b) (the gripper): each robot at rest and at the
largest field of its example's sweep, coloured by displacement, and its tip opening and
grip force against the field.  In time (`magflex simulate` runs of
``examples/swimmer_motion.toml`` and ``transporter_motion.toml``, with their animations in
their run folders): Fig. 13(c) (the swimmer's tails and centroid over its cycles) and the
transport run (robot and bead under the gradient).  The sweeps are `magflex robot` runs of the built-in examples
(``examples/swimmer.toml``, ``transporter.toml``, ``gripper.toml``) in ``out/<name>/``
(reused when complete: their VTU series are there too); ``quick`` runs them with the
analytic local compliance, rigid roots and three fields up to 0.9 x the example's largest
(a smoke run, not the figures)."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

from ..examples import path as example_path
from ..io import outdir, write_csv, write_json
from ..io.runstore import provenance
from .common import pyplot, save_figure

FIGS = (("fig13_swimmer", "swimmer", "Fig. 13: swimmer (tails close with the field on)"),
        ("fig14_transporter", "transporter", "Fig. 14(b): transporter gripping its bead"),
        ("fig15_gripper", "gripper", "Fig. 15(b): gripper closing on a bead"))


def _network(design, folder):
    """The design's network, calibrations read from its run folder (no 3D solve)."""
    from ..mechanics.rod import calibration as rodcal
    from ..mechanics.rod import joints as rodjoints

    cal = folder / "calibration.json"
    if cal.exists():
        for rec in json.loads(cal.read_text()):
            (rodjoints.preload_joints if "joints_key" in rec else rodcal.preload_calibration)(rec)
    return design.robot.network(contact_stiffness=design.contact_stiffness, **design.rod_options)


def _draw(ax, net, robot, q, title, vmax, plt):
    from matplotlib.collections import PolyCollection

    polys, vals = [], []
    for k, (r, qk) in enumerate(zip(net.rods, net.split(q))):
        bot, top = r.band(qk)
        bot0, top0 = r.band(r.q0)
        sh = net._shift[k][:2]
        B, T = net.arms[k].to_body(bot + sh), net.arms[k].to_body(top + sh)
        B0, T0 = net.arms[k].to_body(bot0 + sh), net.arms[k].to_body(top0 + sh)
        d = 0.5 * (np.linalg.norm(B - B0, axis=1) + np.linalg.norm(T - T0, axis=1))
        for i in range(B.shape[0] - 1):
            polys.append(np.array([B[i], B[i + 1], T[i + 1], T[i]]) * 1e3)
            vals.append(0.5 * (d[i] + d[i + 1]) * 1e6)
    pc = PolyCollection(polys, array=np.array(vals), cmap="viridis", edgecolors="face")
    pc.set_clim(0, vmax)
    ax.add_collection(pc)
    if net.base is not None:
        b = np.vstack([net.base, net.base[:1]]) * 1e3
        ax.fill(b[:, 0], b[:, 1], color="0.85", ec="k", lw=0.6)
    for X, rad in zip(net.particle_positions(q) * 1e3, net.particles.radii * 1e3):
        ax.add_patch(plt.Circle((X[0], X[1]), rad, fill=False, color="w", lw=0.6))
    for obj in robot.objects:
        o = obj.outline() * 1e3
        ax.fill(o[:, 0], o[:, 1], color="0.6", alpha=0.6)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title=title)
    return pc


def make_all(out="out", quick=False):
    """Run (or reuse) the three example sweeps and write the figures; returns the summary."""
    from ..robots.designfile import load_robot
    from ..robots.sweep import run

    out = outdir(out)
    plt = pyplot()
    summary = {}
    for fig_name, name, title in FIGS:
        d = load_robot(example_path(name))
        sweep = None
        if quick:
            d.rod_options = {"local_compliance": "stokes", "joints": "rigid"}
            d.name = f"{name}-quick"
            # (to 0.9 x the example's field: the quick models pull in earlier, at 198.6 mT for
            # the swimmer, and a snap into contact costs minutes)
            sweep = np.linspace(0, 0.9 * float(d.sweep.max()), 3)
        _, s = run(d, sweep, out=out, progress=False)
        folder = out / d.name
        net = _network(d, folder)
        steps = [st for st in s["steps"] if st["converged"]]
        q0, q1 = net.q0, np.asarray(steps[-1]["q"], float)
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
        vmax = max(1e-3, float(np.max(np.linalg.norm(net.particle_positions(q1) - net.particle_positions(q0),
                                                     axis=1))) * 1e6 * 1.5)
        _draw(axes[0], net, d.robot, q0, f"{name}: at rest", vmax, plt)
        pc = _draw(axes[1], net, d.robot, q1, f"{name}: {steps[-1]['B'] * 1e3:.0f} mT", vmax, plt)
        fig.colorbar(pc, ax=axes[1], label="displacement (um)")
        B = np.array([st["B"] for st in steps]) * 1e3
        ax = axes[2]
        ax.plot(B, [st["opening"] * 1e3 for st in steps], "-o", ms=3, color="C0")
        ax.set(xlabel="B (mT)", ylabel="tip opening (mm)", title=title)
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(B, [st["grip_force"] * 1e3 for st in steps], "--s", ms=3, color="C3")
        ax2.set_ylabel("grip force (mN)", color="C3")
        fig.tight_layout()
        png = save_figure(fig, out / f"{fig_name}.png")
        write_csv(out / f"{fig_name}.csv", [{"B_T": st["B"], "opening_m": st["opening"],
                                             "opening_change_m": st["opening_change"],
                                             "grip_force_N": st["grip_force"]} for st in s["steps"]])
        summary[fig_name] = {"design": name, "converged": s["converged"], "message": s["message"],
                             "png": str(Path(png).name), "csv": f"{fig_name}.csv",
                             "run_folder": str(folder), "opening_change_m": steps[-1]["opening_change"],
                             "grip_force_N": steps[-1]["grip_force"], "hold_force_N": s.get("hold_force"),
                             "transport": s.get("transport")}
    summary.update(_motion_figures(out, quick, plt))
    summary["provenance"] = provenance()
    write_json(out / "robots_summary.json", summary)
    return summary


MOTION = (("fig13c_swimming", "swimmer_motion", "Fig. 13(c): the swimmer in time"),
          ("fig14c_transport", "transporter_motion", "Fig. 14: transport under the gradient"))


def _motion_figures(out, quick, plt):
    """Fig. 13(c) and the transport run from `magflex simulate` runs (``quick``: rigid
    roots, the analytic local compliance, one cycle / 0.6 of the duration)."""
    from ..robots.designfile import load_robot
    from ..robots.simulate import run

    summary = {}
    for fig_name, name, title in MOTION:
        d = load_robot(example_path(name))
        if quick:
            d.rod_options = {"local_compliance": "stokes", "joints": "rigid"}
            d.name = f"{name}-quick"
            if d.simulation.get("duration"):
                d.simulation["duration"] = 0.6 * d.simulation["duration"]   # the gradient full for 0.02 s
            d.simulation["cycles"] = 1
            if d.simulation.get("start") == "equilibrium":
                # the quick models pull in below the transporter's 200 mT: its static grip
                # would snap into contact first (minutes); 0.9 x the field
                d.robot.program = copy.copy(d.robot.program)
                d.robot.program.B = 0.9 * d.robot.program.B
        s = run(d, out=out, progress=False, animate=True)
        tr = s["trajectory"]
        t = np.array([r["t"] for r in tr])
        c = np.array([r["centroid"] for r in tr])
        B = np.array([np.linalg.norm(r["B"]) for r in tr]) * 1e3
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.0))
        ax = axes[0]
        ax.plot(t, (c[:, 0] - c[0, 0]) * 1e6, color="C0", label="centroid x")
        if tr[0].get("objects"):
            o = np.array([r["objects"][0] for r in tr])
            ax.plot(t, (o[:, 0] - o[0, 0]) * 1e6, "--", color="C2", label="bead x")
        ax.set(xlabel="t (s)", ylabel="displacement (um)", title=title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax = axes[1]
        ax.plot(t, np.array([r["opening"] for r in tr]) * 1e3, color="C0")
        ax.set(xlabel="t (s)", ylabel="tip opening (mm)", title="tails and field")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.fill_between(t, 0, B, color="C3", alpha=0.15, step="post")
        ax2.set_ylabel("|B| (mT)", color="C3")
        fig.tight_layout()
        png = save_figure(fig, out / f"{fig_name}.png")
        write_csv(out / f"{fig_name}.csv", [{"t_s": r["t"], "x_m": r["centroid"][0], "y_m": r["centroid"][1],
                                             "opening_m": r["opening"], "B_T": float(np.linalg.norm(r["B"])),
                                             "object_x_m": r["objects"][0][0] if r.get("objects") else ""}
                                            for r in tr])
        summary[fig_name] = {"design": name, "converged": s["converged"], "message": s["message"],
                             "png": str(Path(png).name), "csv": f"{fig_name}.csv",
                             "run_folder": str(out / d.name), "animation": str(out / d.name / "robot.gif"),
                             "net_displacement_m": s["net_displacement"], "speed": s["speed"],
                             "transport": s.get("transport"), "reynolds": s["reynolds"]}
    return summary
