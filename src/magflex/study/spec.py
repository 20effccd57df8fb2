"""Reading and checking a study file (the schema: :mod:`magflex.study`).

:func:`load_study` returns a :class:`Study`: the base design (its parsed TOML and kind), the
parameters (each a key path of the design file with its values in SI, or LHS bounds), the
measures (command, output, ``at`` in SI) and the study's digest.  Every error is a
:class:`StudyFileError` (exit 2) naming the entry: ``study file entry
'parameters."matrix.width".start': must be a positive length (e.g. "0.6 mm" or a number in
m); instead received "20 mT" (a magnetic flux density)``.  A key path that the base design
does not hold (and its schema does not know) names the nearest valid keys.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..design.schema.kinds import (Ctx, Enum, Gap, Integer, Key, ListOf, Material, Number, Quantity,
                                   Range, Table, Text, POSITIVE, _dimensionality, show)
from ..errors import DesignFileError, MagflexInputError
from ..units import DIMENSIONS, QUANTITY_PARSE_ERRORS, Q_
from . import keypaths
from .outputs import COMMANDS, DESIGN_KIND, OUTPUTS

#: names the dataset uses itself
RESERVED = ("B", "t", "point", "status", "message", "converged")


class StudyFileError(DesignFileError):
    """A study file has an unknown key, a missing key or a bad value (``key_path`` names it)."""

    def __init__(self, key_path: str, message: str):
        self.key_path = key_path
        MagflexInputError.__init__(self, f"study file entry '{key_path}': {message}")


def _rewrap(exc: DesignFileError) -> StudyFileError:
    """A schema error raised while checking a study entry, as a study-file error."""
    prefix = f"design file entry '{exc.key_path}': "
    text = str(exc)
    return StudyFileError(exc.key_path, text[len(prefix):] if text.startswith(prefix) else text)


STUDY = Table({
    "name": Key(Text(folder_name=True), doc="the study's name (its output folder OUT/<name>/)"),
    "description": Key(Text(), doc="free text"),
    "design": Key(Text(), required=True, doc="base design: a built-in example or a path"),
    "lhs": Key(Table({"samples": Key(Integer(Range(1, 1_000_000)), required=True, doc="points"),
                      "seed": Key(Integer(Range(0)), default=0, doc="random seed")}),
               doc="Latin hypercube over the parameters given with bounds"),
})

MEASURE = Table({
    "command": Key(Enum(COMMANDS), required=True, doc="the magflex command"),
    "output": Key(Text(), required=True, doc="one of the command's outputs"),
    "at": Key(Text(), doc="fields or times"),      # checked by _at (a string, list or number)
    "name": Key(Text(), doc="the variable's name (default: the output)"),
    "particle": Key(Integer(), doc="forces: the particle of per-particle outputs"),
})

TOP = ("study", "parameters", "measure")


@dataclass(frozen=True)
class Parameter:
    """A varied key of the design file.  ``values``: the coordinate values (SI floats, or
    the multiple of R of a gap written in R, or strings); ``bounds``: (lo, hi) of an LHS
    parameter (then ``values`` is empty); ``units``: of the coordinate; ``form``: how a
    value is written into the design file (``"si"``, ``"R"``, ``"int"``, ``"text"``)."""

    name: str
    key: str
    values: tuple
    units: str
    form: str
    bounds: tuple | None = None

    def design_value(self, x):
        """The entry written into the design file for the coordinate value ``x``."""
        if self.form == "R":
            return f"{float(x)!r} R"
        if self.form == "int":
            return int(x)
        if self.form == "text":
            return str(x)
        return float(x)


@dataclass(frozen=True)
class Measure:
    command: str
    output: str
    name: str
    units: str
    axis: str | None          # "field" / "time": ``at`` indexes it; None: one value per point
    at: tuple | None          # SI (T or s); None: at the design's own field
    particle: int = -1


@dataclass(frozen=True)
class Study:
    path: Path
    name: str
    digest: str
    design_path: Path
    design_kind: str           # "design" (forces, deform) or "robot" (robot, simulate)
    design_raw: dict
    parameters: tuple
    measures: tuple
    sampling: str              # "grid" or "lhs"
    samples: int = 0
    seed: int = 0

    @property
    def fields(self) -> tuple:
        """The study's field axis (T): every field ``at`` of the measures, sorted."""
        return _union(m.at for m in self.measures if m.axis == "field" and m.at is not None)

    @property
    def times(self) -> tuple:
        return _union(m.at for m in self.measures if m.axis == "time" and m.at is not None)


def _union(ats) -> tuple:
    vals = sorted({float(x) for a in ats for x in a})
    return tuple(vals)


# ---------------------------------------------------------------------------------------
def load_study(path) -> Study:
    """Read and check a study file (see :mod:`magflex.study`)."""
    from ..io.files import read_toml

    path, raw = read_toml(path, "study", StudyFileError)
    return study_from_dict(raw, path)


def study_from_dict(raw: dict, path: Path) -> Study:
    from ..io.runstore import signature

    for k in raw:
        if k not in TOP:
            raise StudyFileError(k, f"unknown key; expected one of {list(TOP)}")
    if "study" not in raw:
        raise StudyFileError("study", "missing table [study] (with design = the base design)")
    try:
        head = STUDY.check(raw["study"], "study", Ctx(None))
    except DesignFileError as exc:
        raise _rewrap(exc) from None
    design_path = resolve_design(raw["study"]["design"], path.parent)
    design_raw = _read_toml(design_path)
    kind = "robot" if "robot" in design_raw else "design"
    _load_base(design_raw, design_path, kind)
    params = _parameters(raw.get("parameters"), design_raw, kind, "lhs" in head)
    measures = _measures(raw.get("measure"), kind, design_raw)
    names = [p.name for p in params] + [m.name for m in measures]
    for n in names:
        if names.count(n) > 1 or n in RESERVED:
            raise StudyFileError("parameters" if n in [p.name for p in params] else "measure",
                                 f"must give every parameter and measure its own name (set name = ...), "
                                 f"not one of {list(RESERVED)}; instead received the name {n!r} "
                                 f"{'twice' if names.count(n) > 1 else ''}".rstrip())
    lhs = head.get("lhs")
    name = raw["study"].get("name", path.stem)
    digest = signature({"study": raw, "design": design_raw})
    return Study(path, name, digest, design_path, kind, design_raw, tuple(params), tuple(measures),
                 "lhs" if lhs else "grid", int(lhs["samples"]) if lhs else 0,
                 int(lhs.get("seed", 0)) if lhs else 0)


def resolve_design(text: str, folder: Path) -> Path:
    """A path relative to the study file's folder, or the name of a built-in example."""
    from .. import examples

    for cand in (folder / text, folder / f"{text}.toml"):
        if cand.is_file():
            return cand
    try:
        return examples.path(text)
    except MagflexInputError:
        raise StudyFileError("study.design", f"must be a design file (a path relative to the study "
                             f"file's folder {str(folder)!r}) or a built-in example "
                             f"({', '.join(examples.names())}); instead received {show(text)}") from None


def _read_toml(p: Path) -> dict:
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError("study.design", f"{p} is not valid TOML: {exc}") from None


def _load_base(raw: dict, path: Path, kind: str):
    """The base design must load as it is (its own errors name their entries)."""
    if kind == "robot":
        from ..robots.designfile import RobotDesign

        return RobotDesign(raw, path)
    from ..design.designfile import design_from_dict

    return design_from_dict(raw, base=path.parent, path=path)


def schema_of(kind: str) -> Table:
    if kind == "robot":
        from ..robots.designfile import SCHEMA
    else:
        from ..design.schema import SCHEMA
    return SCHEMA


# ---------------------------------------------------------------------------------------
# parameters
def _parameters(table, design_raw, kind, lhs) -> list[Parameter]:
    if not isinstance(table, dict) or not table:
        raise StudyFileError("parameters", "must be a table of design-file key paths and their values "
                             '(e.g. "particles.layout.gap" = ["0.5 R", "1 R"]); instead received '
                             f"{show(table) if table is not None else 'nothing'}")
    params = [_parameter(key, spec, design_raw, kind) for key, spec in table.items()]
    lasts = [p.key.split(".")[-1] for p in params]
    params = [p if p.name != p.key.split(".")[-1] or (lasts.count(p.name) == 1 and p.name not in RESERVED)
              else dataclasses.replace(p, name=p.key.replace(".", "_")) for p in params]
    with_bounds = [p for p in params if p.bounds is not None]
    if lhs and len(with_bounds) != len(params):
        p = next(p for p in params if p.bounds is None)
        raise StudyFileError(f'parameters."{p.key}"', "must give bounds = [lo, hi] in a Latin-hypercube "
                             "study (study.lhs); instead received a list or range")
    if not lhs and with_bounds:
        raise StudyFileError(f'parameters."{with_bounds[0].key}".bounds', "needs study.lhs = { samples = "
                             "N, seed = S } (bounds are sampled by a Latin hypercube)")
    return params


def _parameter(key: str, spec, design_raw: dict, kind: str) -> Parameter:
    where = f'parameters."{key}"'
    schema = schema_of(kind)
    sk = keypaths.kind_at(schema, key)
    base = keypaths.get(design_raw, key, None)
    in_base = base is not None and not isinstance(base, dict)
    if keypaths.is_missing(sk) or (sk is None and not in_base):
        valid = [p for p in keypaths.leaf_paths(design_raw) if not isinstance(keypaths.get(design_raw, p), list)]
        valid += [p for p in keypaths.schema_paths(schema)]
        near = keypaths.nearest(key, valid)
        raise StudyFileError(where, f"must be a key path of the base design file (or of its schema); "
                             f"instead received {show(key)}, which it does not hold; nearest valid keys: "
                             f"{', '.join(near)}")
    conv = _converter(sk, base if in_base else None, where)
    name, values, bounds = key.split(".")[-1], (), None
    if isinstance(spec, dict):
        spec = dict(spec)
        if "name" in spec:
            name = spec.pop("name")
            if not isinstance(name, str) or not name.isidentifier():
                raise StudyFileError(f"{where}.name", f"must be a name (letters, digits, _); instead received "
                                     f"{show(name)}")
        forms = [f for f in ("values", "start", "bounds") if f in spec]
        allowed = {"values": {"values"}, "start": {"start", "stop", "num"}, "bounds": {"bounds"}}
        if len(forms) != 1 or set(spec) - allowed[forms[0]]:
            raise StudyFileError(where, "must be a list of values, { values = [...] }, a range { start, "
                                 "stop, num } or LHS { bounds = [lo, hi] } (each with an optional name); "
                                 f"instead received {show(spec)}")
        form = forms[0]
        if form == "values":
            values = _values(spec["values"], conv, f"{where}.values")
        elif form == "start":
            values = _range(spec, conv, where)
        else:
            bounds = _bounds(spec["bounds"], conv, f"{where}.bounds")
    else:
        values = _values(spec, conv, where)
    return Parameter(name, key, tuple(values), conv.units, conv.form, bounds)


@dataclass(frozen=True)
class _Conv:
    """How one key's values are read: ``kind`` checks one value and gives its coordinate."""

    kind: object
    units: str
    form: str
    numeric: bool

    def coord(self, v, where):
        try:
            x = self.kind.check(v, where, Ctx(None))
        except StudyFileError:
            raise
        except DesignFileError as exc:
            raise _rewrap(exc) from None
        if isinstance(self.kind, Gap):
            unit, x = x
            if (unit == "R") != (self.form == "R"):
                raise StudyFileError(where, f"must be a gap of the same form as the others ("
                                     f"{'a multiple of R' if self.form == 'R' else 'a length'}); "
                                     f"instead received {show(v)}")
        if isinstance(self.kind, Material) and not isinstance(x, str):
            raise StudyFileError(where, f"must be a preset name; instead received {show(v)}")
        return x


def _converter(kind, base, where) -> _Conv:
    if kind is None:
        kind = _kind_of_value(base, where)
    if isinstance(kind, Quantity):
        return _Conv(kind, DIMENSIONS[kind.dim][1] or "1", "si", True)
    if isinstance(kind, Gap):
        in_R = isinstance(base, str) and base.strip().endswith("R") and not base.strip().endswith("mR")
        return _Conv(kind, "R" if in_R or base is None else "m", "R" if in_R or base is None else "si", True)
    if isinstance(kind, Integer):
        return _Conv(kind, "1", "int", True)
    if isinstance(kind, Number):
        return _Conv(kind, "1", "si", True)
    if isinstance(kind, (Enum, Text, Material)):
        return _Conv(kind, "", "text", False)
    raise StudyFileError(where, f"must name a scalar entry of the design file (a number, a quantity "
                         f"with units, a gap or a name); instead it holds {kind.describe()}")


def _kind_of_value(v, where):
    """The kind of an entry the schema does not check, from the base design's value."""
    if isinstance(v, bool) or isinstance(v, (list, dict)):
        raise StudyFileError(where, f"must name a scalar entry of the design file; instead it holds {show(v)}")
    if isinstance(v, int):
        return Integer()
    if isinstance(v, float):
        return Number()
    txt = v.strip()
    if txt.endswith("R") and not txt.endswith("mR"):
        return Gap(POSITIVE)
    try:
        q = Q_(txt)
    except QUANTITY_PARSE_ERRORS:
        return Text()
    if not hasattr(q, "dimensionality"):
        return Number()
    for dim in DIMENSIONS:
        if dim != "magnetization" and q.dimensionality == _dimensionality(dim):
            return Quantity(dim)
    return Text()


def _values(spec, conv, where) -> list:
    if not isinstance(spec, list) or not spec:
        raise StudyFileError(where, "must be a non-empty list of values, a range { start, stop, num } or "
                             f"LHS bounds {{ bounds = [lo, hi] }}; instead received {show(spec)}")
    vals = [conv.coord(v, f"{where}[{i}]") for i, v in enumerate(spec)]
    if len(set(vals)) != len(vals):
        raise StudyFileError(where, f"must list distinct values; instead received {show(spec)}")
    return vals


def _range(spec, conv, where) -> list:
    if not conv.numeric:
        raise StudyFileError(where, f"must be a list of names (a range needs numbers); instead received {show(spec)}")
    for k in ("start", "stop", "num"):
        if k not in spec:
            raise StudyFileError(f"{where}.{k}", "missing (a range needs start, stop and num)")
    num = spec["num"]
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise StudyFileError(f"{where}.num", f"must be an integer >= 1; instead received {show(num)}")
    lo, hi = conv.coord(spec["start"], f"{where}.start"), conv.coord(spec["stop"], f"{where}.stop")
    vals = np.linspace(lo, hi, num)
    if conv.form == "int":
        if not np.allclose(vals, np.round(vals)):
            raise StudyFileError(where, f"must step by whole numbers (an integer key); instead received {show(spec)}")
        vals = np.round(vals).astype(int)
    vals = [float(f"{v:.12g}") for v in vals.tolist()] if conv.form != "int" else vals.tolist()
    if len(set(vals)) != len(vals):
        raise StudyFileError(where, f"must have distinct values (start != stop with num > 1); instead "
                             f"received {show(spec)}")
    return vals


def _bounds(spec, conv, where) -> tuple:
    if not conv.numeric or conv.form == "int":
        raise StudyFileError(where, "must be bounds of a continuous quantity (LHS samples numbers); "
                             f"the key holds {conv.kind.describe()}")
    if not isinstance(spec, list) or len(spec) != 2:
        raise StudyFileError(where, f"must be [lo, hi]; instead received {show(spec)}")
    lo, hi = conv.coord(spec[0], f"{where}[0]"), conv.coord(spec[1], f"{where}[1]")
    if not lo < hi:
        raise StudyFileError(where, f"must have lo < hi; instead received {show(spec)}")
    return (lo, hi)


# ---------------------------------------------------------------------------------------
# measures
def _measures(lst, kind, design_raw) -> list[Measure]:
    if not isinstance(lst, list) or not lst:
        raise StudyFileError("measure", "must be one or more [[measure]] tables (command, output, "
                             f"optional at); instead received {show(lst) if lst is not None else 'nothing'}")
    return [_measure(m, f"measure[{i}]", kind, design_raw) for i, m in enumerate(lst)]


def _measure(m, where, kind, design_raw) -> Measure:
    if not isinstance(m, dict):
        raise StudyFileError(where, f"must be a table (command, output, at); instead received {show(m)}")
    at_raw = m.get("at")
    try:
        MEASURE.check({k: v for k, v in m.items() if k != "at"}, where, Ctx(None))
    except StudyFileError:
        raise
    except DesignFileError as exc:
        raise _rewrap(exc) from None
    cmd, out = m["command"], m["output"]
    outs = OUTPUTS[cmd]
    if out not in outs:
        raise StudyFileError(f"{where}.output", f"must be an output of {cmd!r} (one of "
                             f"{', '.join(sorted(outs))}); instead received {show(out)}")
    need = DESIGN_KIND[cmd]
    if need != kind:
        raise StudyFileError(f"{where}.command", f"must be a command for the base design, a "
                             f"{'robot design (robot, simulate)' if kind == 'robot' else 'design file (forces, deform)'}; "
                             f"instead received {show(cmd)}, which reads a "
                             f"{'robot design file' if need == 'robot' else 'design file with [particles]'}")
    if cmd == "deform" and "matrix" not in design_raw:
        raise StudyFileError(f"{where}.command", 'must be a command the base design supports: "deform" '
                             "needs a [matrix] section; instead received \"deform\"")
    spec = outs[out]
    if spec.axis is None and at_raw is not None:
        raise StudyFileError(f"{where}.at", f"must be absent: {cmd} {out!r} is one value per run; "
                             f"instead received {show(at_raw)}")
    if at_raw is None and not spec.at_optional:
        raise StudyFileError(f"{where}.at", f"missing: {cmd} {out!r} is read at times (e.g. at = \"0:1 s:11\")")
    at = None if at_raw is None else _at(at_raw, "time" if spec.axis == "time" else "magnetic_flux_density",
                                         f"{where}.at")
    particle = m.get("particle", -1)
    if "particle" in m and not spec.per_particle:
        raise StudyFileError(f"{where}.particle", f"must be absent: {out!r} is not a per-particle output")
    return Measure(cmd, out, m.get("name", out), spec.units, spec.axis, at, int(particle))


def _at(v, dim, where) -> tuple:
    from ..design.schema.kinds import Sweep

    nonneg = Range(0)
    try:
        if isinstance(v, str):
            vals = Sweep(dim).check(v, where, Ctx(None))
        else:
            vals = ListOf(Quantity(dim, nonneg)).check(v if isinstance(v, list) else [v], where, Ctx(None))
    except DesignFileError as exc:
        raise _rewrap(exc) from None
    if any(x < 0 for x in vals):
        raise StudyFileError(where, f"must be non-negative; instead received {show(v)}")
    return tuple(sorted(set(float(x) for x in vals)))
