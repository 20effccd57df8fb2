"""Reading and checking a goal file (``magflex optimize GOAL.toml``, see
:mod:`magflex.study.optimize`).

The goal file::

    [goal]
    name = "optimize_bending"          # output folder OUT/<name>/ (default: the file name)
    design = "bending"                 # base design: a built-in example or a path
    minimize = "field"                 # "field" (least field reaching the target) or "particles"
    [goal.target]
    output = "bending_angle"           # a deform output: bending_angle, length_change
    value = "20 deg"                   # SI number (rad, m) or a quantity with units
    tolerance = "0.5 deg"              # reached when |achieved - value| <= tolerance
    at = "100 mT"                      # minimize = "particles": the field; "field": the largest allowed
    [parameters]                       # key paths of the design file, with bounds
    "particles.layout.count" = { bounds = [2, 5], integer = true }
    "particles.layout.gap" = { bounds = ["0.6 R", "1.5 R"] }
    [fabrication]
    min_gap = "0.3 R"                  # smallest surface gap between neighbouring spheres
    [optimizer]
    seed = 0                           # differential evolution (several continuous parameters)
    maxiter = 3
    popsize = 4
    field_points = 8                   # minimize = "field": the coarse sweep bracketing the root
    polish = 12                        # evaluations of the local (Powell) polish after DE; 0: none

:func:`load_goal` returns a :class:`Goal`; every error is a :class:`GoalFileError` (exit 2)
naming the entry.  Targets other than deform outputs (``grip_force`` of ``robot``,
``speed`` of ``simulate``) are named in :data:`LATER` and refused with that reason.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..design.schema.kinds import Ctx, Text, show
from ..errors import DesignFileError, MagflexInputError
from ..units import QUANTITY_PARSE_ERRORS, Q_
from . import keypaths
from .spec import StudyFileError, _converter, _load_base, _read_toml, resolve_design, schema_of

#: target outputs supported now: deform output -> (units of target/tolerance/achieved, SI units)
TARGETS = {"bending_angle": ("deg", "rad"), "length_change": ("m", "m")}
#: outputs a later version may target (other commands)
LATER = {"grip_force": "robot", "contact_force": "robot", "speed": "simulate",
         "body_lengths_per_cycle": "simulate"}
MINIMIZE = ("field", "particles")
TOP = ("goal", "parameters", "fabrication", "optimizer")
COUNT_KEY = "particles.layout.count"


class GoalFileError(StudyFileError):
    """A goal file has an unknown key, a missing key or a bad value (``key_path`` names it)."""

    def __init__(self, key_path: str, message: str):
        self.key_path = key_path
        MagflexInputError.__init__(self, f"goal file entry '{key_path}': {message}")


@dataclass(frozen=True)
class Bound:
    """A design parameter's bounds: ``lo``, ``hi`` in the coordinate's units (SI, or a
    multiple of R for a gap written in R); ``form`` as :class:`magflex.study.spec.Parameter`."""

    key: str
    lo: float
    hi: float
    units: str
    form: str
    integer: bool

    @property
    def name(self) -> str:
        return self.key.replace(".", "_")

    def design_value(self, x):
        if self.integer:
            return int(round(x))
        return f"{float(x)!r} R" if self.form == "R" else float(x)


@dataclass(frozen=True)
class Goal:
    path: Path
    name: str
    design_path: Path
    design_raw: dict
    output: str
    units: str            # the units of target / tolerance / achieved (the study output's)
    target: float
    tolerance: float
    at: float             # T
    minimize: str
    bounds: tuple         # of Bound
    min_gap: tuple | None  # ("R", x) or ("m", x)
    seed: int = 0
    maxiter: int = 3
    popsize: int = 4
    field_points: int = 8
    polish: int = 12


def load_goal(path) -> Goal:
    """Read and check a goal file (module docstring)."""
    from ..io.files import read_toml

    path, raw = read_toml(path, "goal", GoalFileError)
    return goal_from_dict(raw, path)


def goal_from_dict(raw: dict, path: Path) -> Goal:
    for k in raw:
        if k not in TOP:
            raise GoalFileError(k, f"unknown key; expected one of {list(TOP)}")
    head = _table(raw, "goal", required=True)
    _known(head, "goal", ("name", "design", "minimize", "target", "description"))
    if "design" not in head:
        raise GoalFileError("goal.design", "missing (a built-in example or a design file path)")
    try:
        design_path = resolve_design(head["design"], path.parent)
    except StudyFileError as exc:
        raise GoalFileError("goal.design", str(exc).split(": ", 1)[1]) from None
    design_raw = _read_toml(design_path)
    if "robot" in design_raw or "matrix" not in design_raw:
        raise GoalFileError("goal.design", "must be a design file with a [matrix] section (`deform` "
                            f"targets); instead received {show(head['design'])}")
    _load_base(design_raw, design_path, "design")
    minimize = head.get("minimize", "field")
    if minimize not in MINIMIZE:
        raise GoalFileError("goal.minimize", f"must be one of {list(MINIMIZE)}; instead received {show(minimize)}")
    output, units, target, tol, at = _target(head.get("target"))
    bounds = _bounds(raw.get("parameters"), design_raw)
    fab = _table(raw, "fabrication")
    _known(fab, "fabrication", ("min_gap",))
    min_gap = _min_gap(fab["min_gap"]) if "min_gap" in fab else None
    opt = _table(raw, "optimizer")
    _known(opt, "optimizer", ("seed", "maxiter", "popsize", "field_points", "polish"))
    ints = {k: _int(opt, k, d, lo) for k, d, lo in
            (("seed", 0, 0), ("maxiter", 3, 1), ("popsize", 4, 1), ("field_points", 8, 2),
             ("polish", 12, 0))}
    name = head.get("name", path.stem)
    try:
        Text(folder_name=True).check(name, "goal.name", Ctx(None))
    except DesignFileError as exc:
        raise GoalFileError("goal.name", str(exc).split(": ", 1)[1]) from None
    return Goal(path, name, design_path, design_raw, output, units, target,
                tol, at, minimize, bounds, min_gap, **ints)


def _table(raw, key, required=False) -> dict:
    v = raw.get(key, {} if not required else None)
    if not isinstance(v, dict):
        raise GoalFileError(key, f"{'missing table' if v is None else 'must be a table'} [{key}]")
    return v


def _known(table, where, keys):
    for k in table:
        if k not in keys:
            raise GoalFileError(f"{where}.{k}", f"unknown key; expected one of {list(keys)}")


def _int(table, key, default, lo):
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise GoalFileError(f"optimizer.{key}", f"must be an integer >= {lo}; instead received {show(v)}")
    return v


def _quantity(v, dims, where, what) -> float:
    """A number (SI) or a quantity string of one of ``dims`` ({dimensionality-name: unit}),
    in the first matching unit."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if isinstance(v, str):
        try:
            q = Q_(v)
        except QUANTITY_PARSE_ERRORS:
            q = None
        for unit in dims:
            if q is not None and hasattr(q, "to") and q.check(Q_(1, unit).dimensionality):
                return float(q.to(unit).magnitude)
    raise GoalFileError(where, f"must be {what}; instead received {show(v)}")


def _target(t):
    if not isinstance(t, dict):
        raise GoalFileError("goal.target", "missing table [goal.target] (output, value, tolerance, at)")
    _known(t, "goal.target", ("output", "value", "tolerance", "at"))
    out = t.get("output")
    if out in LATER:
        raise GoalFileError("goal.target.output", f"is not supported yet: {show(out)} is an output of "
                            f"`{LATER[out]}`; this version targets outputs of `deform`: {', '.join(TARGETS)}")
    if out not in TARGETS:
        raise GoalFileError("goal.target.output", f"must be one of {', '.join(TARGETS)}; instead received {show(out)}")
    for k in ("value", "tolerance", "at"):
        if k not in t:
            raise GoalFileError(f"goal.target.{k}", "missing")
    units, si = TARGETS[out]
    what = ('an angle (e.g. "20 deg" or a number in rad)' if out == "bending_angle"
            else 'a length (e.g. "-50 um" or a number in m)')
    scale = 1.0 if units == si else float(Q_(1, si).to(units).magnitude)

    def read(k):
        v = t[k]
        x = _quantity(v, (units,), f"goal.target.{k}", what)
        return x * scale if isinstance(v, (int, float)) else x

    value, tol = read("value"), read("tolerance")
    if not tol > 0:
        raise GoalFileError("goal.target.tolerance", f"must be positive; instead received {show(t['tolerance'])}")
    at = _quantity(t["at"], ("T",), "goal.target.at", 'a magnetic flux density (e.g. "100 mT" or a number in T)')
    if not at > 0:
        raise GoalFileError("goal.target.at", f"must be a positive field; instead received {show(t['at'])}")
    return out, units, value, tol, at


def _bounds(table, design_raw) -> tuple:
    if not isinstance(table, dict) or not table:
        raise GoalFileError("parameters", 'must be a table of design key paths with bounds (e.g. '
                            '"particles.layout.gap" = { bounds = ["0.5 R", "1.5 R"] })')
    return tuple(_bound(k, v, design_raw) for k, v in table.items())


def _bound(key, spec, design_raw) -> Bound:
    where = f'parameters."{key}"'
    schema = schema_of("design")
    sk = keypaths.kind_at(schema, key)
    base = keypaths.get(design_raw, key, None)
    in_base = base is not None and not isinstance(base, dict)
    if keypaths.is_missing(sk) or (sk is None and not in_base):
        valid = keypaths.leaf_paths(design_raw) + keypaths.schema_paths(schema)
        raise GoalFileError(where, f"must be a key path of the base design file (or of its schema); "
                            f"instead received {show(key)}; nearest valid keys: "
                            f"{', '.join(keypaths.nearest(key, valid))}")
    if key == "field.B":
        raise GoalFileError(where, "must not be the field: the field is what minimize = \"field\" finds, "
                            "and goal.target.at gives it otherwise")
    if not isinstance(spec, dict) or "bounds" not in spec or set(spec) - {"bounds", "integer"}:
        raise GoalFileError(where, f"must be {{ bounds = [lo, hi] }} (integer = true for a count); "
                            f"instead received {show(spec)}")
    try:
        conv = _converter(sk, base if in_base else None, where)
    except StudyFileError as exc:
        raise GoalFileError(exc.key_path, str(exc).split(": ", 1)[1]) from None
    integer = bool(spec.get("integer", False))
    if not conv.numeric or (conv.form == "int") != integer:
        raise GoalFileError(f"{where}.integer", f"must be {'true' if conv.form == 'int' else 'false (or absent)'} "
                            f"for this key, which holds {conv.kind.describe()}")
    b = spec["bounds"]
    if not isinstance(b, list) or len(b) != 2:
        raise GoalFileError(f"{where}.bounds", f"must be [lo, hi]; instead received {show(b)}")
    try:
        lo, hi = (conv.coord(v, f"{where}.bounds[{i}]") for i, v in enumerate(b))
    except StudyFileError as exc:
        raise GoalFileError(exc.key_path, str(exc).split(": ", 1)[1]) from None
    if not (lo <= hi if integer else lo < hi):
        raise GoalFileError(f"{where}.bounds", f"must have lo {'<=' if integer else '<'} hi; instead "
                            f"received {show(b)}")
    return Bound(key, float(lo), float(hi), conv.units, conv.form, integer)


def _min_gap(v):
    if isinstance(v, str) and v.strip().endswith("R") and not v.strip().endswith("mR"):
        try:
            return ("R", float(v.strip()[:-1]))
        except ValueError:
            pass
    elif v is not None:
        return ("m", _quantity(v, ("m",), "fabrication.min_gap", "a length"))
    raise GoalFileError("fabrication.min_gap", f'must be a length ("40 um") or a multiple of R ("0.3 R"); '
                        f"instead received {show(v)}")
