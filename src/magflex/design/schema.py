"""The design-file schema: every key a TOML design file may hold, in one table.

:data:`SCHEMA` is a tree of :class:`Table` s (the file, ``[particles]``, its ``layout``,
``[field]``, ``[solver]``, ``[matrix]``, ``[deform]``) whose :class:`Key` s give, per key
path, the *kind* of value (a quantity of a unit dimension from
:data:`magflex.units.DIMENSIONS`, a plain number or integer in a range, one of some
strings, a 3-vector, a 3x3 matrix, a list of points, a surface gap, a field sweep, a file
path, a material), its range, and whether it is required.  Quantities are strings with
units (``"0.6 mm"``) or plain numbers in SI units; booleans are never numbers.

* :func:`check_raw` walks a parsed TOML dict and raises
  :class:`~magflex.errors.DesignFileError` for the first bad entry, naming its key path
  (``matrix.width``, ``particles.positions[2][0]``), what was expected and what was
  received.  Unknown keys are errors.  Rules that tie keys of one table together
  (exactly one of ``positions``/``layout``/``csv``; ``B`` or ``H``; solver options
  of the chosen method; a strip needs ``length``, ``width`` and ``thickness``; ...)
  belong to their table.
* :func:`check_design` adds the cross-field checks that need the built
  :class:`~magflex.design.designfile.Design`: particles inside the strip with the
  clearance and gaps the FEM mesh needs, and a guard on the size of the 3D mesh the
  default rod model calibrates with (:func:`estimate_3d_unknowns`).
* :func:`reference` lists every key path, its kind and its default.

The loader (:func:`magflex.design.designfile.design_from_dict`) calls both, so
loading a design always validates it; it then builds the objects, and the objects'
constructors see only values of the right type, dimension and range.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import DesignFileError
from ..units import DIMENSIONS, Q_, ureg

__all__ = ["SCHEMA", "Key", "Table", "check_raw", "check_design", "estimate_3d_unknowns",
           "reference", "keys_of", "MAX_3D_UNKNOWNS"]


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
    except Exception:  # pint raises many types
        return None, " (not a number with units)"
    try:       # (a number without units is a dimensionless Quantity, like to_si sees it)
        if q.dimensionality != _dimensionality(dim):
            return None, f" ({_dimension_name(q)})"
        si = DIMENSIONS[dim][1]
        mag = q.to(si).magnitude if si else q.to("").magnitude
        if np.ndim(mag):
            return None, " (not a single value)"
        return float(mag), None
    except Exception:  # e.g. an integer too large for a float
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


@dataclass(frozen=True)
class Number(Kind):
    """A plain number (int or float, never a boolean), finite, in ``rng``."""

    rng: Range = ANY
    noun: str = "number"

    def describe(self):
        return self.rng.describe(self.noun)

    def check(self, v, path, ctx):
        x = _as_number(v)
        if x is None:
            self.fail(path, v, " (a boolean)" if isinstance(v, bool) else "")
        if not math.isfinite(x):
            self.fail(path, v, _NOT_FINITE)
        if x not in self.rng:
            self.fail(path, v)
        return x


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
        if isinstance(v, str):
            x, why = _parse_quantity(v, self.dim)
            if x is None:
                self.fail(path, v, why)
        else:
            x = _as_number(v)
            if x is None:
                self.fail(path, v, " (a boolean)" if isinstance(v, bool) else "")
        if not math.isfinite(x):
            self.fail(path, v, _NOT_FINITE)
        if x not in self.rng:
            self.fail(path, v)
        return x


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
            if not math.isfinite(x):
                self.fail(path, v, _NOT_FINITE)
            if x not in self.rng:
                self.fail(path, v)
            return ("R", x)
        if isinstance(v, str):
            x, why = _parse_quantity(v, "length")
            if x is None:
                self.fail(path, v, why)
        else:
            x = _as_number(v)
            if x is None:
                self.fail(path, v, " (a boolean)" if isinstance(v, bool) else "")
        if not math.isfinite(x):
            self.fail(path, v, _NOT_FINITE)
        if x not in self.rng:
            self.fail(path, v)
        return ("m", x)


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


# ---------------------------------------------------------------------------------------
# table rules
def _exactly_one_source(si, raw, path, ctx):
    sources = [k for k in ("positions", "layout", "csv") if k in raw]
    if len(sources) != 1:
        raise DesignFileError(path, "give exactly one of positions, layout or csv; "
                              f"found {sources or 'none'}")
    r = raw.get("radius")
    if isinstance(r, list):
        if "layout" in raw:
            _bad(_join(path, "radius"), 'one length with a layout (a row has equal spheres, '
                 'e.g. "180 um")', r)
        if "positions" in raw and len(r) != len(raw["positions"]):
            _bad(_join(path, "radius"), f"one length or {len(raw['positions'])} lengths (one per "
                 "entry of particles.positions)", r, f" ({len(r)} values)")


def _field_rules(si, raw, path, ctx):
    if "gradient" in raw:
        if "H" in raw:
            raise DesignFileError(_join(path, "H"), "with a gradient give B, not H")
        G = np.array(si["gradient"], dtype=float)
        scale = max(float(np.abs(G).max()), 1e-300)
        if np.abs(G - G.T).max() > 1e-9 * scale:
            _bad(_join(path, "gradient"), "symmetric (a current-free field has curl B = 0)", raw["gradient"])
        if abs(np.trace(G)) > 1e-9 * scale:
            _bad(_join(path, "gradient"), "traceless (div B = 0)", raw["gradient"],
                 f" (trace {_g(np.trace(G))} T/m)")
        return
    if "origin" in raw:
        raise DesignFileError(_join(path, "origin"), "only meaningful with a gradient")
    if "B" in raw and "H" in raw:
        raise DesignFileError(_join(path, "H"), "give B or H, not both")
    if "B" not in raw and "H" not in raw:
        raise DesignFileError(_join(path, "B"), 'missing: give the applied field as B (e.g. "100 mT") '
                              'or H (e.g. "80 kA/m")')


def _solver_rules(si, raw, path, ctx):
    method = raw.get("method", "multipole")
    for k in raw:
        meths = SOLVER.keys[k].methods
        if meths and method not in meths:
            raise DesignFileError(_join(path, k), f"is an option of method {' or '.join(map(repr, meths))}, "
                                  f"and this file's solver.method is {method!r}")


def _matrix_rules(si, raw, path, ctx):
    shape = raw.get("shape", "strip")
    model = raw.get("model", "rod")
    if shape == "strip":
        for k in ("length", "width", "thickness"):
            if k not in raw:
                raise DesignFileError(_join(path, k), "missing (a strip needs length, width and thickness)")
    else:
        for k in ("outline", "thickness"):
            if k not in raw:
                raise DesignFileError(_join(path, k), "missing (shape = \"outline\" needs outline "
                                      "and thickness)")
    if model == "rod" and shape != "strip":
        raise DesignFileError(_join(path, "model"), 'model "rod" needs shape = "strip"; found shape '
                              f"= {shape!r} (use model \"fem\" or \"fem3d\" for an outline)")
    if model == "fem3d" and raw.get("order", 2) < 2:
        _bad(_join(path, "order"), 'at least 2 with model "fem3d" (the mixed Taylor-Hood '
             "formulation)", raw["order"])


def _mooney_rivlin_rule(si, raw, path, ctx):
    if not si["C10"] + si["C01"] > 0:
        _bad(path, "a Mooney-Rivlin law with C10 + C01 > 0 (initial shear modulus G = 2 (C10 + C01))",
             raw, f" (C10 + C01 = {_g(si['C10'] + si['C01'])} Pa)")


def _terms(n):
    return f"{n} term{'s' if n != 1 else ''}"


def _ogden_rule(si, raw, path, ctx):
    if len(si["mu"]) != len(si["alpha"]):
        _bad(_join(path, "alpha"), f"a list as long as {_join(path, 'mu')} ({_terms(len(si['mu']))})",
             raw["alpha"], f" ({_terms(len(si['alpha']))})")


# ---------------------------------------------------------------------------------------
# presets (registries that other modules may extend)
def _magnetic_presets():
    from .materials import MAGNETIC_PRESETS
    return sorted(MAGNETIC_PRESETS)


def _matrix_presets():
    from .materials import MATRIX_PRESETS
    return sorted(MATRIX_PRESETS)


METHODS = ("multipole", "dipole", "fem")      # magflex.magnetics.METHODS
MAX_DEGREE = 400                              # magflex.magnetics.harmonics.MAX_DEGREE
MATRIX_BCS = ("free", "clamped", "clamped-both", "sliding")
MATRIX_MODELS = ("rod", "fem", "fem3d")
MAX_ROW_COUNT = 1_000_000
MAX_ROD_ELEMENTS = 10_000     # the rod keeps a dense (n x n) curvature matrix

NU = Key(Number(Range(0, 0.5, hi_open=True)), default=0.49, doc="Poisson's ratio")
POS_LENGTH = Quantity("length", POSITIVE)

MAGNETIC_MATERIAL = Material(
    presets=_magnetic_presets,
    forms=(
        Form("{ mu_r }", {"mu_r": Key(Number(Range(1)), required=True,
                                      doc="relative permeability (linear)")}),
        Form("{ chi0, Ms }", {"chi0": Key(Number(POSITIVE), required=True, doc="initial susceptibility"),
                              "Ms": Key(Quantity("magnetization", POSITIVE), required=True,
                                        doc="saturation magnetization (Froehlich-Kennelly)")}),
        Form("{ bh_table }", {"bh_table": Key(FilePath("CSV file with columns H (A/m) and B (T)"),
                                              required=True, doc="measured B-H curve")}),
        Form("{ preset }", {"preset": Key(Enum(_magnetic_presets, "a preset name:"), required=True,
                                          doc="a preset by name")}),
    ),
    common={"density": Key(Quantity("density", POSITIVE), default="7870 kg/m^3", doc="density")},
)

MATRIX_MATERIAL = Material(
    presets=_matrix_presets,
    forms=(
        Form("{ C10, C01, nu, density }",
             {"C10": Key(Quantity("pressure"), required=True, doc="Mooney-Rivlin C10"),
              "C01": Key(Quantity("pressure"), required=True, doc="Mooney-Rivlin C01"),
              "nu": NU},
             rules=(_mooney_rivlin_rule,)),
        Form("{ mu, alpha, nu, density }",
             {"mu": Key(ListOf(Quantity("pressure", example="2.0 kPa"), 1), required=True,
                        doc="Ogden moduli, one per term"),
              "alpha": Key(ListOf(Number(NONZERO), 1), required=True,
                           doc="Ogden exponents, one per term (non-zero)"),
              "nu": NU},
             rules=(_ogden_rule,)),
    ),
    common={"density": Key(Quantity("density", POSITIVE), default="1030 kg/m^3", doc="density")},
)

LAYOUT = Table({
    "kind": Key(Enum(("row",)), default="row", doc="arrangement (a row on a line)"),
    "count": Key(Integer(Range(1, MAX_ROW_COUNT)), required=True, doc="number of spheres"),
    "gap": Key(Gap(POSITIVE), required=True, doc="surface gap between neighbours"),
    "direction": Key(Vector(nonzero=True), default=[1, 0, 0], doc="direction of the row"),
    "center": Key(Vector(), default=[0, 0, 0], doc="centre of the row, in particles.unit"),
})

PARTICLES = Table({
    "radius": Key(OneOrList(Quantity("length", POSITIVE, "180 um")), default="180 um",
                  doc="sphere radius (a list: one per particle, with positions or csv)"),
    "material": Key(MAGNETIC_MATERIAL, default="iron", doc="magnetic material"),
    "unit": Key(UnitName(), default="m", doc="unit of positions, layout.center and csv columns"),
    "positions": Key(ListOf(Vector(noun="point [x, y, z] of numbers (in particles.unit)"), 1,
                            "a non-empty list of points [x, y, z] (numbers in particles.unit)"),
                     doc="sphere centres"),
    "layout": Key(LAYOUT, doc="a generated arrangement"),
    "csv": Key(FilePath("CSV file with columns x, y, z [, radius]"), doc="sphere centres from a file"),
}, rules=(_exactly_one_source,))

FIELD = Table({
    "B": Key(Quantity("magnetic_flux_density"), doc="applied flux density (a negative value "
             "reverses the direction)"),
    "H": Key(Quantity("magnetic_field_strength"), doc="applied field strength (instead of B)"),
    "direction": Key(Vector(nonzero=True), default=[1, 0, 0], doc="field direction"),
    "gradient": Key(Matrix(Quantity("field_gradient"), noun="3x3 field gradient dB_i/dx_j"),
                    doc="constant gradient, symmetric and traceless (T/m)"),
    "origin": Key(Vector(), default=[0, 0, 0], doc="where B is B*direction (m; with a gradient)"),
}, rules=(_field_rules,))

SOLVER = Table({
    "method": Key(Enum(METHODS), default="multipole", doc="magnetic solver"),
    "rtol": Key(Number(OPEN_UNIT), methods=("multipole", "dipole", "fem"),
                doc="relative tolerance of the magnetic solver (multipole: force change between "
                    "degrees, default 1e-6; dipole: linear residual, default 1e-10; fem: Newton "
                    "residual, default 1e-8)"),
    "degree": Key(Integer(Range(1, MAX_DEGREE)), methods=("multipole",), doc="fixed multipole degree"),
    "max_degree": Key(Integer(Range(2, MAX_DEGREE)), default=200, methods=("multipole",),
                      doc="largest multipole degree"),
    "order": Key(Integer(Range(1, 8)), default=3, methods=("fem",), doc="FEM polynomial order"),
    "maxh": Key(POS_LENGTH, methods=("fem",), doc="FEM mesh size on the sphere surfaces"),
}, rules=(_solver_rules,))

MATRIX = Table({
    "material": Key(MATRIX_MATERIAL, default="silicone", doc="hyperelastic matrix material"),
    "shape": Key(Enum(("strip", "outline")), default="strip", doc="strip (a centred box) or an outline"),
    "length": Key(POS_LENGTH, doc="strip length (x)"),
    "width": Key(POS_LENGTH, doc="strip width, in plane (y)"),
    "thickness": Key(POS_LENGTH, doc="thickness, out of plane (z)"),
    "bc": Key(Enum(MATRIX_BCS), default="clamped", doc="boundary condition"),
    "model": Key(Enum(MATRIX_MODELS), default="rod", doc="mechanics model"),
    "n_elements": Key(Integer(Range(4, MAX_ROD_ELEMENTS)), default=80, doc="rod elements"),
    "maxh": Key(POS_LENGTH, doc="FEM bulk mesh size (models fem, fem3d)"),
    "order": Key(Integer(Range(1, 6)), default=2, doc="FEM polynomial order (models fem, fem3d)"),
    "outline": Key(ListOf(Vector(n=2, noun="point [x, y] of numbers (in matrix.unit)"), 3,
                          "a list of at least 3 points [x, y] (numbers in matrix.unit)"),
                   doc="polygon of shape = \"outline\""),
    "unit": Key(UnitName(), default="m", doc="unit of outline"),
}, rules=(_matrix_rules,))

DEFORM = Table({
    "field": Key(Sweep(), default="0:250 mT:26", doc="field sweep of `magflex deform`"),
    "gap_floor": Key(Gap(NONNEG), default="0.05 R", doc="contact distance between particle surfaces"),
    "method": Key(Enum(METHODS), doc="magnetic solver of the sweep (default: solver.method)"),
    "rtol": Key(Number(OPEN_UNIT), doc="relative tolerance of the sweep's magnetic solves"),
})

#: the whole file
SCHEMA = Table({
    "name": Key(Text(folder_name=True), doc="design name (the output folder; default: the file name)"),
    "description": Key(Text(), doc="free text"),
    "particles": Key(PARTICLES, required=True, missing="missing table [particles]",
                     doc="the magnetic spheres"),
    "field": Key(FIELD, required=True, missing="missing table [field]", doc="the applied field"),
    "solver": Key(SOLVER, doc="magnetic solver options"),
    "matrix": Key(MATRIX, doc="the silicone matrix (for `magflex deform`)"),
    "deform": Key(DEFORM, doc="defaults of `magflex deform`"),
}, noun="a TOML table")


def _table_at(path: str) -> Table:
    t = SCHEMA
    for part in filter(None, path.split(".")):
        t = t.keys[part].kind
    return t


def keys_of(path: str = "") -> set:
    """The keys a table may hold (``""``: the top level, ``"particles.layout"``, ...)."""
    return set(_table_at(path).keys)


# ---------------------------------------------------------------------------------------
# entry points
def check_raw(raw: dict, base=None) -> None:
    """Check a parsed design file (a TOML dict) against :data:`SCHEMA`.

    Raises :class:`~magflex.errors.DesignFileError` naming the key path of the first bad
    entry.  ``base``: the folder relative file paths start from (then ``csv`` and
    ``bh_table`` files must exist); None skips that check.
    """
    if not isinstance(raw, dict):
        raise DesignFileError("<file>", f"must be a TOML table of sections; instead received {show(raw)}")
    SCHEMA.check(raw, "", Ctx(base))


# the 3D calibration mesh ----------------------------------------------------------------
#: designs whose 3D mesh (the rod's calibration, or model fem3d) is estimated above this
#: many unknowns are refused: measured on one core, the rod's calibration takes 8 s at
#: 2.0e4 unknowns, 43 s at 1.2e5 and more than 2 min at 2.6e5
MAX_3D_UNKNOWNS = 200_000
# fitted to 17 Netgen meshes of strips with spheres (FEMMechanics, dim=3, P2-P1 Taylor-Hood,
# 7e3..2.6e5 unknowns): within -26%..+35% (most within 12%; over-estimates fine meshes)
_C_BULK = 24.0        # unknowns per maxh^3 of matrix volume (~4.5 tets per maxh^3 x ~5.5 per tet)
_C_PARTICLE = 800.0   # unknowns per particle per (R/h_particle)^2, at maxh = h_particle * e^0
_C_GRADING = 0.46     # growth of the particle term with ln(maxh / h_particle) (graded layers)


def estimate_3d_unknowns(length, width, thickness, radii, maxh=None, h_particle=None, order=2,
                         volume=None) -> dict:
    """Rough number of unknowns of the 3D FEM mesh of a strip (SI lengths) with spheres
    of ``radii``, with the sizes of :class:`~magflex.mechanics.fem.FEMMechanics`
    (defaults: ``maxh`` = min(cross-section / 2, 4 R), ``h_particle`` = R/2).

    Returns a dict: ``unknowns``, its ``bulk`` and ``particles`` parts, ``maxh``,
    ``h_particle``.  ``volume`` overrides length x width x thickness (an outline).
    """
    R = np.asarray(radii, dtype=float).ravel()
    cross = min(width, thickness)
    Rmin = float(R.min()) if R.size else cross
    h = float(maxh) if maxh is not None else (min(0.5 * cross, 4.0 * Rmin) if R.size else 0.5 * cross)
    hp = min(float(h_particle) if h_particle is not None else 0.5 * Rmin, h)
    p = (order / 2.0) ** 3                     # P_k - P_(k-1) unknowns per element ~ k^3
    vol = length * width * thickness if volume is None else volume
    bulk = _C_BULK * vol / h ** 3 * p
    part = float(np.sum(_C_PARTICLE * (R / hp) ** 2 * (1.0 + _C_GRADING * math.log(h / hp)))) * p
    return {"unknowns": bulk + part, "bulk": bulk, "particles": part, "maxh": h, "h_particle": hp}


def _source(raw: dict) -> str:
    p = raw.get("particles", {})
    for k in ("layout", "positions", "csv"):
        if k in p:
            return f"particles.{k}"
    return "particles"


def _mm(x) -> str:
    return f"{x * 1e3:.4g} mm"


def check_design(design) -> None:
    """Cross-field checks of a built design (SI values): particles inside the strip, with
    the clearance and gaps the FEM mesh of the matrix needs, and the size of the 3D mesh
    the matrix model builds (see :func:`estimate_3d_unknowns`)."""
    m = design.matrix
    if not m:
        return
    X = np.asarray(design.particles.positions, dtype=float)
    R = np.asarray(design.particles.radii, dtype=float)
    src = _source(design.raw)
    if m.get("shape", "strip") == "strip":
        _check_inside_strip(X, R, m, src, design.raw)
    _check_fem_gaps(X, R, src, design.raw)
    _check_mesh_size(X, R, m, src)


# a sphere closer than this (x R) to the matrix surface or to another sphere cannot be
# meshed (magflex.mechanics.fem MIN_CLEARANCE, MIN_GAP); every model needs the mesh (the
# rod calibrates with it)
FEM_MIN_CLEARANCE = 0.05
FEM_MIN_GAP = 0.05


def _particle_path(src, i):
    return f"{src}[{i}]" if src == "particles.positions" else src


def _check_inside_strip(X, R, m, src, raw):
    half = {"length": m["length"] / 2, "width": m["width"] / 2, "thickness": m["thickness"] / 2}
    unit = raw.get("particles", {}).get("unit", "m")
    unit_note = (f' ({src} in particles.unit = "{unit}")' if src != "particles.layout" else
                 f' (the row is centred on particles.layout.center, in particles.unit = "{unit}")')
    for i, (c, r) in enumerate(zip(X, R)):
        for axis, key in enumerate(("length", "width", "thickness")):
            reach = abs(c[axis]) + r
            if reach > half[key] * (1 + 1e-12):
                raise DesignFileError(
                    _particle_path(src, i),
                    f"particle {i} at ({_mm(c[0])}, {_mm(c[1])}, {_mm(c[2])}) with radius "
                    f"particles.radius = {_mm(r)} is not inside the strip{unit_note}: "
                    f"|{'xyz'[axis]}| + R = {_mm(reach)} > matrix.{key}/2 = {_mm(half[key])} "
                    "(the strip is centred on the origin: x along matrix.length, y across "
                    "matrix.width, z through matrix.thickness)")
            clear = half[key] - reach
            if clear < FEM_MIN_CLEARANCE * r * (1 - 1e-9):
                raise DesignFileError(
                    _particle_path(src, i),
                    f"particle {i} (radius particles.radius = {_mm(r)}) is {_mm(clear)} "
                    f"({clear / r:.3g} R) from the surface of the strip across matrix.{key}; "
                    f"the FEM mesh of the matrix (which the rod model calibrates with) needs at "
                    f"least {FEM_MIN_CLEARANCE} R")


def _check_fem_gaps(X, R, src, raw):
    if len(R) < 2:
        return
    from scipy.spatial import cKDTree

    pairs = cKDTree(X).query_pairs(float(2 * R.max() * (1 + FEM_MIN_GAP)), output_type="ndarray")
    if pairs.size == 0:
        return
    i, j = pairs[:, 0], pairs[:, 1]
    g = np.linalg.norm(X[i] - X[j], axis=1) - R[i] - R[j]
    rel = g / np.minimum(R[i], R[j])
    k = int(np.argmin(rel))
    if rel[k] < FEM_MIN_GAP * (1 - 1e-9):
        path = "particles.layout.gap" if src == "particles.layout" else _particle_path(src, int(j[k]))
        raise DesignFileError(
            path, f"particles {int(i[k])} and {int(j[k])} have a surface gap of {_mm(g[k])} "
            f"({rel[k]:.3g} R); the FEM mesh of [matrix] (which the rod model calibrates with) "
            f"needs at least {FEM_MIN_GAP} R (remove [matrix] to compute forces only)")


def _check_mesh_size(X, R, m, src):
    model = m.get("model", "rod")
    if model not in ("rod", "fem3d"):
        return      # model "fem" meshes the plane (2D), small
    shape = m.get("shape", "strip")
    if shape == "strip":
        L, W, T = m["length"], m["width"], m["thickness"]
        vol = None
    else:
        P = np.asarray(m["outline"], dtype=float)
        area = 0.5 * abs(float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])))
        L, W, T = float(np.ptp(P[:, 0])), float(np.ptp(P[:, 1])), m["thickness"]
        vol = area * T
    user_maxh = m.get("maxh") if model == "fem3d" else None   # the rod's calibration uses the default
    order = m.get("order", 2) if model == "fem3d" else 2
    est = estimate_3d_unknowns(L, W, T, R, maxh=user_maxh, order=order, volume=vol)
    n = est["unknowns"]
    if n <= MAX_3D_UNKNOWNS:
        return
    h, hp = est["maxh"], est["h_particle"]
    across = {"length": L / h, "width": W / h, "thickness": T / h}
    if est["particles"] > est["bulk"]:
        key = src
        cause = f"{len(R)} particles, each meshed at {_mm(hp)} on its surface"
    else:
        dim = max(across, key=across.get)
        key = "matrix.outline" if (shape != "strip" and dim != "thickness") else f"matrix.{dim}"
        cause = (f"matrix.{dim} = {_mm({'length': L, 'width': W, 'thickness': T}[dim])} is "
                 f"{across[dim]:.0f} elements of {_mm(h)} across")
    what = ("the rod model calibrates with a linear 3D FEM of the whole strip" if model == "rod"
            else 'model "fem3d" meshes the whole matrix in 3D')
    fix = ('a smaller matrix, or matrix.model = "fem" (2D plane stress: no 3D mesh); the rod\'s '
           "calibration uses its default mesh sizes (not matrix.maxh)" if model == "rod"
           else f'a coarser matrix.maxh (now {_mm(h)}), a lower matrix.order, a smaller matrix, or '
                'matrix.model = "fem" (2D plane stress)')
    raise DesignFileError(
        key, f"{what}: elements of {_mm(h)} in the bulk and {_mm(hp)} at the particles give about "
        f"{n:,.0f} unknowns ({cause}), more than the {MAX_3D_UNKNOWNS:,} allowed (the mesh and its "
        f"factorisation would take minutes with no progress shown). Use {fix}")


# ---------------------------------------------------------------------------------------
def _walk(table: Table, path: str):
    for k, key in table.keys.items():
        p = _join(path, k)
        yield p, key
        if isinstance(key.kind, Table):
            yield from _walk(key.kind, p)
        elif isinstance(key.kind, Material):
            for f in key.kind.forms:
                for k2, key2 in {**f.keys, **key.kind.common}.items():
                    yield f"{p}.{k2}  {f.label}", key2


def reference() -> str:
    """Every key path with its kind, whether required, and its default (Markdown table)."""
    rows = ["| key | value | required | default | what |", "|---|---|---|---|---|"]
    for p, key in _walk(SCHEMA, ""):
        desc = "a table" if isinstance(key.kind, Table) else key.kind.describe()
        if key.methods:
            desc += f" (method {', '.join(key.methods)})"
        rows.append(f"| `{p}` | {desc.replace('|', '/')} | {'yes' if key.required else ''} | "
                    f"{'' if key.default is None else show(key.default)} | {key.doc} |")
    return "\n".join(rows)
