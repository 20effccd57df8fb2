"""TOML design files.  Units are strings; unknown keys are errors naming their path.
Every key, its kind, range and default: :mod:`magflex.design.schema` (``reference()``).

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

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DesignFileError, MagflexInputError
from ..fields import AppliedField, GradientField, UniformField
from .materials import MooneyRivlin, matrix_material
from .particles import Particles
from .schema import check_design, check_raw, keys_of

# the keys each table may hold: the schema (magflex.design.schema.SCHEMA) is the one table
# of keys, kinds and ranges
TOP_KEYS = keys_of("")
PARTICLE_KEYS = keys_of("particles")
LAYOUT_KEYS = keys_of("particles.layout")
FIELD_KEYS = keys_of("field")
SOLVER_KEYS = keys_of("solver")
MATRIX_KEYS = keys_of("matrix")
DEFORM_KEYS = keys_of("deform")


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

    def with_matrix_material(self, material: str) -> "Design":
        """The same design with another ``[matrix] material`` (a preset name), named
        ``<name>-<material>`` (its own output folder)."""
        import copy

        if "matrix" not in self.raw:
            raise DesignFileError("matrix", "missing table [matrix] (needed to set its material)")
        raw = copy.deepcopy(self.raw)
        raw["matrix"]["material"] = material
        raw["name"] = f"{self.name or 'design'}-{material}"
        return design_from_dict(raw, base=self.path.parent if self.path else None, path=self.path)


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
    from ..io.files import read_toml

    path, raw = read_toml(path, "design", DesignFileError)
    return design_from_dict(raw, base=path.parent, path=path)


def design_from_dict(raw: dict, base: Path | None = None, path: Path | None = None) -> Design:
    """Validate a parsed design file (every key, type, unit and range: see
    :mod:`magflex.design.schema`) and build its :class:`Design`."""
    base = Path(base or ".")
    check_raw(raw, base=base)
    particles = _particles(raw["particles"], base)
    fld = _field(raw["field"])
    solver = raw.get("solver", {})
    mat, matrix = None, {}
    if "matrix" in raw:
        matrix = _matrix(raw["matrix"])
        mat = matrix["material"]
    deform = raw.get("deform", {})
    design = Design(particles, fld, dict(solver), mat, matrix, dict(deform),
                    str(raw.get("name", path.stem if path else "")), path, raw)
    check_design(design)
    return design


def _matrix(d) -> dict:
    from ..units import to_si

    out = {"material": None, "shape": d.get("shape", "strip"), "bc": d.get("bc", "clamped"),
           "model": d.get("model", "rod")}
    with _wrap("matrix.material"):
        out["material"] = matrix_material(d.get("material", "silicone"))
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
    return out


def _particles(d, base) -> Particles:
    radius = d.get("radius", "180 um")
    material = d.get("material", "iron")
    with _wrap("particles.material"):
        from .materials import magnetic_material
        if isinstance(material, dict) and "bh_table" in material:
            material = dict(material, bh_table=str(base / material["bh_table"]))
        magnetic_material(material, "particles.material")
    if "layout" in d:
        lay = d["layout"]   # (its center is in `unit`)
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
    with _wrap("field"):
        if "gradient" in d:
            return GradientField(d.get("B", "0 T"), d.get("direction", (1, 0, 0)), d["gradient"],
                                 d.get("origin", (0, 0, 0)))
        return UniformField(B=d.get("B"), H=d.get("H"), direction=d.get("direction", (1, 0, 0))) \
            if ("B" in d or "H" in d) else UniformField(B=None, H=None)
