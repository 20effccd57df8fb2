"""TOML design files.  Units are strings; unknown keys are errors naming their path.

Minimal form::

    [particles]
    radius = "180 um"
    material = { mu_r = 1000 }          # or "iron", or { chi0 = 1000, Ms = "1.71 MA/m" }
    unit = "um"                          # unit of the positions below
    positions = [[0, 0, 0], [396, 0, 0]]
    # or: layout = { kind = "row", count = 4, gap = "0.5 R", direction = [1, 0, 0] }
    # or: csv = "centres.csv"            # columns x, y, z [, radius], in `unit`

    [field]
    B = "100 mT"
    direction = [1, 0, 0]
    # optional: gradient = [[...], [...], [...]]   # dB_i/dx_j in T/m (symmetric, traceless)

    [solver]                             # optional
    method = "multipole"                 # multipole | dipole | fem
    rtol = 1e-6

    [matrix]                             # optional here; used by the mechanics
    material = "silicone"                # or { C10 = "0.0308 MPa", C01 = "-0.0201 MPa", nu = 0.49 }
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DesignFileError, MagflexInputError
from ..fields import AppliedField, GradientField, UniformField
from .materials import MooneyRivlin, matrix_material
from .particles import Particles

TOP_KEYS = {"name", "particles", "field", "solver", "matrix"}
PARTICLE_KEYS = {"radius", "material", "unit", "positions", "layout", "csv"}
LAYOUT_KEYS = {"kind", "count", "gap", "direction", "center"}
FIELD_KEYS = {"B", "H", "direction", "gradient", "origin"}
SOLVER_KEYS = {"method", "rtol", "degree", "max_degree", "order", "maxh", "tol"}
MATRIX_KEYS = {"material"}


@dataclass
class Design:
    """Everything a design file describes, in SI units."""

    particles: Particles
    field: AppliedField
    solver: dict = field(default_factory=dict)
    matrix_material: MooneyRivlin | None = None
    name: str = ""
    path: Path | None = None
    raw: dict = field(default_factory=dict)


def _check_keys(d, allowed, where):
    if not isinstance(d, dict):
        raise DesignFileError(where, f"must be a table; found {type(d).__name__} {d!r}")
    for k in d:
        if k not in allowed:
            raise DesignFileError(f"{where}.{k}" if where else k,
                                  f"unknown key; expected one of {sorted(allowed)}")


def _wrap(where):
    """Re-raise input errors with the design-file key path."""
    class _Ctx:
        def __enter__(self):
            return self

        def __exit__(self, et, ev, tb):
            if et is not None and issubclass(et, MagflexInputError) and not isinstance(ev, DesignFileError):
                raise DesignFileError(where, str(ev)) from None
            return False
    return _Ctx()


def load_design(path) -> Design:
    """Read and validate a TOML design file."""
    path = Path(path)
    if not path.is_file():
        raise MagflexInputError(f"Input design file must be an existing file; instead received {str(path)!r}")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DesignFileError("<file>", f"{path} is not valid TOML: {exc}") from None
    return design_from_dict(raw, base=path.parent, path=path)


def design_from_dict(raw: dict, base: Path | None = None, path: Path | None = None) -> Design:
    base = Path(base or ".")
    _check_keys(raw, TOP_KEYS, "")
    if "particles" not in raw:
        raise DesignFileError("particles", "missing table [particles]")
    if "field" not in raw:
        raise DesignFileError("field", "missing table [field]")
    particles = _particles(raw["particles"], base)
    fld = _field(raw["field"])
    solver = raw.get("solver", {})
    _check_keys(solver, SOLVER_KEYS, "solver")
    mat = None
    if "matrix" in raw:
        _check_keys(raw["matrix"], MATRIX_KEYS, "matrix")
        if "material" in raw["matrix"]:
            with _wrap("matrix.material"):
                mat = matrix_material(raw["matrix"]["material"])
    return Design(particles, fld, dict(solver), mat, str(raw.get("name", path.stem if path else "")),
                  path, raw)


def _particles(d, base) -> Particles:
    _check_keys(d, PARTICLE_KEYS, "particles")
    sources = [k for k in ("positions", "layout", "csv") if k in d]
    if len(sources) != 1:
        raise DesignFileError("particles", "give exactly one of positions, layout or csv; "
                              f"found {sources or 'none'}")
    radius = d.get("radius", "180 um")
    material = d.get("material", "iron")
    with _wrap("particles.material"):
        from .materials import magnetic_material
        if isinstance(material, dict) and "bh_table" in material:
            material = dict(material, bh_table=str(base / material["bh_table"]))
        magnetic_material(material, "particles.material")
    if "layout" in d:
        lay = d["layout"]
        _check_keys(lay, LAYOUT_KEYS, "particles.layout")
        if lay.get("kind", "row") != "row":
            raise DesignFileError("particles.layout.kind", f"must be 'row'; found {lay.get('kind')!r}")
        for k in ("count", "gap"):
            if k not in lay:
                raise DesignFileError(f"particles.layout.{k}", "missing")
        with _wrap("particles.layout"):
            return Particles.row(lay["count"], lay["gap"], radius=radius,
                                 direction=lay.get("direction", (1, 0, 0)),
                                 center=lay.get("center", (0, 0, 0)), material=material)
    unit = d.get("unit", "m")
    if "csv" in d:
        with _wrap("particles.csv"):
            return Particles.from_csv(base / d["csv"], unit=unit, radius=radius, material=material)
    with _wrap("particles.positions"):
        return Particles(d["positions"], radius=radius, material=material, unit=unit)


def _field(d) -> AppliedField:
    _check_keys(d, FIELD_KEYS, "field")
    with _wrap("field"):
        if "gradient" in d:
            if "H" in d:
                raise DesignFileError("field.H", "with a gradient give B, not H")
            return GradientField(d.get("B", "0 T"), d.get("direction", (1, 0, 0)), d["gradient"],
                                 d.get("origin", (0, 0, 0)))
        if "origin" in d:
            raise DesignFileError("field.origin", "only meaningful with a gradient")
        return UniformField(B=d.get("B"), H=d.get("H"), direction=d.get("direction", (1, 0, 0))) \
            if ("B" in d or "H" in d) else UniformField(B=None, H=None)
