"""Inverse design (``magflex optimize GOAL.toml``): the design parameters, within their
bounds and the fabrication limits, that make a ``deform`` output reach a target with the
least field or the fewest particles.  The goal file: :mod:`magflex.study.goal`.

Method (scipy.optimize, no new dependency):

* Integer parameters (``particles.layout.count``) are enumerated; the continuous ones are
  optimised per integer combination by :func:`scipy.optimize.differential_evolution`
  (derivative-free, bounded, ``seed`` fixed: reproducible; ``vectorized`` so that each
  generation is one batch of candidates evaluated side by side on Dask), then polished
  from its best by :func:`scipy.optimize.minimize` (Powell, bounded, at most
  ``optimizer.polish`` evaluations, one at a time): a small population alone misses narrow
  target windows (measured: 15 candidates missed a window of 11 % of a 1D range).  Each candidate
  is a new geometry and so a new 3D calibration of the rod (10-20 s cold, cached on disk),
  which dominates the cost: keep ``optimizer.popsize`` x ``maxiter`` small.
* ``minimize = "field"``: for each candidate, the field at which the target is reached is
  a 1D root (the output grows with the field from 0 at B = 0): one traced sweep over
  ``field_points`` fields up to ``at`` brackets it, :func:`scipy.optimize.brentq` refines
  it (each step one deform run at that field).  The candidate's objective is that field.
  ``minimize = "particles"``: the output at ``at``; the objective is |achieved - target|,
  and the best design is the one with the fewest particles that reaches it.
* A candidate that violates the design schema (spheres touching, outside the strip) or
  the fabrication limits (``fabrication.min_gap``) is an infeasible point with its
  reason, not an error.

Outputs in ``OUT/<name>/``: ``best_design.toml`` (a design file ``magflex deform``
accepts: the base design with the best parameters and ``field.B`` = the reported field),
``evaluations.csv`` (every deform evaluation: parameters, field, achieved, feasible,
reason), ``pareto.csv`` / ``pareto.png`` (per candidate: particles vs field, or vs
|error|; the non-dominated ones flagged).  :func:`optimize` returns the summary (the
``--json`` object): ``converged`` is True only when the best design reaches the target
within the tolerance (the CLI exits 3 otherwise, with the best found).
"""
from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError
from ..io.files import atomic_write_text, outdir, write_csv, write_json
from . import keypaths
from .goal import Goal, load_goal
from .spec import Measure
from .tasks import Task, evaluate

PENALTY = 1e6          # objective of an infeasible candidate


# ---------------------------------------------------------------------------------------
# one candidate (runs on a Dask worker; a pure function of its arguments)
def deform_values(goal: Goal, assignments: dict, fields) -> tuple[list, str]:
    """The goal's output at ``fields`` (T, one traced deform sweep) for the base design
    with ``assignments``; (values (NaN where not converged), message ("" when all
    converged; the failure's reason for an invalid design: then ``values`` is None))."""
    fields = tuple(sorted(float(B) for B in fields))
    m = Measure("deform", goal.output, "y", goal.units, "field", fields)
    r = evaluate(Task(goal.design_raw, "design", str(goal.design_path), assignments, (m,), fields, ()))
    if r["status"] == "failed":
        return None, r["message"]
    return [float(v) for v in r["values"]["y"]], r["message"]


def fabrication_reason(goal: Goal, assignments: dict) -> tuple[str, int]:
    """(why the candidate cannot be built, "" if it can; its number of particles, 0 if
    unknown): the design schema's own checks (overlap, particles inside the strip), then
    ``fabrication.min_gap``."""
    from ..design.designfile import design_from_dict

    raw = keypaths.with_values(goal.design_raw, assignments)
    try:
        d = design_from_dict(raw, base=goal.design_path.parent, path=goal.design_path)
    except MagflexInputError as exc:
        return f"{type(exc).__name__}: {exc}", 0
    n = len(d.particles)
    if goal.min_gap is not None and n > 1:
        unit, x = goal.min_gap
        limit = x * float(np.min(d.particles.radii)) if unit == "R" else x
        g = float(d.particles.min_gap())
        if g < limit * (1 - 1e-9):
            return (f"fabrication.min_gap: the smallest surface gap is {g * 1e6:.4g} um, below the "
                    f"limit {limit * 1e6:.4g} um"), n
    return "", n


def evaluate_candidate(goal: Goal, x: dict) -> dict:
    """One candidate ``x`` ({key path: coordinate}): its result (``field`` T, ``achieved``,
    ``error``, ``reached``, ``feasible``, ``reason``, ``particles``, ``objective``) and
    ``rows``, one per deform evaluation."""
    t0 = time.perf_counter()
    assignments = {b.key: b.design_value(x[b.key]) for b in goal.bounds}
    reason, n = fabrication_reason(goal, assignments)
    base = {"x": dict(x), "particles": n}
    if reason:
        return _result(base, math.nan, math.nan, False, reason, [], t0, goal)
    if goal.minimize == "particles":
        vals, msg = deform_values(goal, assignments, (goal.at,))
        if vals is None:
            return _result(base, math.nan, math.nan, False, msg, [], t0, goal)
        rows = [(goal.at, vals[0], msg)]
        return _result(base, goal.at, vals[0], True, msg, rows, t0, goal)
    return _least_field(goal, assignments, base, t0)


def _least_field(goal, assignments, base, t0):
    from scipy.optimize import brentq

    coarse = np.linspace(goal.at / goal.field_points, goal.at, goal.field_points)
    vals, msg = deform_values(goal, assignments, coarse)
    if vals is None:
        return _result(base, math.nan, math.nan, False, msg, [], t0, goal)
    rows = [(float(B), v, msg) for B, v in zip(coarse, vals)]
    k = first_crossing(vals, goal.target)
    if k is None:
        last = next((r for r in reversed(rows) if np.isfinite(r[1])), (math.nan, math.nan, msg))
        why = (msg or f"the target is not reached up to goal.target.at = {goal.at * 1e3:g} mT")
        return _result(base, last[0], last[1], True, why, rows, t0, goal)
    cache = {float(B): v for B, v, _ in rows}

    def g(B):
        if B <= 0:
            return -goal.target
        if B not in cache:
            v, m = deform_values(goal, assignments, (B,))
            cache[B] = math.nan if v is None else v[0]
            rows.append((B, cache[B], m))
            if not np.isfinite(cache[B]):
                raise _Unconverged(B, m)
        return cache[B] - goal.target

    lo = 0.0 if k == 0 else float(coarse[k - 1])
    hi = float(coarse[k])
    try:
        B = hi if g(hi) == 0 else brentq(g, lo, hi, xtol=goal.at * 1e-5, rtol=1e-8, maxiter=30)
        g(B)
    except _Unconverged as exc:
        return _result(base, exc.B, math.nan, True, f"the root find stopped at {exc.B * 1e3:.6g} mT: "
                       f"{exc.message or 'the state did not converge'}", rows, t0, goal)
    return _result(base, B, cache[B], True, "", rows, t0, goal)


class _Unconverged(Exception):
    """A deform state of the root find did not converge (internal: ends that root find)."""

    def __init__(self, B, message):
        super().__init__(message)
        self.B, self.message = B, message


def first_crossing(values, target) -> int | None:
    """The index of the first value at or past ``target`` (from 0 at B = 0); None if none
    (or a NaN, a state that did not converge, comes first)."""
    for k, v in enumerate(values):
        if not np.isfinite(v):
            return None
        if (v - target) * np.sign(target) >= 0:
            return k
    return None


def _result(base, B, achieved, feasible, reason, rows, t0, goal) -> dict:
    err = abs(achieved - goal.target) if np.isfinite(achieved) else math.nan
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


# ---------------------------------------------------------------------------------------
# the search (client side)
def integer_combinations(goal) -> list[dict]:
    """Every combination of the integer parameters (the fewest-particle ones first)."""
    ints = [b for b in goal.bounds if b.integer]
    ranges = [range(int(math.ceil(b.lo)), int(math.floor(b.hi)) + 1) for b in ints]
    return [dict(zip([b.key for b in ints], c)) for c in itertools.product(*ranges)]


def search(goal, client) -> list[dict]:
    """Every candidate's result (:func:`evaluate_candidate`), in evaluation order."""
    cont = [b for b in goal.bounds if not b.integer]
    combos = integer_combinations(goal)
    results = []

    def batch(xs):
        futs = client.map(evaluate_candidate, [goal] * len(xs), xs, pure=False)
        out = client.gather(futs)
        results.extend(out)
        return out

    if not cont:
        batch(combos)
        return results
    from scipy.optimize import differential_evolution, minimize

    for combo in combos:
        def fun(X, combo=combo):
            X = np.atleast_2d(np.asarray(X).T).T if np.ndim(X) == 1 else X
            xs = [{**combo, **{b.key: float(X[i, j]) for i, b in enumerate(cont)}} for j in range(X.shape[1])]
            return np.array([r["objective"] for r in batch(xs)])

        box = [(b.lo, b.hi) for b in cont]
        res = differential_evolution(fun, box, seed=goal.seed, maxiter=goal.maxiter, popsize=goal.popsize,
                                     polish=False, vectorized=True, updating="deferred", tol=0.0)
        if goal.polish:
            minimize(lambda x, fun=fun: float(fun(np.asarray(x).reshape(-1, 1))[0]), res.x,
                     method="Powell", bounds=box, options={"maxfev": goal.polish})
    return results


def best_of(goal, results) -> dict:
    """The best candidate: among those that reach the target, the least field (then the
    fewest particles) or the fewest particles (then the least error); when none does,
    the least error (then the least objective)."""
    ok = [r for r in results if r["reached"]]
    if ok:
        key = ((lambda r: (r["field"], r["particles"], r["error"])) if goal.minimize == "field"
               else (lambda r: (r["particles"], r["error"])))
        return min(ok, key=key)
    feas = [r for r in results if r["feasible"] and np.isfinite(r["error"])]
    if feas:
        return min(feas, key=lambda r: (r["error"], r["objective"]))
    return results[0]


def pareto_flags(points) -> list[bool]:
    """Non-dominated flags of (a, b) pairs, both minimised (NaN: dominated)."""
    flags = []
    for i, (a, b) in enumerate(points):
        if not (np.isfinite(a) and np.isfinite(b)):
            flags.append(False)
            continue
        dom = any(np.isfinite(c) and np.isfinite(d) and c <= a and d <= b and (c < a or d < b)
                  for j, (c, d) in enumerate(points) if j != i)
        flags.append(not dom)
    return flags


# ---------------------------------------------------------------------------------------
# outputs
def toml_text(raw: dict) -> str:
    """A design dict as TOML (scalars, strings, lists, tables; nested tables inline)."""
    top = [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    parts = ["\n".join(top)] if top else []
    for k, v in raw.items():
        if isinstance(v, dict):
            parts.append(f"[{k}]\n" + "\n".join(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()))
    return "\n\n".join(parts) + "\n"


def _toml_key(k) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else f'"{k}"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not isinstance(v, float) or np.isfinite(v) else ("nan" if np.isnan(v) else "inf")
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def best_design_raw(goal, best) -> dict:
    """The base design with the best parameters, ``field.B`` = the reported field, the
    deform sweep 0 .. that field and the name ``<goal name>_best``."""
    assignments = {b.key: b.design_value(best["x"][b.key]) for b in goal.bounds}
    B = best["field"] if np.isfinite(best["field"]) else goal.at
    assignments.update({"field.B": f"{B * 1e3!r} mT", "name": f"{goal.name}_best",
                        "deform.field": f"0:{B * 1e3!r} mT:11"})
    return keypaths.with_values(goal.design_raw, assignments)


def _rows_csv(goal, results) -> list[dict]:
    out = []
    for c, r in enumerate(results):
        xs = {f"{b.name}_{b.units}" if b.units not in ("1", "") else b.name: r["x"][b.key] for b in goal.bounds}
        base = {"candidate": c, **xs, "particles": r["particles"]}
        rows = r["rows"] or [(math.nan, math.nan, "")]
        for B, v, msg in rows:
            err = abs(v - goal.target) if np.isfinite(v) else math.nan
            out.append({**base, "field_T": B, f"achieved_{goal.units}": v, f"error_{goal.units}": err,
                        "feasible": r["feasible"], "reason": r["reason"] if not r["rows"] else msg})
    return out


def _pareto_csv(goal, results) -> list[dict]:
    second = [r["field"] if (goal.minimize == "field" and r["reached"]) else
              (r["error"] if goal.minimize == "particles" else math.nan) for r in results]
    flags = pareto_flags([(float(r["particles"]) if r["feasible"] else math.nan, s)
                          for r, s in zip(results, second)])
    rows = []
    for c, (r, f) in enumerate(zip(results, flags)):
        rows.append({"candidate": c, "particles": r["particles"], "field_T": r["field"],
                     f"achieved_{goal.units}": r["achieved"], f"error_{goal.units}": r["error"],
                     "reached": r["reached"], "feasible": r["feasible"], "pareto": f})
    return rows


def plot_pareto(goal, rows, png) -> str:
    from ..io.plot import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    col = "field_T" if goal.minimize == "field" else f"error_{goal.units}"
    scale = 1e3 if goal.minimize == "field" else 1.0
    shown = [r for r in rows if r["feasible"] and np.isfinite(r[col])
             and (r["reached"] or goal.minimize == "particles")]
    missed = [r for r in rows if r["feasible"] and not r["reached"] and goal.minimize == "field"]
    if shown:
        ax.scatter([r["particles"] for r in shown], [r[col] * scale for r in shown], c="0.6", s=14,
                   label="candidates")
        front = sorted((r["particles"], r[col] * scale) for r in shown if r["pareto"])
        ax.plot([p[0] for p in front], [p[1] for p in front], "o-", c="C3", label="Pareto front")
    if missed:
        ax.scatter([r["particles"] for r in missed], [goal.at * 1e3] * len(missed), marker="x", c="k",
                   label=f"not reached up to {goal.at * 1e3:g} mT")
    if shown or missed:
        ax.legend()
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("particles")
    ax.set_ylabel("field reaching the target (mT)" if goal.minimize == "field"
                  else f"|achieved - target| ({goal.units})")
    ax.set_title(f"{goal.name}: {goal.output} = {goal.target:g} {goal.units}")
    return str(save_figure(fig, png))


# ---------------------------------------------------------------------------------------
def optimize(goal, out="out", workers=None, scheduler=None, client=None, plots=True) -> dict:
    """Run the inverse design of ``goal`` (a :class:`Goal` or a goal-file path); returns the
    summary (the ``--json`` object; module docstring)."""
    from .run import dask_client

    t0 = time.perf_counter()
    if not isinstance(goal, Goal):
        goal = load_goal(goal)
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise MagflexInputError(f"Input --workers must be a positive integer; instead received {workers!r}")
    if client is not None:
        results = search(goal, client)
    else:
        with dask_client(workers, scheduler) as cl:
            results = search(goal, cl)
    best = best_of(goal, results)
    folder = outdir(Path(out) / goal.name)
    design_file = folder / "best_design.toml"
    atomic_write_text(design_file, toml_text(best_design_raw(goal, best)))
    write_csv(folder / "evaluations.csv", _rows_csv(goal, results))
    prow = _pareto_csv(goal, results)
    write_csv(folder / "pareto.csv", prow)
    files = [str(design_file), str(folder / "evaluations.csv"), str(folder / "pareto.csv")]
    if plots:
        files.append(plot_pareto(goal, prow, folder / "pareto.png"))
    summary = {"converged": bool(best["reached"]), "target": goal.target, "tolerance": goal.tolerance,
               "achieved": best["achieved"], "error": best["error"], "units": goal.units,
               "output": goal.output, "minimize": goal.minimize,
               "field_T": best["field"], "particles": best["particles"],
               "parameters": {b.key: best["x"][b.key] for b in goal.bounds},
               "design_file": str(design_file), "feasible": best["feasible"], "reason": best["reason"],
               "candidates": len(results), "evaluations": sum(len(r["rows"]) for r in results),
               "infeasible": sum(not r["feasible"] for r in results),
               "goal": goal.name, "files": files, "time_s": time.perf_counter() - t0}
    summary = {k: _finite_or_none(v) for k, v in summary.items()}
    write_json(folder / "summary.json", summary)
    return summary


def _finite_or_none(v):
    """NaN -> None (the summary is strict JSON)."""
    return None if isinstance(v, float) and not math.isfinite(v) else v
