"""Analogues of the paper's mechanism figures (Figs. 9-12): four iron spheres in a row.

Configurations (paper section 3.2 and the guide): R = 180 um, D = surface gap.

* Fig. 9  -- row along x, field 100 mT along +x, D in [0.2R, 2R]: forces on P3, P4.
* Fig. 10 -- same row at D = R, field 0-200 mT: forces on P3, P4.
* Fig. 11 -- row at angle theta to x (field along +x, 50 mT), theta in [0, 90] deg,
  D = 0.25R, 0.5R, 0.75R, R: torque on the row.
* Fig. 12 -- row at angle theta to the y axis, D = R, field 25/50/75/100 mT along +x.

Sign conventions.  Forces are reported "positive towards the origin" (the row is
centred on the origin; P3 and P4 lie at +x, so the value is -F_x), as in the paper.
Torque is the z component about the row's centroid, counterclockwise positive, as the
paper states; it comes out *negative* (the row is turned towards the field), so the
paper's Figs. 11-12, which show positive curves, plot its magnitude.

Each figure is computed with the exact multipole solver and the point-dipole model,
for the linear preset (``iron-linear``, mu_r = 1000) and the saturating preset
(``iron``, Froehlich-Kennelly chi0 = 1000, mu0 Ms = 2.15 T).
"""
from __future__ import annotations

import csv

import numpy as np

from ..design.particles import Particles
from ..fields import UniformField
from ..magnetics import solve
from ..io import outdir, progress, write_csv, write_json
from ..io.runstore import provenance
from .common import pyplot, save_figure

R = 180e-6
MATERIALS = ("iron-linear", "iron")
METHODS = ("multipole", "dipole")


def _row(gap_R, theta_from_x=0.0, material="iron-linear"):
    d = [np.cos(theta_from_x), np.sin(theta_from_x), 0.0]
    return Particles.row(4, gap=gap_R * R, radius=R, direction=d, material=material)


def _forces_towards_origin(res, p):
    """Positive towards the origin: -F . r_hat for P3, P4 (indices 2, 3)."""
    out = []
    for i in (2, 3):
        rhat = p.positions[i] / np.linalg.norm(p.positions[i])
        out.append(-float(res.forces[i] @ rhat))
    return out


def _scan(desc, gaps, thetas_from_x, fields, kind, progress_bar):
    """Solve every (material, method, gap, angle, field) combination: one row each.

    ``kind`` "forces" records F3, F4 (positive towards the origin); "torque" the z torque.
    """
    rows = []
    cases = [(m, meth, g, t, B) for m in MATERIALS for meth in METHODS
             for g in gaps for t in thetas_from_x for B in fields]
    for mat, meth, g, t, B in progress(cases, desc, enable=progress_bar):
        p = _row(g, np.radians(t), material=mat)
        r = solve(p, UniformField(B, [1, 0, 0]), method=meth)
        row = {"material": mat, "method": meth, "D_over_R": g, "B_T": B, "theta_from_x_deg": t}
        if kind == "forces":
            row["F3_N"], row["F4_N"] = _forces_towards_origin(r, p)
        else:
            row["torque_z_Nm"] = float(r.torque[2])
        row["converged"] = r.converged
        rows.append(row)
    return rows


def fig9(n=19, progress_bar=None):
    return _scan("Fig. 9", np.linspace(0.2, 2.0, n), [0.0], [0.1], "forces", progress_bar)


def fig10(n=21, progress_bar=None):
    return _scan("Fig. 10", [1.0], [0.0], np.linspace(0.0, 0.2, n), "forces", progress_bar)


def fig11(n=19, progress_bar=None):
    rows = _scan("Fig. 11", (0.25, 0.5, 0.75, 1.0), np.linspace(0.0, 90.0, n), [0.05], "torque",
                 progress_bar)
    for r in rows:
        r["theta_deg"] = r["theta_from_x_deg"]          # angle of the row to the field
    return rows


def fig12(n=19, progress_bar=None):
    rows = _scan("Fig. 12", [1.0], 90.0 - np.linspace(0.0, 90.0, n), (0.025, 0.05, 0.075, 0.1),
                 "torque", progress_bar)
    for r in rows:
        r["theta_deg"] = 90.0 - r["theta_from_x_deg"]   # the paper measures it from the y axis
    return rows


def _plot(rows, x, ys, group, xlabel, ylabel, title, path, scale=1.0, xscale=1.0):
    plt = pyplot()
    fig, axes = plt.subplots(1, len(MATERIALS), figsize=(11, 4.2), sharey=True)
    for ax, mat in zip(axes, MATERIALS):
        groups = sorted({r[group] for r in rows}) if group else [None]
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        ci = 0
        for yname in ys:
            for gval in groups:
                col = colors[ci % len(colors)]
                ci += 1
                for meth, ls in (("multipole", "-"), ("dipole", "--")):
                    sel = [r for r in rows if r["material"] == mat and r["method"] == meth
                           and (group is None or r[group] == gval)]
                    xv = np.array([r[x] for r in sel]) * xscale
                    yv = np.array([r[yname] for r in sel]) * scale
                    lab = f"{yname.split('_')[0]}" if len(ys) > 1 else ""
                    if group:
                        lab += f" {group.replace('_over_', '/')}={gval:g}" if group != "B_T" else f" B={gval * 1e3:g} mT"
                    ax.plot(xv, yv, ls, color=col, label=f"{lab} {meth}".strip())
        ax.set_title(f"{title} - {mat}")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[-1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def make_all(out, n=19, progress_bar=None) -> dict:
    """Compute Figs. 9-12, write CSV + PNG per figure and a summary JSON; return paths."""
    out = outdir(out)
    written = {}
    specs = [
        ("fig09_force_vs_gap", fig9, dict(x="D_over_R", ys=("F3_N", "F4_N"), group=None,
                                          xlabel="surface gap D / R", ylabel="force towards origin (mN)",
                                          title="Fig. 9: 100 mT", scale=1e3)),
        ("fig10_force_vs_field", fig10, dict(x="B_T", ys=("F3_N", "F4_N"), group=None,
                                             xlabel="applied field B (mT)", ylabel="force towards origin (mN)",
                                             title="Fig. 10: D = R", scale=1e3, xscale=1e3)),
        ("fig11_torque_vs_angle_gap", fig11, dict(x="theta_deg", ys=("torque_z_Nm",), group="D_over_R",
                                                  xlabel="angle of row to field (deg)",
                                                  ylabel="torque T_z (uN m), ccw +",
                                                  title="Fig. 11: 50 mT", scale=1e6)),
        ("fig12_torque_vs_angle_field", fig12, dict(x="theta_deg", ys=("torque_z_Nm",), group="B_T",
                                                    xlabel="angle of row to y axis (deg)",
                                                    ylabel="torque T_z (uN m), ccw +",
                                                    title="Fig. 12: D = R", scale=1e6)),
    ]
    summary = {}
    for name, fn, plot_kw in specs:
        rows = fn(n=n, progress_bar=progress_bar)
        csv_path = write_csv(out / f"{name}.csv", rows)
        png_path = _plot(rows, path=out / f"{name}.png", **plot_kw)
        written[name] = {"csv": str(csv_path), "png": str(png_path)}
        summary[name] = {"points": len(rows), "all_converged": all(r["converged"] for r in rows)}
    summary.update(_findings(out))
    not_converged = []
    for name in written:
        with open(written[name]["csv"], newline="") as fh:
            not_converged += [f"{name} row {k + 2}" for k, r in enumerate(csv.DictReader(fh))
                              if r["converged"] != "True"]
    write_json(out / "magnetics_summary.json", {"files": written, "summary": summary,
                                                 "not_converged": not_converged,
                                                 "converged": not not_converged,
                                                 "provenance": provenance(),
                                                 "units": {"force": "N", "torque": "N*m", "B": "T"}})
    return written


def _findings(out):
    """Checks of the paper's qualitative claims, recorded in the summary."""
    import csv

    def load(name):
        with (out / f"{name}.csv").open() as fh:
            return list(csv.DictReader(fh))
    f9 = [r for r in load("fig09_force_vs_gap") if r["method"] == "multipole" and r["material"] == "iron-linear"]
    F4 = np.array([float(r["F4_N"]) for r in f9])
    F3 = np.array([float(r["F3_N"]) for r in f9])
    f11 = [r for r in load("fig11_torque_vs_angle_gap") if r["method"] == "multipole"
           and r["material"] == "iron-linear" and float(r["D_over_R"]) == 1.0]
    th = np.array([float(r["theta_deg"]) for r in f11])
    T = np.array([float(r["torque_z_Nm"]) for r in f11])
    return {"findings": {
        "fig9_force_decreases_with_gap": bool(np.all(np.diff(F4) < 0)),
        "fig9_F4_over_F3_at_0.2R": float(F4[0] / F3[0]),
        "fig11_peak_angle_deg": float(th[np.argmax(np.abs(T))]),
        "fig11_torque_sign": "negative (turns the row towards the field)" if T[len(T) // 2] < 0 else "positive",
    }}
