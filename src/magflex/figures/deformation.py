"""Analogues of the paper's deformation figures (Figs. 3b, 6-8) with the rod model.

* Fig. 3(b): uniaxial Mooney-Rivlin nominal stress from the paper's constants, with the
  stable range (tangent > 0) and the zero-stress stretch marked.
* Figs. 6-8 (a): length change / bending angle of the example designs
  (``examples/compression.toml``, ``bending.toml``, ``compressive_bending.toml``) versus
  field; (b): the same for other gaps (6, 7) or strip widths (8: the paper's "thickness"
  of the polymer matrix is, for in-plane bending, the strip's in-plane width);
  (c): the deformed strip at the largest field, coloured by displacement (PNG + VTU).

The rod model is the fast reduced model; ``magflex deform --model fem`` runs the same
designs with the FEM matrix.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from ..design.designfile import design_from_dict, load_design
from ..design.materials import MATRIX_PRESETS
from ..examples import FOLDER
from ..mechanics.fit import stable_range
from ..io import outdir, progress, write_csv, write_json
from ..io.runstore import provenance
from .common import pyplot, save_figure

EXAMPLES = FOLDER   # the built-in examples (package data)


def fig3b(out):
    """Fig. 3(b): the paper's Mooney-Rivlin uniaxial stress and the stable Ogden law fitted to
    it (``silicone-stable``), with the paper law's unstable range and zero-stress stretch."""
    mr = MATRIX_PRESETS["silicone"]()
    og = MATRIX_PRESETS["silicone-stable"]()
    lam = np.linspace(0.6, 2.0, 141)
    P = mr.uniaxial_nominal_stress(lam)
    Ps = og.uniaxial_nominal_stress(lam)
    lo, hi = stable_range(mr.C10, mr.C01)
    rows = [{"stretch": l, "strain": l - 1, "nominal_stress_Pa": p,
             "stable": bool((lo is None or l > lo) and (hi is None or l < hi)),
             "silicone_stable_stress_Pa": ps}
            for l, p, ps in zip(lam, P, Ps)]
    write_csv(out / "fig03b_mooney_rivlin.csv", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(lam - 1, P / 1e3, "k-", label="silicone (paper): P = 2(l - l^-2)(C10 + C01/l)")
    ax.plot(lam - 1, Ps / 1e3, "b--", label="silicone-stable: Ogden alpha = 2, 4 (same G)")
    if lo is not None:
        ax.axvspan(lam[0] - 1, lo - 1, color="r", alpha=0.12, label=f"paper law unstable: l < {lo:.3f}")
    l0 = -mr.C01 / mr.C10
    ax.axvline(l0 - 1, color="r", ls=":", lw=1, label=f"paper law: P = 0 again at l = {l0:.3f}")
    ax.axvspan(0, 1, color="g", alpha=0.06, label="the paper's tensile test (strain < 100%)")
    ax.axhline(0, color="gray", lw=0.5)
    ax.set(xlabel="engineering strain", ylabel="nominal stress (kPa)",
           title="Fig. 3(b): silicone, C10 = 0.0308 MPa, C01 = -0.0201 MPa")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "fig03b_mooney_rivlin.png")
    return {"stable_stretch_min": lo, "zero_stress_stretch": l0, "G_Pa": mr.G,
            "silicone_stable": {"mu_Pa": list(og.mu), "alpha": list(og.alpha), "G_Pa": og.G}}


def _variant(design_path, **changes):
    from ..design.designfile import load_design

    d0 = load_design(design_path)
    raw = copy.deepcopy(d0.raw)
    for key, val in changes.items():
        sec, k = key.split(".", 1)
        if "." in k:
            k1, k2 = k.split(".")
            raw[sec][k1] = dict(raw[sec][k1], **{k2: val})
        else:
            raw[sec][k] = val
    return design_from_dict(raw, base=Path(design_path).parent, path=Path(design_path))


def _sweep(design, Bs, quick, max_unstable=12):
    from ..coupled import MagneticLoad, trace
    from ..deform import build_model

    if quick:
        design.matrix["n_elements"] = 30
    mech = build_model(design)
    load = MagneticLoad(design.particles, direction=design.field.direction, options={"rtol": 1e-5})
    # --quick: a smoke run; a sweep that snaps into contact is cut after 40 traced states
    # (the summary then says so, and the fields past the last traced state are flagged)
    # the unstable branches after a pull-in are not traced into contact (minutes each, see
    # the README); the load-controlled paths settle the snaps into their stable states
    path = trace(mech, load, B_max=float(Bs.max()), B_targets=Bs, newton_rtol=1e-4,
                 max_points=40 if quick else 2000, max_unstable=max_unstable)
    return mech, path


def _picture(mech, q, png, vtu, title):
    plt = pyplot()
    from matplotlib.collections import PolyCollection

    P0, P = np.vstack(mech.band(mech.q0)), np.vstack(mech.band(q))
    n = P.shape[0] // 2
    u = np.linalg.norm(P - P0, axis=1) * 1e6
    quads = [[P[i], P[i + 1], P[n + i + 1], P[n + i]] for i in range(n - 1)]
    val = [(u[i] + u[i + 1] + u[n + i] + u[n + i + 1]) / 4 for i in range(n - 1)]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    pc = PolyCollection(np.array(quads) * 1e3, array=np.array(val), cmap="viridis", edgecolor="none")
    ax.add_collection(pc)
    o0 = mech.outline(mech.q0)[0] * 1e3
    ax.plot(o0[:, 0], o0[:, 1], "k--", lw=0.6, label="reference")
    X = mech.particle_positions(q) * 1e3
    for x, r in zip(X, mech.particles.radii * 1e3):
        ax.add_patch(plt.Circle((x[0], x[1]), r, fill=False, color="w", lw=0.8))
    ax.autoscale()
    ax.set_aspect("equal")
    fig.colorbar(pc, ax=ax, label="|displacement| (um)")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title=title)
    fig.tight_layout()
    save_figure(fig, png)
    mech.export_vtu(q, vtu)


# (figure, example, observable, scale, y label, variants of Figs. 6-8 (b)); LAW_VARIANTS: the
# same designs with another matrix law, drawn in panel (a) (Fig. 6 with both laws)
SPECS = [
    ("fig06", "compression", "length_change", 1e6, "length change (um)",
     [("particles.layout.gap", g) for g in ("0.5 R", "1.0 R", "2.0 R")]),
    ("fig07", "bending", "bending_angle", 1.0, "bending angle (deg, ccw +)",
     [("particles.layout.gap", g) for g in ("0.5 R", "1.0 R", "2.0 R")]),
    ("fig08", "compressive_bending", "bending_angle", 1.0, "bending angle (deg, ccw +)",
     # (the row stays at y = 0.2 mm, its surface 0.02 mm from the edge of the design's
     # 0.8 mm strip: narrower strips would cut the particles)
     [("matrix.width", w) for w in ("0.8 mm", "1.0 mm", "1.2 mm")]),
]


LAW_VARIANTS = {"fig06": [("matrix.material", "silicone-stable")]}


def make_all(out, quick=False, progress_bar=None):
    out = outdir(out)
    summary = {"fig03b": fig3b(out)}
    Bmax = {"compression": 0.25, "bending": 0.1, "compressive_bending": 0.25}
    npts = 6 if quick else 26
    specs = SPECS
    jobs = [(s, v, False) for s in specs for v in ([None] + ([] if quick else s[5]))]
    jobs += [(s, v, True) for s in specs for v in LAW_VARIANTS.get(s[0], [])]
    results = {}
    for spec, var, law in progress(jobs, "Figs. 6-8", enable=progress_bar):
        fig, name, key, scale, ylabel, _ = spec
        path_toml = EXAMPLES / f"{name}.toml"
        design = load_design(path_toml) if var is None else _variant(path_toml, **{var[0]: var[1]})
        Bs = np.linspace(0.0, Bmax[name], npts)
        # a stable law snaps into contact: its unstable branches are traced into contact
        # (the snap lands on the traced contact branch)
        mech, path = _sweep(design, Bs, quick, max_unstable=None if law else 12)
        label = ("design" if var is None else f"{var[1]}" if law
                 else f"{var[0].split('.')[-1]} = {var[1]}")
        results[(fig, label)] = (mech, path)
    plt = pyplot()
    for fig, name, key, scale, ylabel, _ in specs:
        law_labels = {v[1] for v in LAW_VARIANTS.get(fig, [])}
        rows = []
        f, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        for (fg, label), (mech, path) in results.items():
            if fg != fig:
                continue
            for br, ls in (("loading", "-"), ("unloading", "--")):
                pts = getattr(path, br)
                # only converged states are drawn: an unconverged field carries the last
                # good state (flagged in the CSV), which is not a state at that field
                good = [p for p in pts if p.converged]
                B = np.array([p.B for p in good]) * 1e3
                y = np.array([p.observables[key] for p in good]) * scale
                ax = axes[0] if (label == "design" or label in law_labels) else axes[1]
                ax.plot(B, y, ls, marker="o" if br == "loading" else None, ms=3, label=f"{label} ({br})")
                for p in pts:
                    rows.append({"variant": label, "branch": br, "B_T": p.B, key: p.observables[key],
                                 "min_gap_m": p.min_gap, "converged": p.converged,
                                 "events": ";".join(e["kind"] for e in p.events)})
            summary[f"{fig}:{label}"] = {"events": path.events, "hysteresis_T": path.hysteresis,
                                         "converged": path.converged, "message": path.message}
            if label == "design" or label in law_labels:
                last = [p for p in path.loading if p.converged][-1]   # B = 0 always converges
                tag = "" if label == "design" else f"_{label.replace('-', '_')}"
                _picture(mech, last.q, out / f"{fig}c_deformed{tag}.png", out / f"{fig}c_deformed{tag}.vtu",
                         f"{name} at {last.B * 1e3:.0f} mT (rod model, {mech.mat.name})")
        for ax, t in zip(axes, (f"{fig}(a): {name}", f"{fig}(b): variants")):
            ax.set(xlabel="B (mT)", ylabel=ylabel, title=t)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
            else:                       # the quick mode runs no variants
                ax.text(0.5, 0.5, "no variants in this run\n(the full figure set has them)",
                        ha="center", va="center", transform=ax.transAxes, color="0.4")
        f.tight_layout()
        save_figure(f, out / f"{fig}_{name}.png")
        write_csv(out / f"{fig}_{name}.csv", rows)
    summary["provenance"] = provenance()
    write_json(out / "deformation_summary.json", summary)
    return summary
