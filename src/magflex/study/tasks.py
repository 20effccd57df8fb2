"""The task of one study point: the base design with the point's entries set, each command
the measures need run once (``forces``: one magnetic solve per field; ``deform``, ``robot``:
one traced sweep through every field the point needs; ``simulate``: one run), the
measured values read from their results.

:func:`evaluate` is a pure function of its :class:`Task` (it writes only a scratch folder of
its own, removed when it returns): Dask may run it in any worker process, in any order, and
run it again after a kill.  It returns ``{"status", "message", "values", "time_s"}``:
``status`` is ``"converged"``, ``"not_converged"`` (a command's result says so; the states
that did not converge are NaN) or ``"failed"`` (the point's design is invalid, e.g. spheres
that overlap, or a solve broke down: the exception's message is the reason).  Failures of
other kinds (a bug, a missing optional dependency) propagate.
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError, numerical_breakdowns
from . import keypaths
from .outputs import (forces_value, robot_scalar, simulate_at, simulate_scalar, step_value)

STATUS = {"pending": 0, "converged": 1, "not_converged": 2, "failed": 3}


@dataclass(frozen=True)
class Task:
    design_raw: dict
    design_kind: str
    design_path: str
    assignments: dict       # key path -> design-file value
    measures: tuple         # of magflex.study.spec.Measure
    fields: tuple           # the study's field axis (T)
    times: tuple            # the study's time axis (s)


def evaluate(task: Task) -> dict:
    t0 = time.perf_counter()
    raw = keypaths.with_values(task.design_raw, task.assignments)
    values, problems = {}, []
    try:
        with tempfile.TemporaryDirectory(prefix="magflex-study-") as scratch:
            design = _load(raw, task)
            for cmd in dict.fromkeys(m.command for m in task.measures):
                ms = [m for m in task.measures if m.command == cmd]
                vals, ok, msg = RUNNERS[cmd](design, ms, task, Path(scratch) / cmd)
                values.update(vals)
                if not ok:
                    problems.append(f"{cmd}: {msg}")
    except (MagflexInputError, *numerical_breakdowns()) as exc:
        return {"status": "failed", "message": f"{type(exc).__name__}: {exc}", "values": {},
                "time_s": time.perf_counter() - t0}
    status = "not_converged" if problems else "converged"
    return {"status": status, "message": "; ".join(problems), "values": values,
            "time_s": time.perf_counter() - t0}


def _load(raw, task):
    return load_design(raw, task.design_kind, task.design_path)


def load_design(raw: dict, kind: str, path):
    """The checked design of a parsed file: a RobotDesign (``kind == "robot"``) or a Design."""
    path = Path(path)
    if kind == "robot":
        from ..robots.designfile import RobotDesign

        return RobotDesign(raw, path)
    from ..design.designfile import design_from_dict

    return design_from_dict(raw, base=path.parent, path=path)


def _fields_needed(ms, task, own_field):
    """(the sweep the command must visit, sorted; True if some measure reads the own field)."""
    need = set()
    own = False
    for m in ms:
        if m.axis != "field":
            continue
        if m.at is None:
            own = True
        else:
            need |= set(task.fields)
    if own or not need:
        need.add(float(own_field))
    return sorted(need), own


def _step_getter(steps):
    def step_at(B):
        for s in steps:
            if np.isclose(s["B"], B, rtol=1e-12, atol=1e-15):
                return s
        raise KeyError(B)       # (every requested field is a load-controlled state)
    return step_at


def _field_values(ms, task, own_B, value_at):
    out = {}
    for m in ms:
        if m.axis != "field":
            continue
        out[m.name] = value_at(m, own_B) if m.at is None else [value_at(m, B) for B in task.fields]
    return out


# ---------------------------------------------------------------------------------------
def run_forces(design, ms, task, scratch):
    from ..fields import UniformField
    from ..magnetics import solve

    opts = dict(design.solver)
    method = opts.pop("method", "multipole")
    cache, msgs = {}, []

    def result(B):
        if B not in cache:
            field = design.field if B is None else UniformField(B=B, direction=design.field.direction)
            cache[B] = solve(design.particles, field, method=method, **opts)
            if not cache[B].converged:
                msgs.append(f"{cache[B].message} at {'the design field' if B is None else f'{B:g} T'}")
        return cache[B]

    def value_at(m, B):
        r = result(B)
        return forces_value(r, m.output, m.particle) if r.converged else float("nan")

    vals = _field_values(ms, task, None, value_at)
    return vals, not msgs, "; ".join(msgs)


def run_deform(design, ms, task, scratch):
    from .. import deform

    own_B = float(design.field.B0)
    sweep, _ = _fields_needed(ms, task, own_B)
    _, summary = deform.run(design, np.array(sweep), out=scratch, progress=False, vtu=False, plot=False)
    step_at = _step_getter(summary["steps"])
    vals = _field_values(ms, task, own_B, lambda m, B: step_value(step_at(B), m.output))
    return vals, summary["converged"], summary["message"]


def run_robot(design, ms, task, scratch):
    from ..robots.sweep import run

    own_B = float(np.max(design.sweep))
    sweep, _ = _fields_needed(ms, task, own_B)
    _, summary = run(design, np.array(sweep), out=scratch, progress=False, vtu=False, plot=False)
    step_at = _step_getter(summary["steps"])
    vals = _field_values(ms, task, own_B, lambda m, B: step_value(step_at(B), m.output))
    vals.update({m.name: robot_scalar(summary, m.output) for m in ms if m.axis is None})
    return vals, summary["converged"], summary["message"]


def run_simulate(design, ms, task, scratch):
    from ..robots.simulate import run

    s = run(design, out=scratch, progress=False, resume=False, animate=False, vtu=False, plot=False)
    vals = {m.name: simulate_scalar(s, m.output) if m.axis is None else simulate_at(s, m.output, task.times)
            for m in ms}
    return vals, s["converged"], s["message"]


RUNNERS = {"forces": run_forces, "deform": run_deform, "robot": run_robot, "simulate": run_simulate}
