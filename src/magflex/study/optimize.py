"""Inverse design (``magflex optimize GOAL.toml``): the design parameters, within their
bounds and the fabrication limits, that make a ``deform``, ``robot`` or ``simulate`` output reach a
target with the least field or the fewest particles.  The goal file (targets, what
"reached" means for each, fabrication limits): :mod:`magflex.study.goal`; one candidate
(the command run for the target, the root find): :mod:`magflex.study.candidate`.

Method (scipy.optimize, no new dependency):

* Integer parameters (``particles.layout.count``, ``robot.parameters.count``) are
  enumerated; the continuous ones are optimised per integer combination by
  :func:`scipy.optimize.differential_evolution` (derivative-free, bounded, ``seed`` fixed:
  reproducible; ``vectorized`` so that each generation is one batch of candidates
  evaluated side by side on Dask), then polished from its best by
  :func:`scipy.optimize.minimize` (Powell, bounded, at most ``optimizer.polish``
  evaluations, one at a time): a small population alone misses narrow target windows
  (measured: 15 candidates missed a window of 11 % of a 1D range).  Each candidate is a
  new geometry and so new 3D calibrations (a strip's rod 10-20 s cold; a robot's arms and
  roots 10-25 s; cached on disk), which dominates the cost: keep ``optimizer.popsize`` x
  ``maxiter`` small.
* ``minimize = "field"``: per candidate the least field reaching the target (a bracketed
  root, :mod:`magflex.study.candidate`); the objective is that field.  ``minimize =
  "particles"``: the output at ``at``; the objective is the error, and the best design is
  the one with the fewest particles that reaches the target.
* A candidate that violates the design schema (spheres touching, outside the strip or the
  arm) or the fabrication limits (``fabrication.min_gap``, ``min_edge``) is an infeasible
  point with its reason, not an error.

Outputs in ``OUT/<name>/``: ``best_design.toml`` (a design file the goal's command,
``magflex deform``, ``robot`` or ``simulate``, accepts: the base design with the best parameters,
its sweep ending on the reported field), ``evaluations.csv`` (every run: parameters,
field, achieved, error, feasible, reason), ``pareto.csv`` / ``pareto.png`` (per candidate:
particles vs field, or vs error; the non-dominated ones flagged), ``candidates.jsonl``
(the journal of evaluated candidates a killed run resumes from, :class:`Journal`).  :func:`optimize`
returns the summary (the ``--json`` object): ``converged`` is True only when the best
design reaches the target (the CLI exits 3 otherwise, with the best found).
"""
from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError
from ..io.checkpoint import checkpoint
from ..io.files import append_jsonl, atomic_write_text, outdir, read_jsonl, write_csv, write_json
from . import keypaths
from .candidate import evaluate_candidate, miss, program_field
from .goal import Goal, load_goal

#: how a target reads in messages and titles (magflex.study.goal: "reached")
REACH_SIGN = {"within": "=", "at_least": ">=", "at_most": "<="}


# ---------------------------------------------------------------------------------------
# the search (client side)
def integer_combinations(goal) -> list[dict]:
    """Every combination of the integer parameters (the fewest-particle ones first)."""
    ints = [b for b in goal.bounds if b.integer]
    ranges = [range(int(math.ceil(b.lo)), int(math.floor(b.hi)) + 1) for b in ints]
    return [dict(zip([b.key for b in ints], c)) for c in itertools.product(*ranges)]


def search(goal, client, journal) -> list[dict]:
    """Every candidate's result (:func:`evaluate_candidate`), in evaluation order: those the
    :class:`Journal` holds taken from it, the new ones evaluated and appended to it."""
    cont = [b for b in goal.bounds if not b.integer]
    combos = integer_combinations(goal)
    results = []

    def batch(xs):
        new = [x for x in xs if _key(x) not in journal.done]
        futs = client.map(evaluate_candidate, [goal] * len(new), new, pure=False)
        for x, r in zip(new, client.gather(futs)):
            journal.add(x, r)
            checkpoint("optimize", len(journal.done))   # (the resume test's kill)
        out = [journal.done[_key(x)] for x in xs]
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


def _key(x: dict) -> str:
    """A candidate's identity: its coordinates, exactly (JSON keeps float64 round trips)."""
    return json.dumps(x, sort_keys=True)


_NUMBERS = ("field", "achieved", "error", "objective")


class Journal:
    """The candidates evaluated so far, one JSON line each in ``OUT/<name>/candidates.jsonl``
    (flushed and fsync'ed as each batch returns), tagged with the goal's digest (the goal,
    its base design and magflex's source): a killed optimisation run again with the same
    goal re-evaluates only the candidates it had not finished -- the search is seeded, so
    it asks for the same candidates in the same order.  Lines of another digest are ignored
    (and kept); ``resume=False`` starts a new file."""

    NAME = "candidates.jsonl"

    def __init__(self, folder: Path, goal, resume=True):
        from dataclasses import asdict

        from ..io.runstore import signature

        self.path = Path(folder) / self.NAME
        self.digest = signature({"goal": asdict(goal)})
        self.done = {}
        if resume and self.path.exists():
            for rec in read_jsonl(self.path):
                if isinstance(rec, dict) and rec.get("digest") == self.digest:
                    self.done[rec["key"]] = _restored(rec["result"])
        elif self.path.exists():
            self.path.unlink()
        self._fh = None

    def add(self, x, result):
        if self._fh is None:
            outdir(self.path.parent)
            self._fh = self.path.open("a", encoding="utf-8")
        self.done[_key(x)] = result
        append_jsonl(self._fh, {"digest": self.digest, "key": _key(x), "result": result})

    def close(self):
        if self._fh is not None:
            self._fh.close()


def _restored(r: dict) -> dict:
    """A journal's result with its NaNs back (strict JSON wrote them as null)."""
    nan = float("nan")
    r = dict(r)
    for k in _NUMBERS:
        if r.get(k) is None:
            r[k] = nan
    r["rows"] = [(nan if B is None else B, nan if v is None else v, m) for B, v, m in r["rows"]]
    return r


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
    """The base design with the best parameters and the name ``<goal name>_best``, its
    sweep 0 .. the reported field in 11 fields (ending on it): a design file's
    ``deform.field`` (and ``field.B`` = that field), a robot file's ``robot.field`` (and
    ``program.B`` when it has a [program]; the sweep scales the program anyway).  A target
    reached without a field (least field 0) gets the sweep 0 .. ``at``: its first state."""
    assignments = {b.key: b.design_value(best["x"][b.key]) for b in goal.bounds}
    B = best["field"] if np.isfinite(best["field"]) and best["field"] > 0 else goal.at
    sweep = f"0:{B * 1e3!r} mT:11"
    assignments["name"] = f"{goal.name}_best"
    if goal.design_kind == "robot":
        assignments["robot.field"] = sweep
        if "program" in goal.design_raw:
            assignments["program.B"] = program_field(B)
    else:
        assignments.update({"field.B": f"{B * 1e3!r} mT", "deform.field": sweep})
    return keypaths.with_values(goal.design_raw, assignments)


def _rows_csv(goal, results) -> list[dict]:
    out = []
    for c, r in enumerate(results):
        xs = {f"{b.name}_{b.units}" if b.units not in ("1", "") else b.name: r["x"][b.key] for b in goal.bounds}
        base = {"candidate": c, **xs, "particles": r["particles"]}
        rows = r["rows"] or [(math.nan, math.nan, "")]
        for B, v, msg in rows:
            err = miss(goal, v)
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
    lo, hi = ax.get_xlim()
    if hi - lo < 2.0:            # one particle count: room for integer ticks either side
        ax.set_xlim(0.5 * (lo + hi) - 1.0, 0.5 * (lo + hi) + 1.0)
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("particles")
    ax.set_ylabel("field reaching the target (mT)" if goal.minimize == "field"
                  else f"|achieved - target| ({goal.units})")
    ax.set_title(f"{goal.name}: {goal.output} {REACH_SIGN[goal.reach]} {goal.target:g} {goal.units}")
    return str(save_figure(fig, png))


# ---------------------------------------------------------------------------------------
def optimize(goal, out="out", workers=None, scheduler=None, client=None, plots=True,
             resume=True) -> dict:
    """Run the inverse design of ``goal`` (a :class:`Goal` or a goal-file path); returns the
    summary (the ``--json`` object; module docstring).  ``resume``: reuse the candidates a
    previous run of the same goal evaluated into ``OUT/<name>/candidates.jsonl``
    (:class:`Journal`)."""
    from .run import dask_client

    t0 = time.perf_counter()
    if not isinstance(goal, Goal):
        goal = load_goal(goal)
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise MagflexInputError(f"Input --workers must be a positive integer; instead received {workers!r}")
    journal = Journal(Path(out) / goal.name, goal, resume=resume)
    known = set(journal.done)
    try:
        if client is not None:
            results = search(goal, client, journal)
        else:
            with dask_client(workers, scheduler) as cl:
                results = search(goal, cl, journal)
    finally:
        journal.close()
    reused = len({_key(r["x"]) for r in results} & known)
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
               "output": goal.output, "reach": goal.reach, "command": goal.command,
               "minimize": goal.minimize,
               "field_T": best["field"], "particles": best["particles"],
               "parameters": {b.key: best["x"][b.key] for b in goal.bounds},
               "design_file": str(design_file), "feasible": best["feasible"], "reason": best["reason"],
               "candidates": len(results), "candidates_reused": reused,
               "evaluations": sum(len(r["rows"]) for r in results),
               "infeasible": sum(not r["feasible"] for r in results),
               "goal": goal.name, "files": files, "time_s": time.perf_counter() - t0}
    summary = {k: _finite_or_none(v) for k, v in summary.items()}
    write_json(folder / "summary.json", summary)
    return summary


def _finite_or_none(v):
    """NaN -> None (the summary is strict JSON)."""
    return None if isinstance(v, float) and not math.isfinite(v) else v
