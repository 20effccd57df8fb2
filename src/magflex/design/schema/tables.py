"""The design-file schema itself: every table and key, the rules that tie a table's keys
together, and :func:`check_raw`; see :mod:`magflex.design.schema`."""
from __future__ import annotations


import numpy as np

from ...errors import DesignFileError
from .kinds import (Ctx, Enum, FilePath, Form, Gap, Integer, Key, ListOf, Material, Matrix,
    NONNEG, NONZERO, Number, OPEN_UNIT, OneOrList, POSITIVE, Quantity, Range, Sweep, Table,
    Text, UnitName, Vector, _bad, _g, _join, show)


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
    from ..materials import MAGNETIC_PRESETS
    return sorted(MAGNETIC_PRESETS)


def _matrix_presets():
    from ..materials import MATRIX_PRESETS
    return sorted(MATRIX_PRESETS)


from ...magnetics import METHODS                  # noqa: E402  (the solvers' own lists)
from ...magnetics.harmonics import MAX_DEGREE     # noqa: E402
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


