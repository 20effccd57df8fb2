"""Value kinds of the design-file schema (quantities, numbers, vectors, sweeps, materials, tables)
and their error messages; see :mod:`magflex.design.schema`."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ...errors import DesignFileError
from ...units import DIMENSIONS, QUANTITY_PARSE_ERRORS, Q_, ureg


# ---------------------------------------------------------------------------------------
# showing what was received
def show(v, limit: int = 120) -> str:
    """A value the way TOML writes it (``true``, ``"100 mm"``, ``[1, 2]``, ``{ a = 1 }``)."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    elif isinstance(v, float):
        s = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    elif isinstance(v, int):
        s = str(v) if abs(v) < 10 ** 30 else f"an integer with {len(str(abs(v)))} digits"
    elif isinstance(v, list):
        s = "[" + ", ".join(show(x, limit) for x in v[:20]) + (", ..." if len(v) > 20 else "") + "]"
    elif isinstance(v, dict):
        s = ("{ " + ", ".join(f"{k} = {show(x, limit)}" for k, x in v.items()) + " }") if v else "{}"
    else:  # TOML dates and times
        s = str(v)
    return s if len(s) <= limit else s[:limit - 4] + " ..."


def _bad(path: str, expected: str, v, note: str = ""):
    raise DesignFileError(path, f"must be {expected}; instead received {show(v)}{note}")


def _join(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _g(x: float) -> str:
    return f"{x:.6g}"


# ---------------------------------------------------------------------------------------
# ranges
@dataclass(frozen=True)
class Range:
    """An interval (open or closed at each end) and/or "non-zero"."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    nonzero: bool = False

    def __contains__(self, x) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        if self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi):
            return False
        return not (self.nonzero and x == 0)

    def describe(self, noun: str, integer: bool = False) -> str:
        """``"a positive length"``, ``"a number in (0, 1)"``, ``"an integer from 1 to 6"``."""
        lo, hi = self.lo, self.hi
        adj = None
        if lo == 0 and hi is None and not self.nonzero:
            adj = "positive" if self.lo_open else "non-negative"
        elif lo is None and hi is None and self.nonzero:
            adj = "non-zero"
        if adj:
            return f"{_article(adj)} {adj} {noun}"
        base = f"{_article(noun)} {noun}"
        if lo is not None and hi is not None:
            if integer and not (self.lo_open or self.hi_open):
                return f"{base} from {_g(lo)} to {_g(hi)}"
            return (f"{base} in {'(' if self.lo_open else '['}{_g(lo)}, {_g(hi)}"
                    f"{')' if self.hi_open else ']'}")
        if lo is not None:
            return f"{base} {'>' if self.lo_open else '>='} {_g(lo)}"
        if hi is not None:
            return f"{base} {'<' if self.hi_open else '<='} {_g(hi)}"
        return base


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeio" else "a"


ANY = Range()
POSITIVE = Range(0, lo_open=True)
NONNEG = Range(0)
NONZERO = Range(nonzero=True)
OPEN_UNIT = Range(0, 1, lo_open=True, hi_open=True)


# ---------------------------------------------------------------------------------------
# quantities
#: an example value and the noun of each unit dimension, for messages
_DIM_TEXT = {
    "length": ("0.6 mm", "length"),
    "magnetic_flux_density": ("100 mT", "magnetic flux density"),
    "magnetic_field_strength": ("80 kA/m", "magnetic field strength"),
    "magnetization": ("1.71 MA/m", "magnetization"),
    "pressure": ("0.0308 MPa", "pressure"),
    "density": ("1030 kg/m^3", "density"),
    "field_gradient": ("1 T/m", "field gradient"),
    "force": ("1 mN", "force"),
    "time": ("1 s", "time"),
    "frequency": ("10 Hz", "frequency"),
    "mass": ("1 mg", "mass"),
    "current": ("1 A", "current"),
    "dimensionless": ("0.5", "number"),
}
# pint evaluates Python-style arithmetic: a numeric power ("10**10**10 mm") can take
# forever, so such strings are refused before pint sees them
_NUMERIC_POWER = re.compile(r"[\d.)]\s*(\*\*|\^)|(\*\*|\^)\s*[-+]?[\d.]+(?:[eE][-+]?\d+)?\s*(\*\*|\^)")
_MAX_QUANTITY_CHARS = 200


def _dimensionality(dim: str):
    s = DIMENSIONS[dim][0]
    return ureg.Quantity(1).dimensionality if s == "" else ureg.get_dimensionality(s)


def _dimension_name(q) -> str:
    """What a parsed quantity is, in words (``"a length"``), for messages."""
    if q.dimensionless:
        return "a number without units"
    for name in DIMENSIONS:
        if name not in ("magnetization", "dimensionless") and q.dimensionality == _dimensionality(name):
            noun = _DIM_TEXT.get(name, (None, name.replace("_", " ")))[1]
            return f"{_article(noun)} {noun}"
    return f"units '{q.units}'"


def _parse_quantity(s: str, dim: str):
    """(SI value, None) or (None, why) for a string with units."""
    txt = s.strip()
    if not txt:
        return None, " (an empty string)"
    if len(txt) > _MAX_QUANTITY_CHARS:
        return None, f" (longer than {_MAX_QUANTITY_CHARS} characters)"
    if _NUMERIC_POWER.search(txt):
        return None, " (powers of numbers are not evaluated: write e.g. 1e10)"
    try:
        q = Q_(txt)
    except QUANTITY_PARSE_ERRORS:
        return None, " (not a number with units)"
    try:       # (a number without units is a dimensionless Quantity, like to_si sees it)
        if q.dimensionality != _dimensionality(dim):
            return None, f" ({_dimension_name(q)})"
        si = DIMENSIONS[dim][1]
        mag = q.to(si).magnitude if si else q.to("").magnitude
        if np.ndim(mag):
            return None, " (not a single value)"
        return float(mag), None
    except QUANTITY_PARSE_ERRORS:
        return None, " (not a number with units)"


_NOT_FINITE = " (not a finite number)"


def _as_number(v):
    """A TOML number as a float (None for anything else; booleans are not numbers)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return math.inf


# ---------------------------------------------------------------------------------------
# kinds of values
class Ctx:
    """What a check needs besides the value: the folder relative paths start from."""

    def __init__(self, base=None):
        self.base = None if base is None else Path(base)


class Kind:
    """A kind of value.  ``check`` raises DesignFileError or returns the value in SI units
    (for the table rules); ``describe`` is the noun phrase of messages."""

    def check(self, v, path: str, ctx: Ctx):
        raise NotImplementedError

    def describe(self) -> str:
        raise NotImplementedError

    def fail(self, path, v, note=""):
        _bad(path, self.describe(), v, note)

    def in_range(self, x, path, v):
        """``x`` (the SI value read from ``v``) if finite and in ``self.rng``; else fail."""
        if not math.isfinite(x):
            self.fail(path, v, _NOT_FINITE)
        if x not in self.rng:
            self.fail(path, v)
        return x

    def si_value(self, v, path, dim=None):
        """``v`` as an SI float -- a plain number, or (with ``dim``) a string with units of
        ``dim`` -- finite and in ``self.rng``."""
        if isinstance(v, str) and dim is not None:
            x, why = _parse_quantity(v, dim)
            if x is None:
                self.fail(path, v, why)
        else:
            x = _as_number(v)
            if x is None:
                self.fail(path, v, " (a boolean)" if isinstance(v, bool) else "")
        return self.in_range(x, path, v)


@dataclass(frozen=True)
class Number(Kind):
    """A plain number (int or float, never a boolean), finite, in ``rng``."""

    rng: Range = ANY
    noun: str = "number"

    def describe(self):
        return self.rng.describe(self.noun)

    def check(self, v, path, ctx):
        return self.si_value(v, path)


@dataclass(frozen=True)
class Integer(Kind):
    """A TOML integer (not a float, not a boolean) in ``rng``."""

    rng: Range = ANY
    noun: str = "integer"

    def describe(self):
        return self.rng.describe(self.noun, integer=True)

    def check(self, v, path, ctx):
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(path, v, " (a boolean)" if isinstance(v, bool) else
                      " (not an integer)" if isinstance(v, float) else "")
        if v not in self.rng:
            self.fail(path, v)
        return v


@dataclass(frozen=True)
class Quantity(Kind):
    """A quantity of unit dimension ``dim``: a string with units or a plain number in SI."""

    dim: str
    rng: Range = ANY
    example: str | None = None

    def __post_init__(self):
        if self.dim not in DIMENSIONS:
            raise KeyError(self.dim)

    def describe(self):
        ex, noun = _DIM_TEXT.get(self.dim, ("1 " + DIMENSIONS[self.dim][1], self.dim.replace("_", " ")))
        si = DIMENSIONS[self.dim][1]
        return (f'{self.rng.describe(noun)} (e.g. "{self.example or ex}"'
                + (f" or a number in {si})" if si else ")"))

    def check(self, v, path, ctx):
        return self.si_value(v, path, self.dim)


@dataclass(frozen=True)
class Gap(Kind):
    """A surface gap: a length, or a multiple of the particle radius (``"0.5 R"``)."""

    rng: Range = NONNEG

    def describe(self):
        return (f'{self.rng.describe("surface gap")}: a length (e.g. "36 um" or a number in m) '
                'or a multiple of the particle radius (e.g. "0.5 R")')

    def check(self, v, path, ctx):
        if isinstance(v, str) and v.strip().endswith("R") and not v.strip().endswith("mR"):
            txt = v.strip()[:-1].strip() or "1"
            try:
                x = float(txt)
            except ValueError:
                self.fail(path, v)
            return ("R", self.in_range(x, path, v))
        return ("m", self.si_value(v, path, "length"))


@dataclass(frozen=True)
class Enum(Kind):
    """One of some strings; ``choices`` may be a callable (a registry that can grow)."""

    choices: tuple | Callable[[], Any]
    noun: str = ""

    def names(self) -> list:
        c = self.choices() if callable(self.choices) else self.choices
        return list(c)

    def describe(self):
        names = ", ".join(f'"{c}"' for c in self.names())
        return f"{self.noun + ' ' if self.noun else ''}one of {names}"

    def check(self, v, path, ctx):
        if not isinstance(v, str) or v not in self.names():
            self.fail(path, v)
        return v


@dataclass(frozen=True)
class Bool(Kind):
    def describe(self):
        return "true or false"

    def check(self, v, path, ctx):
        if not isinstance(v, bool):
            self.fail(path, v)
        return v


@dataclass(frozen=True)
class Text(Kind):
    """A string; ``folder_name``: usable as one folder name (the output folder)."""

    folder_name: bool = False

    def describe(self):
        return ("a name usable as a folder name (no / or \\, not . or ..)" if self.folder_name
                else "a string")

    def check(self, v, path, ctx):
        if not isinstance(v, str):
            self.fail(path, v)
        if self.folder_name and (any(c in v for c in "/\\\0") or v.strip() in (".", "..")):
            self.fail(path, v)
        return v


@dataclass(frozen=True)
class Vector(Kind):
    """A list of ``n`` components of kind ``comp``; ``nonzero``: not all zero."""

    comp: Kind = Number()
    n: int = 3
    nonzero: bool = False
    noun: str = ""

    def describe(self):
        what = self.noun or (f"{self.n}-vector of numbers" if isinstance(self.comp, Number)
                             else f"{self.n}-vector")
        return (f"a non-zero {what}" if self.nonzero else _article(what) + " " + what) + \
            (" (e.g. [1, 0, 0])" if self.n == 3 and isinstance(self.comp, Number) else "")

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) != self.n:
            self.fail(path, v, f" ({len(v)} components)" if isinstance(v, list) else "")
        out = [self.comp.check(x, _join(path, i), ctx) for i, x in enumerate(v)]
        if self.nonzero and not any(out):
            self.fail(path, v, " (a zero vector has no direction)")
        return out


@dataclass(frozen=True)
class Matrix(Kind):
    """An ``n`` x ``n`` nested list of components of kind ``comp``."""

    comp: Kind
    n: int = 3
    noun: str = "3x3 matrix"

    def describe(self):
        return f"a {self.noun} (a list of {self.n} rows of {self.n} entries)"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) != self.n:
            self.fail(path, v)
        rows = []
        for i, row in enumerate(v):
            if not isinstance(row, list) or len(row) != self.n:
                _bad(_join(path, i), f"a row of {self.n} entries of the {self.noun}", row)
            rows.append([self.comp.check(x, _join(_join(path, i), j), ctx) for j, x in enumerate(row)])
        return rows


@dataclass(frozen=True)
class ListOf(Kind):
    """A list of at least ``min_len`` items of kind ``item``."""

    item: Kind
    min_len: int = 1
    noun: str = ""

    def describe(self):
        return self.noun or f"a list of at least {self.min_len} values, each {self.item.describe()}"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) < self.min_len:
            self.fail(path, v, " (an empty list)" if v == [] else "")
        return [self.item.check(x, _join(path, i), ctx) for i, x in enumerate(v)]


@dataclass(frozen=True)
class OneOrList(Kind):
    """One value of kind ``item`` or a non-empty list of them (one per particle)."""

    item: Kind

    def describe(self):
        return f"{self.item.describe()}, or a list of them (one per particle)"

    def check(self, v, path, ctx):
        if isinstance(v, list):
            if not v:
                self.fail(path, v, " (an empty list)")
            return [self.item.check(x, _join(path, i), ctx) for i, x in enumerate(v)]
        if isinstance(v, dict):
            self.fail(path, v)
        return self.item.check(v, path, ctx)


MAX_SWEEP_POINTS = 10_000


@dataclass(frozen=True)
class Sweep(Kind):
    """``"start:stop unit:count"`` or one value with units, as a string (what
    :func:`magflex.units.parse_sweep` reads; it takes no plain numbers)."""

    dim: str = "magnetic_flux_density"

    def describe(self):
        ex, noun = _DIM_TEXT[self.dim]
        return (f'a sweep "start:stop unit:count" with 2 to {MAX_SWEEP_POINTS} increasing points '
                f'(e.g. "0:250 mT:26") or one {noun} (e.g. "{ex}"), as a string')

    def check(self, v, path, ctx):
        if not isinstance(v, str):
            self.fail(path, v)
        parts = [p.strip() for p in v.split(":")]
        if len(parts) == 1:
            x, why = _parse_quantity(parts[0], self.dim)
            if x is None or not math.isfinite(x):
                self.fail(path, v, why or _NOT_FINITE)
            return [x]
        if len(parts) != 3:
            self.fail(path, v)
        start, stop_unit, count = parts
        if not re.fullmatch(r"\d+", count) or not 2 <= int(count) <= MAX_SWEEP_POINTS:
            self.fail(path, v, f" (point count {count!r})")
        toks = stop_unit.split(None, 1)
        unit = toks[1] if len(toks) == 2 else ""
        lo, why = _parse_quantity(f"{start} {unit}".strip(), self.dim)
        hi, why2 = _parse_quantity(stop_unit, self.dim) if lo is not None else (None, None)
        if lo is None or hi is None:
            self.fail(path, v, why or why2)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            self.fail(path, v, _NOT_FINITE)
        if hi < lo:
            self.fail(path, v, " (start > stop)")
        return list(np.linspace(lo, hi, int(count)))


@dataclass(frozen=True)
class FilePath(Kind):
    """A path to an existing file, relative to the design file's folder."""

    noun: str = "file"

    def describe(self):
        return f"the path of an existing {self.noun}, relative to the design file's folder"

    def check(self, v, path, ctx):
        if not isinstance(v, str) or not v.strip() or "\0" in v:
            self.fail(path, v)
        if ctx.base is not None and not (ctx.base / v).is_file():
            self.fail(path, v, f" (no such file: {ctx.base / v})")
        return v


@dataclass(frozen=True)
class UnitName(Kind):
    """The name of a unit of dimension ``dim`` (``"um"``), as a string."""

    dim: str = "length"

    def describe(self):
        return f'the name of a {_DIM_TEXT[self.dim][1]} unit (e.g. "um", "mm", "m")'

    def check(self, v, path, ctx):
        if not isinstance(v, str):
            self.fail(path, v)
        x, why = _parse_quantity(f"1 {v}", self.dim)
        if x is None:
            self.fail(path, v, why)
        if not (math.isfinite(x) and x > 0):
            self.fail(path, v)
        return x


# ---------------------------------------------------------------------------------------
# tables and material forms
@dataclass(frozen=True)
class Key:
    """One key of a table: its kind, whether it is required, its default (for the
    reference; the loader applies defaults), a line of documentation and, for solver
    options, the methods that accept it."""

    kind: Kind
    required: bool = False
    default: Any = None
    doc: str = ""
    methods: tuple | None = None
    missing: str = "missing"


@dataclass(frozen=True)
class Table(Kind):
    """A TOML table of known keys.  ``rules(si, raw, path, ctx)`` check keys together
    (``si``: the checked values, SI; ``raw``: the table as written)."""

    keys: dict
    rules: tuple = ()
    noun: str = "a table"

    def describe(self):
        return f"{self.noun} (keys {', '.join(self.keys)})"

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            self.fail(path, v)
        for k in v:
            if k not in self.keys:
                raise DesignFileError(_join(path, k), f"unknown key; expected one of {sorted(self.keys)}")
        si = {k: self.keys[k].kind.check(x, _join(path, k), ctx) for k, x in v.items()}
        for k, key in self.keys.items():
            if key.required and k not in v:
                raise DesignFileError(_join(path, k), key.missing)
        for rule in self.rules:
            rule(si, v, path, ctx)
        return si


@dataclass(frozen=True)
class Form:
    """One table form of a material: its keys (``required`` ones identify it) and rules."""

    label: str
    keys: dict
    rules: tuple = ()


@dataclass(frozen=True)
class Material(Kind):
    """A preset name from ``presets`` (a callable: the registry may grow) or a table of
    one of ``forms``, each with the optional ``common`` keys."""

    presets: Callable[[], Any]
    forms: tuple
    common: dict = field(default_factory=dict)

    def describe(self):
        names = ", ".join(f'"{p}"' for p in self.presets())
        opt = ", ".join(self.common)
        return (f"a preset name ({names}) or a table of one of the forms "
                + ", ".join(f.label for f in self.forms)
                + (f" (each with an optional {opt})" if opt else ""))

    def check(self, v, path, ctx):
        if isinstance(v, str):
            if v not in self.presets():
                self.fail(path, v, " (an unknown preset)")
            return v
        if not isinstance(v, dict):
            self.fail(path, v)
        keys = set(v)
        # a form is named by its required keys; it matches when the table has one of
        # them and nothing it does not know
        cands = [f for f in self.forms
                 if keys & {k for k, key in f.keys.items() if key.required}
                 and keys <= set(f.keys) | set(self.common)]
        if len(cands) != 1:
            _bad(path, self.describe(), v, f" (a table with keys {sorted(v)})")
        form = cands[0]
        allk = {**form.keys, **self.common}
        si = {k: allk[k].kind.check(x, _join(path, k), ctx) for k, x in v.items()}
        for k, key in form.keys.items():
            if key.required and k not in v:
                raise DesignFileError(_join(path, k), f"missing (the material form {form.label} needs it)")
        for rule in form.rules:
            rule(si, v, path, ctx)
        return si


