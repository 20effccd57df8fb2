"""Cross-field checks of a built design (particles inside the strip, the size of the 3D
mesh the rod calibrates with) and the key reference; see :mod:`magflex.design.schema`."""
from __future__ import annotations

import math

import numpy as np

from ...errors import DesignFileError
from .kinds import (Material, Table, _join, show)
from .tables import (SCHEMA)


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
from ...mechanics.fem.common import MIN_CLEARANCE as FEM_MIN_CLEARANCE  # noqa: E402
from ...mechanics.fem.common import MIN_GAP as FEM_MIN_GAP  # noqa: E402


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

