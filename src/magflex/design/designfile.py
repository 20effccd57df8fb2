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

    [matrix]                             # optional here; used by `magflex deform`
    material = "silicone"                # or { C10 = "0.0308 MPa", C01 = "-0.0201 MPa", nu = 0.49 }
    shape = "strip"                      # centred: x in [-length/2, length/2], y = 0 centreline, z = 0 mid-plane
    length = "3 mm"
    width = "0.6 mm"                     # in-plane, across the strip (y)
    thickness = "0.5 mm"                 # out of plane (z)
    bc = "clamped"                       # free | clamped | clamped-both | sliding
    model = "rod"                        # rod | fem (2D plane stress) | fem3d

    [deform]                             # optional: the default sweep of `magflex deform`
    field = "0:250 mT:26"
    gap_floor = "0.05 R"
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DesignFileError, MagflexInputError
from ..fields import AppliedField, GradientField, UniformField
from .materials import MooneyRivlin, matrix_material
from .particles import Particles

TOP_KEYS = {"name", "description", "particles", "field", "solver", "matrix", "deform"}
PARTICLE_KEYS = {"radius", "material", "unit", "positions", "layout", "csv"}
LAYOUT_KEYS = {"kind", "count", "gap", "direction", "center"}
FIELD_KEYS = {"B", "H", "direction", "gradient", "origin"}
SOLVER_KEYS = {"method", "rtol", "degree", "max_degree", "order", "maxh", "tol"}
MATRIX_KEYS = {"material", "shape", "length", "width", "thickness", "bc", "model", "n_elements",
               "maxh", "order", "outline", "unit"}
DEFORM_KEYS = {"field", "gap_floor", "method", "rtol"}


@dataclass
class Design:
    """Everything a design file describes, in SI units."""

    particles: Particles
    field: AppliedField
    solver: dict = field(default_factory=dict)
    matrix_material: MooneyRivlin | None = None
    matrix: dict = field(default_factory=dict)      # geometry/bc/model of the matrix, SI
    deform: dict = field(default_factory=dict)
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
    mat, matrix = None, {}
    if "matrix" in raw:
        _check_keys(raw["matrix"], MATRIX_KEYS, "matrix")
        matrix = _matrix(raw["matrix"])
        mat = matrix["material"]
    deform = raw.get("deform", {})
    _check_keys(deform, DEFORM_KEYS, "deform")
    return Design(particles, fld, dict(solver), mat, matrix, dict(deform),
                  str(raw.get("name", path.stem if path else "")), path, raw)


def _matrix(d) -> dict:
    from ..units import to_si

    out = {"material": None, "shape": d.get("shape", "strip"), "bc": d.get("bc", "clamped"),
           "model": d.get("model", "rod")}
    with _wrap("matrix.material"):
        out["material"] = matrix_material(d.get("material", "silicone"))
    if out["shape"] not in ("strip", "outline"):
        raise DesignFileError("matrix.shape", f"must be 'strip' or 'outline'; found {out['shape']!r}")
    if out["model"] not in ("rod", "fem", "fem3d"):
        raise DesignFileError("matrix.model", f"must be 'rod', 'fem' or 'fem3d'; found {out['model']!r}")
    for k in ("length", "width", "thickness", "maxh"):
        if k in d:
            with _wrap(f"matrix.{k}"):
                out[k] = float(to_si(d[k], "length", k))
    for k in ("n_elements", "order"):
        if k in d:
            out[k] = int(d[k])
    if "outline" in d:
        with _wrap("matrix.unit"):
            scale = to_si(f"1 {d.get('unit', 'm')}", "length", "unit")
        out["outline"] = [[float(x) * scale, float(y) * scale] for x, y in d["outline"]]
    if out["shape"] == "strip":
        for k in ("length", "width", "thickness"):
            if k not in out:
                raise DesignFileError(f"matrix.{k}", "missing (a strip needs length, width and thickness)")
    return out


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
        if lay.get("kind", "row") != "row":  # centre of the row in `unit`
            raise DesignFileError("particles.layout.kind", f"must be 'row'; found {lay.get('kind')!r}")
        for k in ("count", "gap"):
            if k not in lay:
                raise DesignFileError(f"particles.layout.{k}", "missing")
        with _wrap("particles.layout"):
            from ..units import to_si
            scale = to_si(f"1 {d.get('unit', 'm')}", "length", "unit")
            center = [float(c) * scale for c in lay.get("center", (0, 0, 0))]
            return Particles.row(lay["count"], lay["gap"], radius=radius,
                                 direction=lay.get("direction", (1, 0, 0)),
                                 center=center, material=material)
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
