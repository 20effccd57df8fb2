"""Reading and checking a goal file (``magflex optimize GOAL.toml``, see
:mod:`magflex.study.optimize`).

The goal file::

    [goal]
    name = "optimize_bending"          # output folder OUT/<name>/ (default: the file name)
    design = "bending"                 # base design: a built-in example or a path
    minimize = "field"                 # "field" (least field reaching the target) or "particles"
    [goal.target]
    output = "bending_angle"           # deform: bending_angle, length_change;
                                       # robot: grip_force, contact_force, opening, opening_change;
                                       # simulate: speed
    value = "20 deg"                   # SI number (rad, m, N) or a quantity with units
    tolerance = "0.5 deg"              # see "reached" below
    at = "100 mT"                      # minimize = "particles": the field; "field": the largest allowed
    # reach = "within"                 # within | at_least | at_most (default: per output, below)
    [parameters]                       # key paths of the design file, with bounds
    "particles.layout.count" = { bounds = [2, 5], integer = true }
    "particles.layout.gap" = { bounds = ["0.6 R", "1.5 R"] }
    [fabrication]
    min_gap = "0.3 R"                  # smallest surface gap between neighbouring spheres
    # min_edge = "20 um"               # robot designs: smallest sphere-to-mould-wall clearance
    [optimizer]
    seed = 0                           # differential evolution (several continuous parameters)
    maxiter = 3
    popsize = 4
    field_points = 8                   # minimize = "field": the coarse sweep bracketing the root
    polish = 12                        # evaluations of the local (Powell) polish after DE; 0: none

**The command** is chosen by the target output (:data:`TARGETS`): ``bending_angle`` and
``length_change`` are read from ``deform`` runs of a design file with a ``[matrix]``;
``grip_force`` (N, the total normal force on the objects), ``contact_force`` (N, all
contacts), ``opening`` and ``opening_change`` (m, between the first two arm tips) from
``robot`` runs of a robot design file (``gripper``, ``transporter``, or any ``[robot]``
file).  A robot template's keywords are key paths ``robot.parameters.<keyword>``
(``robot.parameters.count``: spheres per arm; ``robot.parameters.gap``,
``robot.parameters.radius``, ``robot.parameters.half_angle``, ...), checked like the
keyword's value in the base file or, when the file does not set it, its template default.

**Reached** (decision; ``reach`` overrides the default of the output):

* ``within`` (default of the deform outputs): ``|achieved - value| <= tolerance``;
* ``at_least`` (default of ``grip_force``, ``contact_force``: a force target is a threshold,
  "grips with at least 0.15 mN"): ``achieved >= value - tolerance``;
* ``at_most`` (default of ``opening``, ``opening_change``: closing, "the tips come to
  within 4.5 mm" or "close by at least 300 um", value = "-300 um"):
  ``achieved <= value + tolerance``.

The tolerance is thus the accepted miss (two-sided for ``within``, the shortfall for a
threshold).  With ``minimize = "field"`` the least field is the root where the output
equals ``value`` (not the edge of the tolerance band); the error reported is
``|achieved - value|`` for ``within`` and the shortfall (0 once past the threshold) otherwise.

**Fabrication limits**: the design schema's own checks always apply (spheres that overlap,
or lie outside the strip / arm); ``min_gap`` is the surface gap between any two spheres
(of the whole robot: both arms); ``min_edge`` (robot designs only) the clearance of every
sphere to the mould's wall, the outline of ``magflex fabricate`` (arms and base united,
:func:`magflex.robots.fabricate.check_fabrication`; needs the ``fem`` extra).  The number
of particles minimised is the whole design's (a gripper with ``count = 3`` has 6).

:func:`load_goal` returns a :class:`Goal`; every error is a :class:`GoalFileError` (exit 2)
naming the entry.  The per-run outputs (``hold_force``, ``threshold_gradient``,
``body_lengths_per_cycle``) are named in :data:`LATER` and refused with that reason.

**Speed** (``output = "speed"``, m/s along the body axis, negative head first; default
reach ``within``) is read from ``magflex simulate`` runs of a robot design with a
[program], one run per field: ``program.B`` is the field (the program's uniform
amplitude), the run's own [simulation] (cycles or duration) as in the file.  A swimmer's
creep per cycle is a small difference of large strokes: a single run's value moves by up to
a factor of ~2 with the integrator's tolerances (README: "Accuracy" under the swimmer in time),
so a target speed is met *by that run*, which the best design file repeats bit for bit
(the candidate runs with the very ``program.B`` string the best design file gets).
Each evaluation is a whole time integration (seconds to a minute): keep ``field_points``
and the parameters few.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from ..design.schema.kinds import Ctx, Text, show
from ..errors import DesignFileError, MagflexInputError, MissingDependencyError
from ..units import QUANTITY_PARSE_ERRORS, Q_
from . import keypaths
from .spec import StudyFileError, _converter, _load_base, _read_toml, resolve_design, schema_of


@dataclass(frozen=True)
class Target:
    """A target output: the command it is read from, the units of target / tolerance /
    achieved (the command's step values), the SI units of a plain number, the default
    ``reach``, what a value must be (for messages) and whether it must be positive."""

    command: str
    units: str
    si: str
    reach: str
    what: str
    positive: bool = False


_FORCE = 'a force (e.g. "0.15 mN" or a number in N)'
_LENGTH = 'a length (e.g. "-50 um" or a number in m)'
#: target outputs -> Target (the command run for them: magflex.study.tasks.RUNNERS)
TARGETS = {
    "bending_angle": Target("deform", "deg", "rad", "within", 'an angle (e.g. "20 deg" or a number in rad)'),
    "length_change": Target("deform", "m", "m", "within", _LENGTH),
    "grip_force": Target("robot", "N", "N", "at_least", _FORCE, positive=True),
    "contact_force": Target("robot", "N", "N", "at_least", _FORCE, positive=True),
    "opening": Target("robot", "m", "m", "at_most", 'a length (e.g. "4.5 mm" or a number in m)', positive=True),
    "opening_change": Target("robot", "m", "m", "at_most", _LENGTH),
    "speed": Target("simulate", "m/s", "m/s", "within",
                    'a speed along the body axis (e.g. "-2 um/s" or a number in m/s)'),
}
#: outputs a later version may target (other commands, or one value per run)
LATER = {"body_lengths_per_cycle": "simulate (use speed)",
         "hold_force": "robot (one value per run, not at a field)",
         "threshold_gradient": "robot (one value per run, not at a field)"}
REACH = ("within", "at_least", "at_most")
MINIMIZE = ("field", "particles")
TOP = ("goal", "parameters", "fabrication", "optimizer")
#: key paths that hold the field itself (what minimize = "field" finds, or goal.target.at)
FIELD_KEYS = {"design": ("field.B", "deform.field"), "robot": ("robot.field", "program.B")}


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
    command: str = "deform"     # the command the output is read from (TARGETS)
    design_kind: str = "design"  # "design" (deform) or "robot"
    reach: str = "within"       # REACH (module docstring)
    min_edge: float | None = None  # m, robot designs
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
    kind = "robot" if "robot" in design_raw else "design"
    if kind == "design" and "matrix" not in design_raw:
        raise GoalFileError("goal.design", "must be a design file with a [matrix] section (`deform` "
                            f"targets) or a robot design file with [robot]; instead received {show(head['design'])}")
    _load_base(design_raw, design_path, kind)
    minimize = head.get("minimize", "field")
    if minimize not in MINIMIZE:
        raise GoalFileError("goal.minimize", f"must be one of {list(MINIMIZE)}; instead received {show(minimize)}")
    output, spec, target, tol, at, reach = _target(head.get("target"), kind, head["design"], design_raw)
    bounds = _bounds(raw.get("parameters"), design_raw, kind)
    fab = _table(raw, "fabrication")
    _known(fab, "fabrication", ("min_gap", "min_edge"))
    min_gap = _min_gap(fab["min_gap"]) if "min_gap" in fab else None
    min_edge = None
    if "min_edge" in fab:
        if kind != "robot":
            raise GoalFileError("fabrication.min_edge", "applies to robot designs (the mould's wall); a "
                                "design file's schema keeps its spheres inside the strip itself")
        min_edge = _quantity(fab["min_edge"], ("m",), "fabrication.min_edge", 'a length (e.g. "20 um")')
        if not min_edge >= 0:
            raise GoalFileError("fabrication.min_edge", f"must be a length >= 0; instead received "
                                f"{show(fab['min_edge'])}")
        if importlib.util.find_spec("netgen") is None:      # the mould outline of magflex fabricate
            raise MissingDependencyError("ngsolve", "fem", "fabrication.min_edge (the mould outline)")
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
    return Goal(path, name, design_path, design_raw, output, spec.units, target,
                tol, at, minimize, bounds, min_gap, command=spec.command, design_kind=kind,
                reach=reach, min_edge=min_edge, **ints)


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


def _target(t, kind, design, design_raw):
    if not isinstance(t, dict):
        raise GoalFileError("goal.target", "missing table [goal.target] (output, value, tolerance, at)")
    _known(t, "goal.target", ("output", "value", "tolerance", "at", "reach"))
    out = t.get("output")
    if out in LATER:
        raise GoalFileError("goal.target.output", f"is not supported yet: {show(out)} is an output of "
                            f"`{LATER[out]}`; this version targets {', '.join(TARGETS)}")
    if out not in TARGETS:
        raise GoalFileError("goal.target.output", f"must be one of {', '.join(TARGETS)}; instead received {show(out)}")
    spec = TARGETS[out]
    robot_cmds = ("robot", "simulate")
    if (spec.command in robot_cmds) != (kind == "robot"):
        own = robot_cmds if kind == "robot" else ("deform",)
        raise GoalFileError("goal.target.output", f"must be an output of the commands the base design runs "
                            f"(`{'`, `'.join(own)}`: {', '.join(k for k, v in TARGETS.items() if v.command in own)}); "
                            f"instead received {show(out)}, an output of `{spec.command}`, and goal.design "
                            f"{show(design)} is a {'robot design' if kind == 'robot' else 'design file with [matrix]'}")
    if spec.command == "simulate" and "program" not in design_raw:
        raise GoalFileError("goal.target.output", f"{show(out)} is read from `magflex simulate` runs: goal.design "
                            "must have a [program] (the field in time); instead it has none")
    for k in ("value", "tolerance", "at"):
        if k not in t:
            raise GoalFileError(f"goal.target.{k}", "missing")
    reach = t.get("reach", spec.reach)
    if reach not in REACH:
        raise GoalFileError("goal.target.reach", f"must be one of {list(REACH)}; instead received {show(reach)}")
    scale = 1.0 if spec.units == spec.si else float(Q_(1, spec.si).to(spec.units).magnitude)

    def read(k):
        v = t[k]
        x = _quantity(v, (spec.units,), f"goal.target.{k}", spec.what)
        return x * scale if isinstance(v, (int, float)) else x

    value, tol = read("value"), read("tolerance")
    if spec.positive and not value > 0:
        raise GoalFileError("goal.target.value", f"must be positive ({spec.what}); instead received {show(t['value'])}")
    if not tol > 0:
        raise GoalFileError("goal.target.tolerance", f"must be positive; instead received {show(t['tolerance'])}")
    at = _quantity(t["at"], ("T",), "goal.target.at", 'a magnetic flux density (e.g. "100 mT" or a number in T)')
    if not at > 0:
        raise GoalFileError("goal.target.at", f"must be a positive field; instead received {show(t['at'])}")
    return out, spec, value, tol, at, reach


def _bounds(table, design_raw, kind) -> tuple:
    if not isinstance(table, dict) or not table:
        raise GoalFileError("parameters", 'must be a table of design key paths with bounds (e.g. '
                            '"particles.layout.gap" = { bounds = ["0.5 R", "1.5 R"] })')
    return tuple(_bound(k, v, design_raw, kind) for k, v in table.items())


def _template_default(design_raw, key):
    """The template's default of ``robot.parameters.<keyword>`` (None if none or not a template)."""
    template = (design_raw.get("robot") or {}).get("template")
    parts = key.split(".")
    if template is None or len(parts) != 3 or parts[:2] != ["robot", "parameters"]:
        return None
    from ..robots.designfile import template_keywords

    return template_keywords(template).get(parts[2])


def _template_paths(design_raw) -> list[str]:
    template = (design_raw.get("robot") or {}).get("template")
    if template is None:
        return []
    from ..robots.designfile import template_keywords

    return [f"robot.parameters.{k}" for k in template_keywords(template)]


def _bound(key, spec, design_raw, kind) -> Bound:
    where = f'parameters."{key}"'
    schema = schema_of(kind)
    sk = keypaths.kind_at(schema, key)
    base = keypaths.get(design_raw, key, None)
    if base is None and sk is None:
        base = _template_default(design_raw, key)
    in_base = base is not None and not isinstance(base, dict)
    if keypaths.is_missing(sk) or (sk is None and not in_base):
        valid = keypaths.leaf_paths(design_raw) + keypaths.schema_paths(schema) + _template_paths(design_raw)
        raise GoalFileError(where, f"must be a key path of the base design file (or of its schema"
                            f"{' or template' if kind == 'robot' else ''}); "
                            f"instead received {show(key)}; nearest valid keys: "
                            f"{', '.join(keypaths.nearest(key, valid))}")
    if key in FIELD_KEYS[kind]:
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
