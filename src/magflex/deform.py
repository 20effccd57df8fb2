"""``magflex deform``: design file -> mechanics model -> traced field sweep -> outputs.

Outputs in ``out/<name>/`` (written as the sweep runs, so an interrupted run resumes):
``trace.jsonl`` (every traced state, one JSON per line, first line = run signature),
``steps.json`` / ``steps.csv`` (loading and unloading states at the requested fields),
``deformation.png`` (curves + deformed shapes), ``deformed_<k>.vtu`` (ParaView).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .coupled import MagneticLoad, PathPoint, trace
from .coupled.system import DEFAULT_GAP_FLOOR
from .errors import MagflexInputError
from .io import outdir, write_csv, write_json


def build_model(design, model: str | None = None):
    """Mechanics model for the design's [matrix] section (``model`` overrides its kind)."""
    m = dict(design.matrix)
    if not m:
        raise MagflexInputError("the design file has no [matrix] section: `deform` needs the matrix "
                                "shape, size, material and boundary condition")
    kind = model or m.get("model", "rod")
    if kind == "rod":
        from .mechanics.rod import RodModel

        if m.get("shape", "strip") != "strip":
            raise MagflexInputError("Input model 'rod' needs matrix.shape = 'strip'; instead received "
                                    f"{m.get('shape')!r}")
        return RodModel(design.particles, m["length"], m["width"], m["thickness"], m["material"],
                        bc=m.get("bc", "clamped"), n_elements=m.get("n_elements", 80))
    if kind in ("fem", "fem3d"):
        from .mechanics.fem import FEMMechanics, Outline, Strip

        geo = (Strip(m["length"], m["width"], m["thickness"]) if m.get("shape", "strip") == "strip"
               else Outline(m["outline"], m["thickness"]))
        opts = {k: m[k] for k in ("maxh", "order") if k in m}
        return FEMMechanics(geo, design.particles, material=m["material"], dim=3 if kind == "fem3d" else 2,
                            bc=m.get("bc", "clamped"), **opts)
    raise MagflexInputError(f"Input model must be 'rod', 'fem' or 'fem3d'; instead received {kind!r}")


def _jsonable(d):
    """A model's calibration record as plain JSON types (the rod's FEM calibration: fitted
    section factors, neutral-axis shift, 3D and rod end responses; SI units)."""
    return json.loads(json.dumps(d, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def _signature(design, sweep, kind, method, gap_floor, mech=None):
    """Fingerprint of a sweep: a run resumes only the output of the same one.  It includes
    the built model's class, size and calibration, so that states traced by another version
    of a model (e.g. a rod with other calibrated sections) are not resumed."""
    def rounded(v):   # (threaded FEM assembly can change the last bits between runs)
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items() if k != "time_s"}
        if isinstance(v, list):
            return [rounded(x) for x in v]
        return float(f"{v:.6g}") if isinstance(v, float) else v

    model_id = None if mech is None else {
        "class": type(mech).__name__, "n": int(mech.n),
        "calibration": rounded(_jsonable(getattr(mech, "calibration", {})))}
    raw = json.dumps({"design": design.raw, "sweep": np.asarray(sweep).tolist(), "model": kind,
                      "method": method, "gap_floor": str(gap_floor), "model_id": model_id},
                     sort_keys=True, default=str)
    return hashlib.sha256(raw.encode()).hexdigest()[:16]


def _point_to_json(p: PathPoint, t):
    return {"B": p.B, "q": p.q.tolist(), "positions": p.positions.tolist(), "forces": p.forces.tolist(),
            "stable": p.stable, "min_gap": p.min_gap, "s": p.s, "tB": p.tB, "iterations": p.iterations,
            "residual": p.residual, "converged": p.converged, "events": p.events,
            "observables": p.observables, "t": np.asarray(t).tolist()}


def _point_from_json(d):
    p = PathPoint(B=d["B"], q=np.array(d["q"]), positions=np.array(d["positions"]),
                  forces=np.array(d["forces"]), stable=d["stable"], min_gap=d["min_gap"], s=d["s"],
                  tB=d["tB"], iterations=d["iterations"], residual=d["residual"],
                  converged=d["converged"], events=d["events"], observables=d["observables"])
    return p, np.array(d["t"])


def run(design, sweep, out="out", model=None, method=None, gap_floor=None, progress=None,
        resume=True, vtu=True, plot=True):
    """Run a field sweep (T values) on a design; returns (path, summary dict)."""
    if isinstance(sweep, str):
        from .units import parse_sweep

        sweep = parse_sweep(sweep)
    sweep = np.asarray(sweep, dtype=float)
    kind = model or design.matrix.get("model", "rod")
    method = method or design.deform.get("method", design.solver.get("method", "multipole"))
    gap_floor = gap_floor or design.deform.get("gap_floor", DEFAULT_GAP_FLOOR)
    opts = {k: v for k, v in design.solver.items() if k != "method"} if method == design.solver.get("method", "multipole") else {}
    mech = build_model(design, kind)
    direction = getattr(design.field, "direction", np.array([1.0, 0, 0]))
    if not getattr(design.field, "uniform", False):
        raise MagflexInputError("`deform` sweeps a uniform field: the design's [field] must have no gradient")
    load = MagneticLoad(design.particles, direction=direction, method=method, options=opts)
    folder = outdir(Path(out) / (design.name or "design"))
    sig = _signature(design, sweep, kind, method, gap_floor, mech)
    jl = folder / "trace.jsonl"
    previous = None
    if resume and jl.exists():
        lines = jl.read_text().splitlines()
        if lines and json.loads(lines[0]).get("signature") == sig and len(lines) > 2:
            previous = [_point_from_json(json.loads(l)) for l in lines[1:]]
    if previous is None:
        jl.write_text(json.dumps({"signature": sig, "units": {"B": "T", "q": "SI", "positions": "m"}}) + "\n")
    fh = jl.open("a")

    def cb(p, t):
        fh.write(json.dumps(_point_to_json(p, t), default=float) + "\n")
        fh.flush()

    try:
        path = trace(mech, load, B_max=float(sweep.max()), B_targets=sweep, gap_floor=gap_floor,
                     progress=progress, callback=cb, resume=previous)
    finally:
        fh.close()
    steps = [_step(p, design.particles.positions) for p in path.loading]
    unl = [_step(p, design.particles.positions) for p in path.unloading]
    summary = {"design": str(design.path) if design.path else design.name, "model": kind, "method": method,
               "converged": path.converged, "message": path.message, "events": path.events,
               "hysteresis_T": path.hysteresis, "steps": steps, "unloading": unl,
               "resumed_from_points": len(previous) if previous else 0,
               "time_s": path.info["time_s"], "magnetic_evaluations": path.info["magnetic_evaluations"],
               "model_calibration": _jsonable(getattr(mech, "calibration", {})),
               "units": {"B": "T", "length_change": "m", "bending_angle": "deg",
                         "particle_positions": "m", "min_gap": "m"}}
    write_json(folder / "steps.json", summary)
    write_csv(folder / "steps.csv", [{"branch": br, **{k: v for k, v in s_.items() if k != "particle_positions"},
                                     "events": ";".join(e["kind"] for e in s_["events"])}
                                    for br, lst in (("loading", steps), ("unloading", unl)) for s_ in lst])
    if vtu:
        ok = [k for k, p in enumerate(path.loading) if p.converged]   # (B = 0 always is)
        for k in sorted({ok[0], ok[len(ok) // 2], ok[-1]}):
            mech.export_vtu(path.loading[k].q, folder / f"deformed_{k:02d}.vtu")
    if plot:
        plot_path(mech, path, folder / "deformation.png", title=design.name)
    return path, summary


def _step(p, X0):
    d = {"B": p.B, "length_change": p.observables.get("length_change"),
         "bending_angle": p.observables.get("bending_angle"),
         "min_stretch": p.observables.get("min_stretch"),
         "particle_positions": p.positions.tolist(),
         "max_particle_displacement": float(np.max(np.linalg.norm(p.positions - X0, axis=1))),
         "min_gap": p.min_gap, "converged": p.converged, "stable": p.stable, "events": p.events}
    return d


def plot_path(mech, path, png, title=""):
    from .figures.common import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for branch, ls in (("loading", "-o"), ("unloading", "--s")):
        pts = [p for p in getattr(path, branch) if p.converged]   # unconverged: last good state
        B = np.array([p.B for p in pts]) * 1e3
        axes[0].plot(B, [p.observables.get("length_change", np.nan) * 1e6 for p in pts], ls, ms=3, label=branch)
        axes[1].plot(B, [p.observables.get("bending_angle", np.nan) for p in pts], ls, ms=3, label=branch)
    for e in path.events:
        if e["kind"] == "limit_point":
            for ax in axes[:2]:
                ax.axvline(e["B"] * 1e3, color="r", lw=0.8, alpha=0.6)
    axes[0].set(xlabel="B (mT)", ylabel="length change (um)", title=f"{title}: compression")
    axes[1].set(xlabel="B (mT)", ylabel="bending angle (deg, ccw +)", title="bending")
    for ax in axes[:2]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[2]
    good = [p for p in path.loading if p.converged]
    sel = [good[k] for k in sorted({0, len(good) // 2, len(good) - 1})]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, p in enumerate(sel):
        col = colors[k % len(colors)]
        for j, line in enumerate(mech.outline(p.q)):
            o = np.asarray(line) * 1e3
            ax.plot(o[:, 0], o[:, 1], lw=0.8, color=col, label=f"{p.B * 1e3:.0f} mT" if j == 0 else None)
        R = mech.particles.radii
        for X, r in zip(p.positions * 1e3, R * 1e3):
            ax.add_patch(plt.Circle((X[0], X[1]), r, fill=False, color=col, lw=0.8))
    ax.set_aspect("equal")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title="deformed shapes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=130)
    plt.close(fig)
    return png
