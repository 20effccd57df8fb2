"""One candidate of the inverse design (:mod:`magflex.study.optimize`): its fabrication
check and the goal's output, run on a Dask worker as a pure function of its arguments.

The output is read from the command the goal's target belongs to (``deform``, ``robot``
or ``simulate``: :data:`magflex.study.goal.TARGETS`), through the study's task
(:func:`magflex.study.tasks.evaluate`, which dispatches on ``tasks.RUNNERS``), so that a
value here is the value the direct command gives.

* ``minimize = "particles"``: the output at ``goal.at`` (one run).
* ``minimize = "field"``: the least field at which the target is reached, a 1D root of
  ``sense * (output(B) - value)``: one traced run over ``B = 0`` and ``field_points``
  fields up to ``at`` brackets the first crossing, :func:`scipy.optimize.brentq` refines
  it (each step one run at that field).  ``sense`` is +1 for ``at_least`` (a grip force
  grows with the field), -1 for ``at_most`` (an opening shrinks), and for ``within`` the
  direction from the output at B = 0 towards the value.
* Reached and the error (:func:`miss`): ``|achieved - value|`` for ``within``, the
  shortfall past the threshold for ``at_least`` / ``at_most``; reached when it is within
  the tolerance (:mod:`magflex.study.goal`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import MagflexInputError
from . import keypaths
from .goal import Goal
from .spec import Measure
from .tasks import Task, evaluate, load_design

PENALTY = 1e6          # objective of an infeasible candidate


def output_values(goal: Goal, assignments: dict, fields) -> tuple[list | None, str]:
    """The goal's output at ``fields`` (T, one traced run of the goal's command) for the
    base design with ``assignments``; (values (NaN where not converged), message ("" when
    all converged; the failure's reason for an invalid design: then ``values`` is None))."""
    fields = tuple(sorted(float(B) for B in fields))
    if goal.command == "simulate":
        return _simulate_values(goal, assignments, fields)
    m = Measure(goal.command, goal.output, "y", goal.units, "field", fields)
    r = evaluate(Task(goal.design_raw, goal.design_kind, str(goal.design_path), assignments, (m,), fields, ()))
    if r["status"] == "failed":
        return None, r["message"]
    return [float(v) for v in r["values"]["y"]], r["message"]


def program_field(B: float) -> str:
    """The design-file value of ``program.B`` for a field B (T): the candidates' runs and the
    best design file use this one string, so that the file repeats the run bit for bit."""
    return f"{B * 1e3!r} mT"


def _simulate_values(goal: Goal, assignments: dict, fields) -> tuple[list | None, str]:
    """:func:`output_values` of a ``simulate`` output: one run per field (``program.B``)."""
    m = Measure("simulate", goal.output, "y", goal.units, None, None)
    vals, msgs = [], []
    for B in fields:
        a = {**assignments, "program.B": program_field(B)}
        r = evaluate(Task(goal.design_raw, goal.design_kind, str(goal.design_path), a, (m,), (), ()))
        if r["status"] == "failed":
            return None, r["message"]
        vals.append(float(r["values"]["y"]) if r["status"] == "converged" else math.nan)
        if r["message"]:
            msgs.append(f"{r['message']} at {B * 1e3:g} mT")
    return vals, "; ".join(msgs)


def _spheres(design, kind) -> tuple[np.ndarray, np.ndarray]:
    """(centres (n, 3) m, radii (n,) m) of all spheres of a design (a robot's in its body frame)."""
    if kind == "robot":
        arms = design.robot.arms
        X = np.vstack([a.to_body(a.particles.positions[:, :2]) for a in arms])
        R = np.concatenate([a.particles.radii for a in arms])
        return np.column_stack([X, np.zeros(len(X))]), R
    return np.asarray(design.particles.positions, float), np.asarray(design.particles.radii, float)


def fabrication_reason(goal: Goal, assignments: dict) -> tuple[str, int]:
    """(why the candidate cannot be built, "" if it can; its number of particles, 0 if
    unknown): the design schema's own checks (overlap, particles inside the strip or the
    arm), then ``fabrication.min_gap`` (all spheres) and ``fabrication.min_edge`` (robot:
    the clearance to the mould's wall, :func:`magflex.robots.fabricate.check_fabrication`)."""
    from ..geometry import min_gap

    raw = keypaths.with_values(goal.design_raw, assignments)
    try:
        d = load_design(raw, goal.design_kind, goal.design_path)
    except MagflexInputError as exc:
        return f"{type(exc).__name__}: {exc}", 0
    X, R = _spheres(d, goal.design_kind)
    n = len(R)
    if goal.min_gap is not None and n > 1:
        unit, x = goal.min_gap
        limit = x * float(np.min(R)) if unit == "R" else x
        g = float(min_gap(X, R))
        if g < limit * (1 - 1e-9):
            return (f"fabrication.min_gap: the smallest surface gap is {g * 1e6:.4g} um, below the "
                    f"limit {limit * 1e6:.4g} um"), n
    if goal.min_edge is not None:
        from ..robots.fabricate import body_outline, check_fabrication

        try:
            check_fabrication(d.robot, body_outline(d.robot), 0.0, goal.min_edge)
        except MagflexInputError as exc:
            return f"fabrication.min_edge: {str(exc).removeprefix('Input ')}", n
    return "", n


def evaluate_candidate(goal: Goal, x: dict) -> dict:
    """One candidate ``x`` ({key path: coordinate}): its result (``field`` T, ``achieved``,
    ``error``, ``reached``, ``feasible``, ``reason``, ``particles``, ``objective``) and
    ``rows``, one (field, value, message) per run of the command."""
    t0 = time.perf_counter()
    assignments = {b.key: b.design_value(x[b.key]) for b in goal.bounds}
    reason, n = fabrication_reason(goal, assignments)
    base = {"x": dict(x), "particles": n}
    if reason:
        return _result(base, math.nan, math.nan, False, reason, [], t0, goal)
    if goal.minimize == "particles":
        vals, msg = output_values(goal, assignments, (goal.at,))
        if vals is None:
            return _result(base, math.nan, math.nan, False, msg, [], t0, goal)
        rows = [(goal.at, vals[0], msg)]
        return _result(base, goal.at, vals[0], True, msg, rows, t0, goal)
    return _least_field(goal, assignments, base, t0)


def sense(goal: Goal, value_at_zero: float) -> float:
    """+1 when the output must rise to the target, -1 when it must fall (module docstring)."""
    if goal.reach == "at_least":
        return 1.0
    if goal.reach == "at_most":
        return -1.0
    return 1.0 if goal.target >= value_at_zero else -1.0


def _least_field(goal, assignments, base, t0):
    from scipy.optimize import brentq

    coarse = np.linspace(0.0, goal.at, goal.field_points + 1)
    vals, msg = output_values(goal, assignments, coarse)
    if vals is None:
        return _result(base, math.nan, math.nan, False, msg, [], t0, goal)
    rows = [(float(B), v, msg) for B, v in zip(coarse, vals)]
    sg = sense(goal, vals[0]) if np.isfinite(vals[0]) else 1.0
    k = first_crossing(vals, goal.target, sg)
    if k is None:
        last = next((r for r in reversed(rows) if np.isfinite(r[1])), (math.nan, math.nan, msg))
        why = (msg or f"the target is not reached up to goal.target.at = {goal.at * 1e3:g} mT")
        return _result(base, last[0], last[1], True, why, rows, t0, goal)
    if k == 0:
        return _result(base, 0.0, vals[0], True, "", rows, t0, goal)
    cache = {float(B): v for B, v, _ in rows}

    def g(B):
        if B not in cache:
            v, m = output_values(goal, assignments, (B,))
            cache[B] = math.nan if v is None else v[0]
            rows.append((B, cache[B], m))
            if not np.isfinite(cache[B]):
                raise _Unconverged(B, m)
        return sg * (cache[B] - goal.target)

    lo, hi = float(coarse[k - 1]), float(coarse[k])
    try:
        B = hi if g(hi) == 0 else brentq(g, lo, hi, xtol=goal.at * 1e-5, rtol=1e-8, maxiter=30)
        g(B)
    except _Unconverged as exc:
        return _result(base, exc.B, math.nan, True, f"the root find stopped at {exc.B * 1e3:.6g} mT: "
                       f"{exc.message or 'the state did not converge'}", rows, t0, goal)
    return _result(base, B, cache[B], True, "", rows, t0, goal)


class _Unconverged(Exception):
    """A state of the root find did not converge (internal: ends that root find)."""

    def __init__(self, B, message):
        super().__init__(message)
        self.B, self.message = B, message


def first_crossing(values, target, direction=None) -> int | None:
    """The index of the first value at or past ``target`` in ``direction`` (+1: rising to
    it, -1: falling; default the sign of ``target``, an output from 0 at B = 0); None if
    none (or a NaN, a state that did not converge, comes first)."""
    sg = np.sign(target) if direction is None else direction
    for k, v in enumerate(values):
        if not np.isfinite(v):
            return None
        if (v - target) * sg >= 0:
            return k
    return None


def miss(goal: Goal, achieved: float) -> float:
    """The error of ``achieved``: |achieved - value| (within), the shortfall (at_least:
    value - achieved, at_most: achieved - value; 0 past the threshold); NaN for NaN."""
    if not np.isfinite(achieved):
        return math.nan
    d = achieved - goal.target
    if goal.reach == "at_least":
        return max(0.0, -d)
    if goal.reach == "at_most":
        return max(0.0, d)
    return abs(d)


def _result(base, B, achieved, feasible, reason, rows, t0, goal) -> dict:
    err = miss(goal, achieved)
    reached = bool(feasible and np.isfinite(err) and err <= goal.tolerance)
    return {**base, "field": B, "achieved": achieved, "error": err, "reached": reached,
            "feasible": feasible, "reason": reason, "objective": objective(goal, B, err, feasible, reached),
            "rows": rows, "time_s": time.perf_counter() - t0}


def objective(goal, B, err, feasible, reached) -> float:
    """The scalar the optimiser minimises: ``field``: the field reaching the target / at
    (<= 1), else 1 + the relative error at ``at``; ``particles`` (per count): the error
    relative to the tolerance; infeasible: PENALTY."""
    if not feasible or not np.isfinite(err):
        return PENALTY
    if goal.minimize == "field":
        return B / goal.at if reached else 1.0 + err / max(abs(goal.target), goal.tolerance)
    return err / goal.tolerance
