"""``magflex simulate``: a robot design in time (dynamics, fluid, floor) -> trajectory,
plots, animation, VTU series.

The robot's rod network (as ``magflex robot`` builds it: calibrated arms and roots) with a
free base (``[simulation] free = true``, default) moves under the field program from t = 0
over ``cycles`` periods of the program (or ``[simulation] duration`` for a program without
a period), integrated by :mod:`magflex.robots.integrator` with the equations of motion of
:mod:`magflex.robots.dynamics`.  An ``[object]`` moves as a rigid body of its own
(translation; experimental: impacts of the arms on it cost many small steps).

Outputs in ``out/<name>/`` (SI units, named in the headers): ``trajectory.csv`` (every
accepted step: ``t_s``, centroid ``x_m y_m z_m``, ``opening_m``, ``Bx_T By_T Bz_T``, ``theta_rad``
(the base's turn), ``speed_max_m_per_s``), ``summary.json`` (the ``--json`` object below),
``motion.png`` (centroid and opening against time), ``robot.gif`` and ``robot.mp4`` (the body
coloured by its surface strain, the field arrow, a time stamp), ``robot_<k>.vtu`` +
``robot.pvd`` (frames in time), ``run.json``, ``journal.jsonl``, ``checkpoint.npz``.

Resume: the journal holds one light record per accepted step and the frames' states; the
integrator's state (its last two steps, the next step size, the magnetic solver's state) is
saved atomically to ``checkpoint.npz`` every ``CHECKPOINT_EVERY`` steps and at the end.  A
killed run started again continues from the checkpoint (the journal's records after it are
dropped and recomputed), reproducing the uninterrupted run.

Magnetics in time: the multipole solver's ``rtol`` defaults to a tenth of the integrator's
``[simulation] rtol`` (at most 1e-5; ``[solver] rtol`` overrides): a force error below the
step's own error changes nothing a user can see, and each solve costs a quarter.

``--json`` / the returned summary: ``converged``, ``status``, ``message``, ``cycles``,
``period`` (s), ``duration`` (s), ``body_length`` (m, the body's extent along its axis),
``reynolds`` (the frequency Reynolds number f L^2 / nu; None without a fluid),
``reynolds_speed`` (max point speed x L / nu), ``sperm_number`` (of the first arm at the
program's frequency), ``net_displacement`` (m, 3: the mass centroid at the end of the last
cycle minus at the start), ``speed`` (m/s and body lengths per cycle along the axis),
``trajectory`` (per accepted step: ``t``, ``centroid`` (3), ``opening``, ``B`` (3)),
``counters``, ``last_good`` (t of the last accepted state) and ``units``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError
from ..io import write_csv, write_json
from ..io.checkpoint import checkpoint
from ..io.files import atomic_write_bytes
from ..io.plot import pyplot, save_figure
from ..io.runstore import RunStore, signature
from .dynamics import RobotDynamics
from .integrator import History, integrate

CHECKPOINT_EVERY = 25
MAGNETIC_RTOL_MAX = 1e-5   # the magnetic solver's rtol in time, unless [solver] rtol says
MIN_PERIOD = 1e-6   # s: a program period the integrator still resolves (h_min 1e-12 s, 20 steps/period)


def _solver(design):
    """(method, options) of the design's ``[solver]`` table."""
    return (design.solver.get("method", "multipole"),
            {k: v for k, v in design.solver.items() if k != "method"})


def build_system(design):
    """(RobotDynamics, its network) of a :class:`~magflex.robots.designfile.RobotDesign`."""
    robot = design.robot
    sim = design.simulation
    net = robot.network(contact=True, contact_stiffness=design.contact_stiffness, **design.rod_options)
    method, opts = _solver(design)
    # the magnetic forces to a tenth of the step's error (at most 1e-5): the multipole degree
    # halves against the solver's static default of 1e-6 (the swimmer: degree 8 for 15)
    opts.setdefault("rtol", min(MAGNETIC_RTOL_MAX, 0.1 * sim["rtol"]))
    sysm = RobotDynamics(net, robot.program, design.fluid, floor=design.floor, free=sim["free"],
                         relaxation_time=sim["relaxation_time"], method=method, options=opts,
                         gravity=design.environment.get("gravity", True))
    return sysm, net


def duration_of(design, cycles):
    prog = design.robot.program
    sim = design.simulation
    if prog.period:
        if sim.get("duration") is not None:
            raise MagflexInputError(
                f"Input [simulation] duration applies to a program without a period; a periodic "
                f"program (waveform {prog.waveform!r}) runs whole cycles: give [simulation] cycles "
                f"or --cycles instead; instead received duration = {sim['duration']:g} s")
        if prog.period < MIN_PERIOD:
            raise MagflexInputError(f"Input program.period must be at least {MIN_PERIOD:g} s for magflex "
                                    f"simulate (20 steps per period above the integrator's smallest "
                                    f"step); instead received {prog.period:g} s")
        n = int(cycles if cycles is not None else sim["cycles"])
        if n < 1:
            raise MagflexInputError(f"Input cycles must be a positive integer; instead received {cycles!r}")
        return n, prog.period, n * prog.period
    if sim.get("duration") is None:
        raise MagflexInputError("Input [simulation] duration must be given for a program without a "
                                f"period (waveform {prog.waveform!r}); instead received nothing")
    return None, None, float(sim["duration"])


def equilibrium_start(design, sysm, net, store=None):
    """The coordinates z at t = 0 of ``[simulation] start``: zero (at rest, undeformed), or
    for ``"equilibrium"`` the static equilibrium of the body under the program's field at
    t = 0 (traced by load continuation from 0, as ``magflex robot`` does, with the objects
    held where they are and the base at rest): a grip made slowly, before what the run
    shows (the transporter: the gradient switched on later).  Raises
    MechanicsConvergenceError when the static path does not converge."""
    z0 = np.zeros(sysm.n)
    if design.simulation.get("start", "rest") != "equilibrium":
        return z0
    from ..coupled import MagneticLoad, trace
    from ..coupled.load import program_field
    from ..errors import MechanicsConvergenceError

    prog = design.robot.program
    B = float(np.linalg.norm(prog.uniform(0.0)))
    if B == 0.0:
        return z0
    method, opts = _solver(design)
    load = MagneticLoad(net.particles, method=method, options=opts, field=program_field(prog, 0.0))
    path = trace(net, load, B_max=B, B_targets=[B], gap_floor=design.gap_floor)
    last = path.loading[-1] if path.loading else None
    if last is None or not last.converged or abs(last.B - B) > 1e-9 * B:
        raise MechanicsConvergenceError(
            f"the static equilibrium at t = 0 (B = {B * 1e3:.6g} mT) of [simulation] start = "
            f"'equilibrium' did not converge: {path.message}")
    z0[:sysm.nq] = np.asarray(last.q, float)
    if store is not None:
        store.notes.append(f"started from the static equilibrium at {B * 1e3:.6g} mT "
                           f"({len(path.loading)} traced states)")
    return z0


def _body_length(robot):
    from .fabricate import body_outline

    P = body_outline(robot)
    s = P @ robot.axis
    return float(s.max() - s.min())


def run(design, cycles=None, out="out", progress=None, resume=True, animate=True, vtu=True, plot=True):
    """Simulate a robot design; returns the summary dict (module docstring)."""
    n_cycles, period, t_end = duration_of(design, cycles)
    sim = design.simulation
    sig = signature({"robot": design.robot.describe(), "t_end": t_end, "simulation": sim,
                     "fluid": design.fluid.to_dict(), "floor": design.floor.to_dict() if design.floor else None,
                     "environment": design.environment, "solver": design.solver,
                     "rod_options": design.rod_options, "contact_stiffness": design.contact_stiffness})
    store = RunStore(Path(out) / design.name, sig, resume=resume,
                     meta={"design": str(design.path) if design.path else design.name, "kind": "simulate"})
    try:
        done = store.finished()
        if done is not None:
            summary = json.loads(store.path("summary.json").read_text())
            summary["resumed"] = "complete run reused (nothing recomputed)"
            summary["notes"] = store.notes + ["the run in this folder is complete: its result is returned"]
            return summary
        sysm, net = build_system(design)
        frames = _frame_times(t_end, n_cycles, sim["frames_per_cycle"])
        start, records = _resume_state(store, sysm)
        writer = _Writer(store, sysm, frames, records)
        bar = _bar(progress, t_end, design.name)
        writer.bar = bar
        z0 = np.zeros(sysm.n) if start is not None else equilibrium_start(design, sysm, net, store)
        res = integrate(sysm, z0, (0.0, t_end), rtol=sim["rtol"], atol=_atol(sysm, sim),
                        h_max=_h_max(design, t_end), on_step=writer, start=start)
        writer.checkpoint(force=True)
        if bar is not None:
            bar.close()
        return _outputs(design, sysm, net, res, writer, store, n_cycles, period, t_end, animate, vtu, plot)
    finally:
        store.close()


def _bar(progress, total, name):
    if progress is False:
        return None
    from ..io.progress import progress as pbar

    return pbar(None, f"simulate {name}", total=total, enable=progress)


def _atol(sysm, sim):
    a = np.full(sysm.n, sim["atol"])
    if sysm.free:
        a[sysm.nq + 2] = sim["atol"] / max(_extent(sysm), 1e-12)   # the base's angle: atol / body size
    return a


def _extent(sysm):
    X, _ = sysm.kinematics(np.zeros(sysm.n))
    return float(np.max(np.ptp(X, axis=0)))


def _h_max(design, t_end):
    """The largest step: a 20th of the period and a quarter of the rise time."""
    prog = design.robot.program
    h = t_end / 20
    if prog.period:
        h = min(h, prog.period / 20)
    if prog.rise_time > 0:
        h = min(h, prog.rise_time / 4)
    return h


def _frame_times(t_end, n_cycles, per_cycle):
    n = int(per_cycle * (n_cycles or 1))
    return np.linspace(0.0, t_end, max(n, 2) + 1)


class _Writer:
    """The integrator's ``on_step``: journal records, frames, checkpoints."""

    def __init__(self, store, sysm, frames, records):
        self.store, self.sysm, self.frames = store, sysm, frames
        self.rows = [r for r in records if r.get("type") == "tstep"]
        self.frame_z = {int(r["k"]): np.asarray(r["z"]) for r in records if r.get("type") == "frame"}
        self.prev = None
        self.since = 0
        self.bar = None
        self.last_hist = None

    def __call__(self, st):
        s = self.sysm
        self.history, self.h_next = st.history, st.h_next
        if self.rows and st.t <= self.rows[-1]["t"] + 1e-15 and self.prev is None:
            self.prev = st                   # the resumed state: already in the journal
            return True
        c = s.centroid(st.z)
        B = s.program.uniform(st.t)
        rec = {"t": st.t, "centroid": [float(c[0]), float(c[1]), 0.0], "opening": s.opening(st.z),
               "B": np.asarray(B, float).tolist(), "theta": float(s.split(st.z)[2]),
               "speed_max": float(np.max(np.linalg.norm(st.V, axis=1))), "h": st.h, "newton": st.newton,
               "objects": s.objects_world(st.z).tolist(), "events": st.events}
        self.store.record("tstep", rec, sync=False)
        self.rows.append({"type": "tstep", **rec})
        if self.prev is not None:
            for k in np.nonzero((self.frames > self.prev.t - 1e-15) & (self.frames <= st.t + 1e-15))[0]:
                if int(k) not in self.frame_z:
                    z = _hermite(self.prev, st, self.frames[k])
                    self.frame_z[int(k)] = z
                    self.store.record("frame", {"k": int(k), "t": float(self.frames[k]), "z": z.tolist()},
                                      sync=False)
        elif st.t == 0.0:
            self.frame_z[0] = st.z.copy()
            self.store.record("frame", {"k": 0, "t": 0.0, "z": st.z.tolist()})
        self.prev = st
        self.since += 1
        if self.since >= CHECKPOINT_EVERY:
            self.checkpoint()
        if self.bar is not None:
            self.bar.n = st.t
            self.bar.refresh()
        checkpoint("time", len(self.rows))
        return True

    def checkpoint(self, force=False):
        hist = getattr(self, "history", None)
        if hist is None or (not force and self.since < CHECKPOINT_EVERY):
            return
        self.since = 0
        arrays = {"t": np.array(hist.t), "h": np.array([self.h_next])}
        for key in ("z", "zdot", "zddot", "X", "V"):
            arrays[key] = np.array(getattr(hist, key))
        arrays["load_state"] = np.frombuffer(json.dumps(self.sysm.load.state(), default=float).encode(),
                                             dtype=np.uint8)
        for k, v in self.sysm.reuse_state().items():
            arrays[f"reuse_{k}"] = v
        import io

        buf = io.BytesIO()
        np.savez(buf, **arrays)
        self.store.sync()            # the records up to this checkpoint are on disk first
        atomic_write_bytes(self.store.path("checkpoint.npz"), buf.getvalue())


def _hermite(a, b, t):
    """Cubic Hermite interpolation of z between two accepted steps."""
    h = b.t - a.t
    if h <= 0:
        return b.z.copy()
    s = (t - a.t) / h
    h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
    h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
    return h00 * a.z + h10 * h * a.zdot + h01 * b.z + h11 * h * b.zdot


def _resume_state(store, sysm):
    """(start for integrate or None, journal records kept) from the checkpoint."""
    ck = store.path("checkpoint.npz")
    if not store.records or not ck.exists():
        store.truncate([])
        return None, []
    with np.load(ck) as d:
        t = d["t"].tolist()
        arr = {k: list(d[k]) for k in ("z", "zdot", "zddot", "X", "V")}
        h = float(d["h"][0])
        load_state = json.loads(bytes(d["load_state"]).decode())
        reuse = {k[6:]: d[k] for k in d.files if k.startswith("reuse_")}
    keep = [r for r in store.records if r.get("t", 0.0) <= t[-1] + 1e-15]
    store.truncate(keep)
    store.notes.append(f"resumed at t = {t[-1]:.6g} s from {ck.name} ({len(keep)} journal records kept)")
    hist = History(t[0], arr["z"][0], arr["zdot"][0], arr["X"][0], arr["V"][0])
    hist.zddot = [arr["zddot"][0]]
    if len(t) == 2:
        hist.push(t[1], arr["z"][1], arr["zdot"][1], arr["zddot"][1], arr["X"][1], arr["V"][1])
    sysm.load.set_state(load_state)
    sysm.set_reuse_state(reuse)
    return {"history": hist, "h": h}, keep


def _outputs(design, sysm, net, res, writer, store, n_cycles, period, t_end, animate, vtu, plot):
    rows = writer.rows
    robot = design.robot
    fl = design.fluid
    L = _body_length(robot)
    c0 = np.array(rows[0]["centroid"])
    last = rows[-1]
    c1 = np.array(last["centroid"])
    disp = c1 - c0
    along = float(disp[:2] @ robot.axis)
    nu = fl.kinematic_viscosity if fl.model != "none" else None
    vmax = max(r["speed_max"] for r in rows)
    a0 = robot.arms[0]
    EI = 2 * net.mat.G * (1 + net.mat.nu) * a0.thickness * a0.width ** 3 / 12
    summary = {
        "design": str(design.path) if design.path else design.name, "converged": res.converged,
        "status": res.status, "message": res.message, "cycles": n_cycles, "period": period,
        "duration": t_end, "last_good": last["t"], "body_length": L,
        "reynolds": (L * L / (period * nu)) if (nu and period) else None,
        "reynolds_speed": (vmax * L / nu) if nu else None,
        "sperm_number": (fl.sperm_number(a0.length, a0.width, a0.thickness, EI, 1.0 / period)
                         if (fl.model != "none" and period) else None),
        "net_displacement": disp.tolist(),
        "speed": {"along_axis_m_per_s": along / last["t"] if last["t"] > 0 else 0.0,
                  "body_lengths_per_cycle": (along / L / (last["t"] / period)) if period and last["t"] > 0 else None},
        "fluid": fl.to_dict(), "floor": design.floor.to_dict() if design.floor else None,
        "free": sysm.free, "counters": {**res.counters, **sysm.stats},
        "trajectory": [{"t": r["t"], "centroid": r["centroid"], "opening": r["opening"], "B": r["B"],
                        "objects": r.get("objects", [])} for r in rows],
        "object_displacement": (np.array(last.get("objects", [])) - np.array(rows[0].get("objects", []))).tolist(),
        "events": _event_changes(rows), "transport": transport_summary(rows, design),
        "grip": grip_summary(rows), "notes": store.notes,
        "units": {"t": "s", "centroid": "m", "opening": "m", "B": "T", "period": "s", "duration": "s",
                  "body_length": "m", "net_displacement": "m"}}
    if fl.model == "quasi-steady" and summary["reynolds_speed"] and summary["reynolds_speed"] > 100:
        store.notes.append(f"the fastest point reached Re = {summary['reynolds_speed']:.0f} (speed x body "
                           "length / nu): beyond the quasi-steady model's range (Re ~ 1-100); its drag is "
                           "an estimate there")
    write_json(store.path("summary.json"), summary)
    write_csv(store.path("trajectory.csv"), [
        {"t_s": r["t"], "x_m": r["centroid"][0], "y_m": r["centroid"][1], "z_m": r["centroid"][2],
         "opening_m": r["opening"], "Bx_T": r["B"][0], "By_T": r["B"][1], "Bz_T": r["B"][2],
         "theta_rad": r["theta"], "speed_max_m_per_s": r["speed_max"]} for r in rows])
    files = ["summary.json", "trajectory.csv", "checkpoint.npz"]
    checkpoint("outputs")
    ks = sorted(writer.frame_z)
    if plot:
        plot_motion(rows, store.path("motion.png"), design.name, L)
        files.append("motion.png")
    if vtu:
        files += _write_vtu_frames(sysm, net, writer, ks, store)
    if animate and ks:
        from ..io.animation import write_animation

        paths = [store.path("robot.gif"), store.path("robot.mp4")]
        vmax = max(max(float(surface_strain(net, sysm, writer.frame_z[k]).max()) for k in ks), 1e-4)
        write_animation(lambda ax, i: draw_frame(ax, sysm, net, writer.frame_z[ks[i]],
                                                 float(writer.frames[ks[i]]), robot, vmax),
                        len(ks), paths, fps=12)
        files += ["robot.gif", "robot.mp4"]
    store.complete(files)
    return summary


def grip_summary(rows):
    """With an object: ``closing_time_s`` (the first time an arm touches it, from t = 0),
    ``contacts`` (how many times a contact began: the bounces), ``held_at_end`` and
    ``normal_force_end_N`` (the contacts' normal forces summed at the last step); None
    without an object."""
    if not rows or not rows[0].get("objects"):
        return None
    held = [[e for e in r["events"] if e["kind"] == "object_contact"] for r in rows]
    starts = [rows[k]["t"] for k in range(len(rows)) if held[k] and (k == 0 or not held[k - 1])]
    return {"closing_time_s": starts[0] if starts else None, "contacts": len(starts),
            "held_at_end": bool(held[-1]),
            "normal_force_end_N": float(sum(e.get("normal_force_N", 0.0) for e in held[-1]))}


def transport_summary(rows, design):
    """The transport block of a run under a gradient (None without one): the robot's mean
    speed along its axis once the gradient is fully on (from ``gradient_on + rise_time`` to
    the end; m/s), and with an object its slip along the axis relative to the body's
    centroid over the same window (m; negative: it falls behind), whether it is still held
    at the end (an object contact), and ``lost_at``, the time its last contact ended (s)."""
    prog = design.robot.program
    if not np.any(prog.G):
        return None
    ax = np.asarray(design.robot.axis, float)
    t = np.array([r["t"] for r in rows])
    t_full = prog.gradient_on + prog.rise_time
    k0 = int(np.searchsorted(t, t_full))
    out = {"gradient_on_s": prog.gradient_on, "full_from_s": t_full, "speed_m_per_s": None,
           "object_slip_m": None, "held_at_end": None, "lost_at_s": None}
    if k0 >= len(rows) - 1:
        return out
    c = np.array([r["centroid"][:2] for r in rows])
    out["speed_m_per_s"] = float((c[-1] - c[k0]) @ ax / (t[-1] - t[k0]))
    if rows[0].get("objects"):
        o = np.array([r["objects"][0] for r in rows])
        out["object_slip_m"] = float(((o[-1] - o[k0]) - (c[-1] - c[k0])) @ ax)
        held = ["object_contact" in {e["kind"] for e in r["events"]} for r in rows]
        out["held_at_end"] = bool(held[-1])
        ends = [t[k] for k in range(1, len(rows)) if held[k - 1] and not held[k]]
        out["lost_at_s"] = None if held[-1] or not ends else float(ends[-1])
    return out


def _event_changes(rows):
    """The events where their kinds change from one step to the next (contact on/off,
    floor stick/slip), with their times."""
    out, prev = [], set()
    for r in rows:
        kinds = {e["kind"] for e in r["events"]}
        for k in sorted(kinds - prev):
            out.append({"kind": k, "t": r["t"], "change": "begins"})
        for k in sorted(prev - kinds):
            out.append({"kind": k, "t": r["t"], "change": "ends"})
        prev = kinds
    return out


def surface_strain(net, sysm, z):
    """Per band point (M,) the largest surface strain of its edge: axial stretch - 1 plus
    half the width times the curvature (from the world centreline nodes)."""
    X, _ = sysm.kinematics(z)
    out = []
    for k, (a, r, s) in enumerate(zip(net.arms, net.rods, sysm._node_slices)):
        P = X[s]
        e = np.diff(P, axis=0)
        le = np.linalg.norm(e, axis=1)
        ax = le / r.h - 1.0
        ang = np.arctan2(e[:, 1], e[:, 0])
        turn = np.angle(np.exp(1j * np.diff(ang)))
        kap = np.zeros(len(P))
        kap[1:-1] = turn / r.h
        node = np.zeros(len(P))
        node[:-1] += 0.5 * ax
        node[1:] += 0.5 * ax
        node[0] *= 2
        node[-1] *= 2
        strain = np.abs(node) + 0.5 * a.width * np.abs(kap)
        out.append(np.concatenate([strain, strain]))     # bottom and top band edges
    return np.concatenate(out)


def world_band(sysm, net, z):
    """The arms' band quads in the world frame: (points (M, 2), rest points, quads)."""
    q, c, th = sysm.split(z)
    P, P0, quads = net.band_mesh(q)
    if sysm.free:
        Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        P = sysm.Xc + c + (P - sysm.Xc) @ Rm.T
    return P, P0, quads


def _write_vtu_frames(sysm, net, writer, ks, store):
    from ..io.vtk import write_pvd, write_vtu

    series = []
    for k in ks:
        z = writer.frame_z[k]
        P, P0, quads = world_band(sysm, net, z)
        name = f"robot_{k:03d}.vtu"
        write_vtu(store.path(name), P, quads, {"displacement_m": P - P0,
                                               "surface_strain": surface_strain(net, sysm, z)})
        series.append((float(writer.frames[k]), name))
    write_pvd(store.path("robot.pvd"), series)
    return [n for _, n in series] + ["robot.pvd"]


def draw_frame(ax, sysm, net, z, t, robot, vmax):
    """One animation frame: the arms coloured by surface strain, the base, the particles,
    the field arrow and the time."""
    from matplotlib.collections import PolyCollection

    P, _, quads = world_band(sysm, net, z)
    strain = surface_strain(net, sysm, z)
    cval = strain[quads].mean(axis=1)
    pc = PolyCollection(P[quads] * 1e3, array=cval * 100, cmap="viridis", edgecolors="none")
    pc.set_clim(0, vmax * 100)
    ax.add_collection(pc)
    if net.base is not None:
        q, c, th = sysm.split(z)
        B = np.vstack([net.base, net.base[:1]])
        if sysm.free:
            Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            B = sysm.Xc + c + (B - sysm.Xc) @ Rm.T
        ax.fill(B[:, 0] * 1e3, B[:, 1] * 1e3, color="0.75")
    for o, c in zip(sysm.objects, sysm.objects_world(z)):
        shape = o.outline() - o.center + c if o.radius is not None else None
        if shape is not None:
            ax.fill(shape[:, 0] * 1e3, shape[:, 1] * 1e3, color="0.6", alpha=0.7)
    Xp = sysm.particle_world(z)
    for x, r in zip(Xp, net.particles.radii):
        ax.add_patch(__import__("matplotlib.patches", fromlist=["Circle"]).Circle(
            (x[0] * 1e3, x[1] * 1e3), r * 1e3, color="0.25"))
    Bv = np.asarray(robot.program.uniform(t), float)
    amp = max(robot.program.amplitude, 1e-30)
    ref = sysm.kinematics(np.zeros(sysm.n))[0]
    shift = sysm.centroid(z) - sysm.centroid(np.zeros(sysm.n))
    if np.linalg.norm(shift) < 0.5e-3:   # the frame stays put; a body that travels is followed
        shift = np.zeros(2)
    lo, hi = (ref.min(axis=0) + shift) * 1e3 - 1.0, (ref.max(axis=0) + shift) * 1e3 + 1.0
    ax.set_xlim(lo[0], hi[0] + 1.5)
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    x0, y0 = hi[0] + 0.25, hi[1] - 0.4                 # the field arrow: 1 mm = the amplitude
    if np.linalg.norm(Bv[:2]) > 1e-12 * amp:
        ax.annotate("", xy=(x0 + Bv[0] / amp, y0 + Bv[1] / amp), xytext=(x0, y0),
                    arrowprops={"arrowstyle": "->", "color": "crimson", "lw": 2})
    ax.text(x0 + 0.5, y0 - 0.35, f"B = {np.linalg.norm(Bv) * 1e3:.0f} mT", color="crimson",
            ha="center", fontsize=8)
    ax.set_title(f"{robot.name}  t = {t:.3f} s   colour: surface strain 0-{vmax * 100:.2g} %",
                 fontsize=9)
    ax.set(xlabel="x (mm)", ylabel="y (mm)")


def plot_motion(rows, png, title, L):
    plt = pyplot()
    t = np.array([r["t"] for r in rows])
    c = np.array([r["centroid"] for r in rows])
    op = np.array([r["opening"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    axes[0].plot(t, (c[:, 0] - c[0, 0]) * 1e6, label="x")
    axes[0].plot(t, (c[:, 1] - c[0, 1]) * 1e6, label="y")
    if rows[0].get("objects"):
        o = np.array([r["objects"][0] for r in rows])
        axes[0].plot(t, (o[:, 0] - o[0, 0]) * 1e6, "--", label="object x")
    axes[0].set(xlabel="t (s)", ylabel="centroid displacement (um)", title=f"{title}: centroid")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, op * 1e3)
    axes[1].set(xlabel="t (s)", ylabel="tip opening (mm)", title="opening between the arm tips")
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, png)
