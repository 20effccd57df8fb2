"""``magflex robot``: a robot design -> rod network -> quasi-static field sweep -> outputs.

The field program (at ``time``) is scaled so that its uniform part has the magnitude of each
field of the sweep (gradient and magnets scaled with it: :func:`~magflex.coupled.load.program_field`);
the coupled solver traces the path with continuation, as ``magflex deform`` does, with the
same journal, resume and exit status (0 converged, 3 not, 2 bad input).

Outputs in ``out/<name>/``: ``run.json``, ``journal.jsonl``, ``calibration.json`` (the
arms' 3D calibrations), ``steps.json`` / ``steps.csv`` (per requested field: ``B`` T,
``opening`` m (distance between the first two arms' tips), ``opening_change`` m,
``grip_force`` N (total normal force on the objects), ``contact_force`` N (all contacts,
arms included), ``contact``, ``tips`` m, ``particle_positions`` m, ``net_magnetic_force``
N, ``converged``, ``stable``, ``events``, ``q``: the network's coordinates), ``hold_force`` N
at the largest converged field
(with an object), ``transport`` (the floor balance, :func:`floor_balance`), ``robot.png``
and ``robot_<k>.vtu`` + ``robot.pvd``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..coupled import MagneticLoad, trace
from ..coupled.load import program_field
from ..errors import MagflexInputError
from ..io import write_csv, write_json
from ..io.checkpoint import checkpoint
from ..io.plot import pyplot, save_figure
from ..io.runstore import RunStore, signature

G_EARTH = 9.81   # m/s^2
MAX_UNSTABLE = 4  # unstable states traced past a fold before the trace stops (see run)


def polygon_area(P) -> float:
    P = np.asarray(P, float)
    x, y = P[:, 0], P[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def body_mass_volume(net) -> tuple[float, float]:
    """(mass kg, volume m^3) of the body: matrix of the arms and the base (its outline times
    the arms' thickness), the particles' excess mass over the matrix they displace."""
    rho = net.mat.density
    t = max(a.thickness for a in net.arms)
    V = sum(a.length * a.width * a.thickness for a in net.arms)
    if net.base is not None:
        V += polygon_area(net.base) * t
    m = rho * V
    for R, mat in zip(net.particles.radii, net.particles.materials):
        m += (mat.density - rho) * 4.0 / 3.0 * np.pi * R ** 3
    return float(m), float(V)


def floor_balance(robot, net, X, B, environment, method="multipole", options=None):
    """The transporter's floor balance at particle centres X and field B (T).

    Assumed floor: horizontal (the robot's plane), the robot and a held object resting on
    it with gravity along -z, static friction ``floor_friction`` on their submerged weight
    (weight less buoyancy in a fluid of ``fluid_density``).  The in-plane magnetic force on
    the particles moves them once it exceeds that friction.  The threshold gradient is the
    axial gradient (T/m, along the robot's axis) whose force equals it: the gradient force
    at fixed uniform field is linear in the gradient (F = (m . grad) B, m set by the uniform
    field), probed with 1 T/m and scaled.  Returns a dict, SI."""
    from ..fields.program import FieldProgram
    from ..magnetics import solve

    opts = dict(options or {})
    p = net.particles.moved(X)
    m_body, V_body = body_mass_volume(net)
    m_obj = sum(o.mass for o in robot.objects)
    V_obj = sum(o.volume for o in robot.objects)
    rho_f = float(environment.get("fluid_density", 1000.0))
    g = G_EARTH if environment.get("gravity", True) else 0.0
    W = (m_body + m_obj - rho_f * (V_body + V_obj)) * g
    mu_s = float(environment.get("floor_friction", 0.5))
    ax = np.array([robot.axis[0], robot.axis[1], 0.0])
    direction = robot.program.at(0.0).B0
    direction = direction / np.linalg.norm(direction) if np.linalg.norm(direction) > 0 else ax
    base = solve(p, FieldProgram(B, direction).at(0.0), method=method, **opts).forces.sum(axis=0)
    probe = solve(p, FieldProgram(B, direction, gradient=1.0, gradient_axis=ax).at(0.0), method=method,
                  **opts).forces.sum(axis=0)
    per_T_per_m = float((probe - base) @ ax)
    scale = B / robot.program.amplitude if robot.program.amplitude > 0 else B
    actual = solve(p, robot.program.at(0.0, scale=scale), method=method, **opts).forces.sum(axis=0)
    F_plane = float(np.linalg.norm(actual[:2]))
    return {"body_mass_kg": m_body, "object_mass_kg": m_obj, "submerged_weight_N": W,
            "floor_friction": mu_s, "friction_limit_N": mu_s * max(W, 0.0),
            "net_magnetic_force_N": actual.tolist(), "moves": bool(F_plane > mu_s * max(W, 0.0)),
            "force_per_gradient_N_per_T_per_m": per_T_per_m,
            "uniform_field_net_force_N": base.tolist(),
            "threshold_gradient_T_per_m": (mu_s * max(W, 0.0) / abs(per_T_per_m)
                                           if per_T_per_m != 0 else float("inf"))}


MODELS = ("rod", "fem", "fem3d")
MODEL_NAMES = {"rod": "rod-network", "fem": "fem-2d", "fem3d": "fem-3d"}


def _check_model(model):
    if model not in MODELS:
        raise MagflexInputError(f"Input model must be one of {', '.join(MODELS)}; instead received {model!r}")


def build_model(design, model="rod"):
    """The body's mechanics: ``"rod"`` the rod network (calibrated arms and roots, contact
    with the objects and between the arms), ``"fem"`` / ``"fem3d"`` the whole body as a 2D
    plane-stress / 3D FEM solid clamped on the base's back face, with contact on the objects
    (:mod:`magflex.robots.fembody`)."""
    robot = design.robot
    if model == "rod":
        return robot.network(contact_stiffness=getattr(design, "contact_stiffness", None),
                             **getattr(design, "rod_options", {}))
    _check_model(model)
    from .fembody import MODELS as FEM_DIMS, RobotFEM

    return RobotFEM(robot, dim=FEM_DIMS[model], contact_stiffness=getattr(design, "contact_stiffness", None))


def run(design, sweep=None, out="out", method=None, progress=None, resume=True, vtu=True,
        plot=True, model="rod"):
    """Sweep a :class:`~magflex.robots.designfile.RobotDesign` with the mechanics ``model``
    (:func:`build_model`); returns (path, summary)."""
    from ..mechanics.rod import calibration as rodcal
    from ..units import parse_sweep

    robot = design.robot
    if sweep is None:
        sweep = design.sweep
    if isinstance(sweep, str):
        sweep = parse_sweep(sweep)
    sweep = np.asarray(sweep, float).ravel()
    if sweep.size == 0 or not np.all(np.isfinite(sweep)) or np.any(sweep < 0) or not sweep.max() > 0:
        raise MagflexInputError(f"Input sweep must be non-negative fields with a positive largest one; "
                                f"instead received {sweep.tolist()}")
    file_method = design.solver.get("method", "multipole")
    method = method or file_method
    opts = {k: v for k, v in design.solver.items() if k != "method"} if method == file_method else {}
    _check_model(model)
    sig = signature({"robot": robot.describe(), "sweep": sweep.tolist(), "method": method, "model": model,
                     "rod_options": getattr(design, "rod_options", {}),
                     "contact_stiffness": getattr(design, "contact_stiffness", None),
                     "options": opts, "gap_floor": str(design.gap_floor), "time": design.time,
                     "environment": design.environment})
    store = RunStore(Path(out) / design.name, sig, resume=resume,
                     meta={"design": str(design.path) if design.path else design.name,
                           "model": MODEL_NAMES[model], "method": method})
    try:
        done = store.finished()
        if done is not None:
            summary = json.loads(store.path("steps.json").read_text())
            summary["resumed"] = "complete run reused (nothing recomputed)"
            summary["notes"] = store.notes + ["the run in this folder is complete: its result is "
                                              "returned without computing"]
            return None, summary
        cal_file = store.path("calibration.json")
        from ..mechanics.rod import joints as rodjoints

        if cal_file.exists():
            try:
                for rec in json.loads(cal_file.read_text()):
                    (rodjoints.preload_joints if "joints_key" in rec else rodcal.preload_calibration)(rec)
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                store.notes.append(f"{cal_file} is not a list of calibration records: recomputed")
        net = build_model(design, model)
        recs = [rodcal.export_calibration(k) for k in dict.fromkeys(net.calibration_keys) if k]
        if net.joints_key is not None:
            recs.append(rodjoints.export_joints(net.joints_key))
        recs = [r for r in recs if r is not None]
        if recs:
            write_json(cal_file, recs)
        load = MagneticLoad(net.particles, method=method, options=opts,
                            field=program_field(robot.program, design.time))
        resumed = store.resume_records()
        n_prev = len(resumed["points"]) + len(resumed["steps"])
        # past a pull-in the unstable branch runs back down towards contact at ever smaller
        # gaps (multipole degrees of 40 and more, minutes per state for two rows): a few
        # unstable states locate the fold, and load control settles the snap into contact
        path = trace(net, load, B_max=float(sweep.max()), B_targets=sweep, gap_floor=design.gap_floor,
                     progress=progress, journal=store, resume=resumed, max_unstable=MAX_UNSTABLE)
        return path, _outputs(design, robot, net, path, store, method, opts, n_prev, cal_file, vtu, plot,
                              MODEL_NAMES[model])
    finally:
        store.close()


def _step(net, p):
    o = p.observables or {}
    return {"B": p.B, "opening": o.get("opening"), "opening_change": o.get("opening_change"),
            "grip_force": o.get("grip_force", 0.0), "contact_force": o.get("contact_force", 0.0),
            "contact": bool(o.get("contact_count", 0.0) > 0),
            "tips": net.tips(p.q).tolist(), "particle_positions": p.positions.tolist(),
            "net_magnetic_force": np.asarray(p.forces).sum(axis=0).tolist(),
            "min_gap": p.min_gap, "converged": p.converged, "stable": p.stable, "events": p.events,
            "observables": o, "q": np.asarray(p.q, float).tolist()}


def _outputs(design, robot, net, path, store, method, opts, n_prev, cal_file, vtu, plot, model_name):
    steps = [_step(net, p) for p in path.loading]
    unl = [_step(net, p) for p in path.unloading]
    # a grip that is lost along the loading (an object that slips out) is an event, not a
    # failure: the first requested field without object contact after one with it
    for prev, cur in zip(steps, steps[1:]):
        if prev["converged"] and cur["converged"] and prev["grip_force"] > 0 and cur["grip_force"] == 0:
            cur["events"] = list(cur["events"]) + [{"kind": "grip_lost", "B": cur["B"],
                                                    "after_B": prev["B"]}]
    good = [p for p in path.loading if p.converged]
    last = good[-1]
    hold = None
    if robot.objects and net.contact is not None:
        pull = robot.axis           # out of the jaws: towards their open end (+axis)
        rep = net.contact.report(last.q)
        out_ = net.contact.hold_force(last.q, pull)
        push = float(np.asarray(rep["object_force"][0]) @ pull)
        hold = {"B": last.B, "direction": pull.tolist(), "hold_force_N": out_,
                "hold_force_back_N": net.contact.hold_force(last.q, -pull),
                "grip_force_N": rep["object_normal_force"], "object_force_N": rep["object_force"][0],
                # the contacts lie behind the object's equator: their normal forces alone push
                # it out of the jaws (the holder or the floor carries object_force)
                "squeezed_out": bool(rep["object_normal_force"] > 0 and out_ == 0.0 and push > 0)}
        if hold["squeezed_out"]:
            steps[-1]["events"] = list(steps[-1]["events"]) + [
                {"kind": "object_squeezed_out", "B": last.B, "push_N": push}]
    transport = None
    if robot.template == "transporter" or np.any(robot.program.G) or robot.program.sources:
        transport = floor_balance(robot, net, last.positions, last.B, design.environment, method, opts)
    summary = {"design": str(design.path) if design.path else design.name, "model": model_name,
               "template": robot.template, "method": method, "converged": path.converged,
               "status": path.status, "message": path.message, "last_converged_B": last.B,
               "events": path.events, "hysteresis_T": path.hysteresis, "steps": steps,
               "unloading": unl, "hold": hold,
               "hold_force": None if hold is None else hold["hold_force_N"], "transport": transport,
               "resumed": f"from {n_prev} journal records" if n_prev else None,
               "notes": store.notes, "counters": path.counters, "time_s": path.info["time_s"],
               "robot": robot.describe(),
               "units": {"B": "T", "opening": "m", "grip_force": "N", "contact_force": "N",
                         "tips": "m", "particle_positions": "m", "net_magnetic_force": "N",
                         "hold_force": "N", "time_s": "s", "bending_angle": "deg"}}
    write_json(store.path("steps.json"), summary)
    write_csv(store.path("steps.csv"), [
        {"branch": br, "B_T": s["B"], "opening_m": s["opening"], "opening_change_m": s["opening_change"],
         "grip_force_N": s["grip_force"], "contact_force_N": s["contact_force"], "contact": s["contact"],
         "converged": s["converged"], "stable": s["stable"],
         "events": ";".join(e["kind"] for e in s["events"])}
        for br, lst in (("loading", steps), ("unloading", unl)) for s in lst])
    files = ["steps.json", "steps.csv"]
    checkpoint("outputs")
    if vtu:
        from ..deform import write_vtu_series

        files += write_vtu_series(net, path, store, "robot", "robot")
    if plot:
        plot_robot(net, robot, path, store.path("robot.png"), title=design.name)
        files.append("robot.png")
    store.complete(files + ["calibration.json"] * cal_file.exists())
    return summary


def plot_robot(net, robot, path, png, title=""):
    """Shapes at three fields (with the objects) and opening / grip force versus field."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    good = [p for p in path.loading if p.converged]
    ax = axes[0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, p in enumerate([good[j] for j in sorted({0, len(good) // 2, len(good) - 1})]):
        col = colors[k % len(colors)]
        for j, line in enumerate(net.outline(p.q)):
            o = np.asarray(line) * 1e3
            ax.plot(o[:, 0], o[:, 1], lw=0.9, color=col, label=f"{p.B * 1e3:.0f} mT" if j == 0 else None)
        for X, r in zip(p.positions * 1e3, net.particles.radii * 1e3):
            ax.add_patch(plt.Circle((X[0], X[1]), r, fill=False, color=col, lw=0.7))
    for obj in robot.objects:
        o = obj.outline() * 1e3
        ax.fill(o[:, 0], o[:, 1], color="0.7", alpha=0.6, label=obj.name)
    ax.set_aspect("equal")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title=f"{title}: shapes (field along "
           f"{np.round(robot.program.direction, 3).tolist()})")
    ax.legend(fontsize=8)
    B = np.array([p.B for p in good]) * 1e3
    axes[1].plot(B, [p.observables.get("opening", np.nan) * 1e3 for p in good], "-o", ms=3)
    axes[1].set(xlabel="B (mT)", ylabel="tip opening (mm)", title="opening between the arm tips")
    axes[2].plot(B, [p.observables.get("grip_force", 0.0) * 1e3 for p in good], "-o", ms=3, label="on objects")
    axes[2].plot(B, [p.observables.get("contact_force", 0.0) * 1e3 for p in good], "--", label="all contacts")
    axes[2].set(xlabel="B (mT)", ylabel="normal force (mN)", title="grip force")
    axes[2].legend(fontsize=8)
    for a in axes[1:]:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, png)
