"""``magflex deform``: design -> mechanics model -> traced field sweep -> outputs.

Inputs: a :class:`~magflex.design.designfile.Design` with a ``[matrix]`` section and a
uniform ``[field]`` (its direction; its magnitude is swept), the sweep (T, or a string
``"0:250 mT:26"``), the model (``rod``, ``fem`` = 2D plane stress, ``fem3d``) and the
magnetic method.

Outputs in ``out/<name>/`` (see :class:`magflex.io.runstore.RunStore`): ``run.json`` (the
run's signature; ``complete`` once every file is written), ``journal.jsonl`` (every traced
and every load-controlled state as it is computed: a killed run resumes from it and repeats
the uninterrupted run exactly), ``calibration.json`` (the rod's 3D calibration, reused by
a resumed run), ``steps.json`` / ``steps.csv`` (loading and unloading states at the
requested fields: ``B`` T, ``length_change`` m, ``bending_angle`` deg,
``particle_positions`` m, ``min_gap`` m, ``converged``, ``stable``, ``events``),
``deformation.png``, ``deformed_<k>.vtu`` (every converged loading state) and
``deformation.pvd`` (ParaView collection over the field).  A complete run re-run with the
same folder returns its saved result without computing.

``converged`` is True only if every requested state converged; the command exits 3
otherwise (each unconverged field carries the last good state, flagged, and the reason).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .coupled import MagneticLoad, trace
from .coupled.system import DEFAULT_GAP_FLOOR
from .errors import MagflexInputError
from .io import write_csv, write_json, write_pvd
from .io.checkpoint import checkpoint
from .io.plot import pyplot, save_figure
from .io.runstore import RunStore, signature
from .units import parse_sweep
from .validate import unit_vector

MODELS = ("rod", "fem", "fem3d")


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
    raise MagflexInputError(f"Input model must be one of {', '.join(MODELS)}; instead received {kind!r}")


def _jsonable(d):
    """A model's calibration record as plain JSON types (SI units)."""
    return json.loads(json.dumps(d, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def run(design, sweep, out="out", model=None, method=None, gap_floor=None, direction=None,
        progress=None, resume=True, vtu=True, plot=True):
    """Run a field sweep on a design; returns (path, summary).

    ``path`` is the :class:`~magflex.coupled.EquilibriumPath` (None when a complete run in
    the output folder was reused); ``summary`` the dict written to ``steps.json``.
    ``direction`` overrides the design's field direction; ``resume=False`` ignores a
    previous run in the folder.
    """
    if isinstance(sweep, str):
        sweep = parse_sweep(sweep)
    sweep = np.asarray(sweep, dtype=float).ravel()
    if sweep.size == 0 or not np.all(np.isfinite(sweep)) or np.any(sweep < 0) or not sweep.max() > 0:
        raise MagflexInputError(f"Input sweep must be non-negative fields with a positive largest one; "
                                f"instead received {sweep.tolist()}")
    kind = model or design.matrix.get("model", "rod")
    if kind not in MODELS:
        raise MagflexInputError(f"Input model must be one of {', '.join(MODELS)}; instead received {kind!r}")
    file_method = design.solver.get("method", "multipole")
    method = method or design.deform.get("method", file_method)
    gap_floor = gap_floor or design.deform.get("gap_floor", DEFAULT_GAP_FLOOR)
    opts = {k: v for k, v in design.solver.items() if k != "method"} if method == file_method else {}
    if "rtol" in design.deform:
        opts["rtol"] = design.deform["rtol"]
    if not getattr(design.field, "uniform", False):
        raise MagflexInputError("`deform` sweeps a uniform field: the design's [field] must have no gradient")
    direction = (unit_vector(direction, "direction") if direction is not None
                 else getattr(design.field, "direction", np.array([1.0, 0, 0])))
    name = design.name or "design"
    sig = signature({"design": design.raw, "sweep": sweep.tolist(), "model": kind, "method": method,
                     "options": opts, "gap_floor": str(gap_floor), "direction": list(map(float, direction))})
    store = RunStore(Path(out) / name, sig, resume=resume,
                     meta={"design": str(design.path) if design.path else name, "model": kind,
                           "method": method})
    done = store.finished()
    if done is not None:
        summary = json.loads(store.path("steps.json").read_text())
        summary["resumed"] = "complete run reused (nothing recomputed)"
        summary["notes"] = store.notes + ["the run in this folder is complete: its result is "
                                          "returned without computing"]
        store.close()
        return None, summary
    try:
        return _run(design, sweep, store, kind, method, opts, gap_floor, direction, progress,
                    vtu, plot)
    finally:
        store.close()


def _run(design, sweep, store, kind, method, opts, gap_floor, direction, progress, vtu, plot):
    from .mechanics.rod import calibration as rodcal

    cal_file = store.path("calibration.json")
    if cal_file.exists():
        try:
            rodcal.preload_calibration(json.loads(cal_file.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            store.notes.append(f"{cal_file} is not a calibration record: recomputed")
    mech = build_model(design, kind)
    key = getattr(mech, "calibration_key", None)
    if key is not None:
        rec = rodcal.export_calibration(key)
        if rec is not None:
            write_json(cal_file, rec)
    load = MagneticLoad(design.particles, direction=direction, method=method, options=opts)
    resumed = store.resume_records()
    n_prev = len(resumed["points"]) + len(resumed["steps"])
    path = trace(mech, load, B_max=float(sweep.max()), B_targets=sweep, gap_floor=gap_floor,
                 progress=progress, journal=store, resume=resumed)
    X0 = design.particles.positions
    steps = [_step(p, X0) for p in path.loading]
    unl = [_step(p, X0) for p in path.unloading]
    last_good = max((p.B for p in path.loading if p.converged), default=0.0)
    summary = {"design": str(design.path) if design.path else design.name, "model": kind,
               "method": method, "converged": path.converged, "status": path.status,
               "message": path.message, "last_converged_B": last_good,
               "trace_complete": path.trace_complete, "events": path.events,
               "hysteresis_T": path.hysteresis, "steps": steps, "unloading": unl,
               "resumed": f"from {n_prev} journal records" if n_prev else None,
               "notes": store.notes, "counters": path.counters,
               "time_s": path.info["time_s"], "magnetic_evaluations": path.info["magnetic_evaluations"],
               "model_calibration": _jsonable(getattr(mech, "calibration", {})),
               "units": {"B": "T", "length_change": "m", "bending_angle": "deg",
                         "particle_positions": "m", "min_gap": "m", "time_s": "s"}}
    files = ["steps.json", "steps.csv"]
    write_json(store.path("steps.json"), summary)
    write_csv(store.path("steps.csv"), [{"branch": br, **{k: v for k, v in s_.items() if k != "particle_positions"},
                                         "events": ";".join(e["kind"] for e in s_["events"])}
                                        for br, lst in (("loading", steps), ("unloading", unl)) for s_ in lst])
    checkpoint("outputs")
    good = [k for k, p in enumerate(path.loading) if p.converged]     # (B = 0 always is)
    shown = sorted({good[0], good[len(good) // 2], good[-1]})
    # the models solve warm-started: visit the reported states in order (the FEM matrix
    # cannot jump from the reference to a large deformation in one solve)
    for k in range(len(path.loading) if vtu else shown[-1] + 1):
        if path.loading[k].converged:
            mech.internal(path.loading[k].q, tangent=False)
    if vtu:
        files += write_vtu_series(mech, path, store, "deformed", "deformation")
    if plot:
        plot_path(mech, path, store.path("deformation.png"), title=design.name)
        files.append("deformation.png")
    store.complete(files + ["calibration.json"] * cal_file.exists())
    return path, summary


def write_vtu_series(model, path, store, prefix, pvd):
    """Every converged loading state as ``<prefix>_<k>.vtu`` and a ParaView collection
    ``<pvd>.pvd`` over the field (its "time" is the field in T: the slider of a PVD series
    steps through the sweep); returns the file names."""
    series = []
    for k, p in enumerate(path.loading):
        if p.converged:
            written = Path(model.export_vtu(p.q, store.path(f"{prefix}_{k:02d}.vtu")))
            series.append((p.B, written.name))
    write_pvd(store.path(f"{pvd}.pvd"), series)
    return [name for _, name in series] + [f"{pvd}.pvd"]


def _step(p, X0):
    obs = p.observables or {}
    return {"B": p.B, "length_change": obs.get("length_change"),
            "bending_angle": obs.get("bending_angle"), "min_stretch": obs.get("min_stretch"),
            "particle_positions": p.positions.tolist(),
            "max_particle_displacement": float(np.max(np.linalg.norm(p.positions - X0, axis=1))),
            "min_gap": p.min_gap, "converged": p.converged, "stable": p.stable, "events": p.events}


def plot_path(mech, path, png, title=""):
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
    return save_figure(fig, png)
