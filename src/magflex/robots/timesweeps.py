"""Sweeps of ``magflex simulate``: the design at each program period (speed against
frequency, ``--periods``) and at each gradient along the robot's axis (transport against
gradient, ``--gradients``).  Each point is a :func:`magflex.robots.simulate.run` in its own
resumable folder; the tables and plots go to ``out/<name>_periods/`` and
``out/<name>_gradients/``.

``workers``: 1 runs the points one after the other in this process; N > 1 runs them on a
Dask LocalCluster of N single-threaded processes (:func:`magflex.study.run.dask_client`),
one point per task -- the points are independent runs, so two workers on two cores take
about half the time (each point's folder is its own, so a killed sweep resumes point by
point either way).  Dask starts its worker processes by *spawning* them: a script that
calls these functions with workers > 1 must do so under ``if __name__ == "__main__":``
(the workers import the script; the CLI is such an entry point already).  Measured: the
example swimmer's 20 periods of 0.1-2 s, 2 cycles each, take 194-216 s on two workers on two
cores of the faster machines, 272 s on the slower one of 2026-12-22 (README, *Speed*)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MagflexInputError
from ..io import write_csv
from ..io.plot import pyplot, save_figure
from .simulate import run


def _variant(design, name, **program):
    """A shallow copy of ``design`` named ``name`` whose program has the attributes
    ``program`` changed (design, robot and program copied; the rest shared)."""
    import copy

    d = copy.copy(design)
    d.robot = copy.copy(design.robot)
    d.robot.program = copy.copy(design.robot.program)
    for k, v in program.items():
        setattr(d.robot.program, k, v)
    d.name = name
    return d


def _run_all(designs, out, progress, resume, animate, workers):
    """The summaries of :func:`~magflex.robots.simulate.run` for each design, in order (in
    this process for ``workers`` <= 1, else on a local Dask cluster)."""
    if not (isinstance(workers, (int, np.integer)) and not isinstance(workers, bool) and workers >= 1):
        raise MagflexInputError(f"Input --workers must be a positive integer; instead received {workers!r}")
    if workers == 1 or len(designs) <= 1:
        return [run(d, out=out, progress=progress, resume=resume, animate=animate) for d in designs]
    from ..io.progress import progress as pbar
    from ..study.run import dask_client

    with dask_client(workers=min(int(workers), len(designs))) as client:
        futures = client.map(run, designs, out=str(Path(out).resolve()), progress=False, resume=resume,
                             animate=animate, pure=False)
        bar = pbar(None, "simulate sweep", total=len(futures), enable=progress)
        from distributed import as_completed

        for _ in as_completed(futures):
            bar.update(1)
        bar.close()
        return client.gather(futures)


def sweep_periods(design, periods, out="out", progress=None, resume=True, animate=False, workers=1):
    """Run the design at each program period (s; the rise time scaled with it, the field and
    duty kept) and tabulate the swimming speed against the frequency: ``out/<name>_periods/``
    gets ``speed_vs_frequency.csv`` and ``.png``; each run keeps its own folder
    ``out/<name>_P<period>s/``.  Returns {"converged", "runs": [...], "files"}."""
    prog0 = design.robot.program
    if not prog0.period:
        raise MagflexInputError(f"Input --periods needs a program with a period; instead the program's "
                                f"waveform is {prog0.waveform!r}")
    for P in periods:
        if not (np.isfinite(P) and P > 0):
            raise MagflexInputError(f"Input --periods must be positive times; instead received {P!r} s")
    designs = [_variant(design, f"{design.name}_P{P:g}s", period=float(P),
                        rise_time=prog0.rise_time * P / prog0.period) for P in periods]
    runs = _run_all(designs, out, progress, resume, animate, workers)
    rows = []
    for P, sm in zip(periods, runs):
        rows.append({"period_s": P, "frequency_Hz": 1.0 / P, "converged": sm["converged"],
                     "speed_m_per_s": sm["speed"]["along_axis_m_per_s"],
                     "body_lengths_per_cycle": sm["speed"]["body_lengths_per_cycle"],
                     "net_displacement_x_m": sm["net_displacement"][0], "reynolds": sm["reynolds"]})
    folder = Path(out) / f"{design.name}_periods"
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(folder / "speed_vs_frequency.csv", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    f = np.array([r["frequency_Hz"] for r in rows])
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.plot(f, [r["speed_m_per_s"] * 1e6 for r in rows], "-o")
    ax.set(xlabel="frequency (Hz)", ylabel="speed along the axis (um/s)",
           title=f"{design.name}: speed against frequency")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, folder / "speed_vs_frequency.png")
    return {"converged": all(r["converged"] for r in rows), "rows": rows,
            "runs": [{"design": r["design"], "period": r["period"], "converged": r["converged"],
                      "net_displacement": r["net_displacement"], "speed": r["speed"]} for r in runs],
            "files": [str(folder / "speed_vs_frequency.csv"), str(folder / "speed_vs_frequency.png")],
            "units": {"period_s": "s", "frequency_Hz": "Hz", "speed_m_per_s": "m/s"}}


def sweep_gradients(design, gradients, out="out", progress=None, resume=True, animate=False, workers=1):
    """Run the design at each gradient g (T/m along the robot's axis: the program's gradient
    tensor scaled to a^T G a = g) and tabulate the transport against it: ``out/<name>_gradients/
    transport_vs_gradient.csv`` and ``.png``; each run in ``out/<name>_G<g>/``.  Returns
    {"converged", "rows", "runs", "files", "units"}."""
    prog0 = design.robot.program
    ax = np.array([*np.asarray(design.robot.axis, float)[:2], 0.0])
    g0 = float(ax @ prog0.G @ ax)
    if g0 == 0.0:
        raise MagflexInputError("Input --gradients needs a program with a gradient along the robot's "
                                "axis ([program] gradient); instead the program has none")
    for g in gradients:
        if not np.isfinite(g):
            raise MagflexInputError(f"Input --gradients must be finite gradients; instead received {g!r} T/m")
    designs = [_variant(design, f"{design.name}_G{g:g}", G=prog0.G * (g / g0)) for g in gradients]
    runs = _run_all(designs, out, progress, resume, animate, workers)
    rows = []
    for g, sm in zip(gradients, runs):
        tr = sm["transport"] or {}
        rows.append({"gradient_T_per_m": g, "converged": sm["converged"], "speed_m_per_s": tr.get("speed_m_per_s"),
                     "net_displacement_x_m": sm["net_displacement"][0],
                     "object_slip_m": tr.get("object_slip_m"), "held_at_end": tr.get("held_at_end"),
                     "lost_at_s": tr.get("lost_at_s"), "reynolds_speed": sm["reynolds_speed"]})
    folder = Path(out) / f"{design.name}_gradients"
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(folder / "transport_vs_gradient.csv", rows)
    plt = pyplot()
    fig, ax1 = plt.subplots(figsize=(5.5, 3.8))
    G = np.array([r["gradient_T_per_m"] for r in rows])
    v = np.array([np.nan if r["speed_m_per_s"] is None else r["speed_m_per_s"] * 1e3 for r in rows])
    ax1.plot(G, v, "-o", color="C0", label="robot speed")
    lost = [r["held_at_end"] is False for r in rows]
    if any(lost):
        ax1.plot(G[lost], v[lost], "x", ms=10, color="C3", label="object lost")
    ax1.set(xlabel="gradient along the axis (T/m)", ylabel="speed along the axis (mm/s)",
            title=f"{design.name}: transport against gradient")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, folder / "transport_vs_gradient.png")
    return {"converged": all(r["converged"] for r in rows), "rows": rows,
            "runs": [{"design": r["design"], "converged": r["converged"], "net_displacement": r["net_displacement"],
                      "transport": r["transport"]} for r in runs],
            "files": [str(folder / "transport_vs_gradient.csv"), str(folder / "transport_vs_gradient.png")],
            "units": {"gradient_T_per_m": "T/m", "speed_m_per_s": "m/s", "object_slip_m": "m", "lost_at_s": "s"}}
