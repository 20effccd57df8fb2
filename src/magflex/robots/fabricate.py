"""``magflex fabricate``: the mould outline and the particle placement of a robot, 1:1 in
millimetres, after checking that the design can be made.

The body's outline is the union of its arms' rectangles and its base (Netgen's OCC kernel
fuses them: the ``fem`` extra).  Checks (each a clear error naming the robot part):

* every sphere lies inside the body, at least ``min_edge`` from the mould's wall (a sphere
  touching the wall would not be covered by the matrix; default 10 um);
* neighbouring spheres are at least ``min_gap`` apart, surface to surface (the placing
  needle's clearance; default 10 um).

Files in ``out/<name>/``: ``<name>_mould.svg`` (the outline and the spheres, 1:1: the SVG's
width and height are in mm), ``<name>_mould.dxf`` (layer MOULD: the outline as a closed
polyline; layer PARTICLES: one circle per sphere; units mm), ``<name>_particles.csv``
(``x_mm, y_mm, z_mm, radius_mm``: the centres for the placing needle, z from the mould's
floor, the spheres in the mid-plane) and ``fabrication.json`` (checks, sizes, file list).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MagflexInputError, MissingDependencyError
from ..geometry import min_gap, point_polygon
from ..io import write_csv, write_json
from ..io.files import atomic_write_text, outdir
from ..units import to_si


def body_outline(robot) -> np.ndarray:
    """The body's outline (M, 2) m, counterclockwise: the union of the arms and the base."""
    try:
        from netgen.occ import WorkPlane
    except ImportError:
        raise MissingDependencyError("ngsolve", "fem", "the mould outline (the union of the parts)") from None

    def face(P):
        wp = WorkPlane()
        wp.MoveTo(*P[0])
        for p in P[1:]:
            wp.LineTo(*p)
        wp.Close()
        return wp.Face()

    parts = [a.outline()[:-1] for a in robot.arms] + ([robot.base] if robot.base is not None else [])
    u = face(parts[0])
    for P in parts[1:]:
        u = u + face(P)
    u = u.UnifySameDomain()
    if len(u.faces) != 1:
        raise MagflexInputError(f"Input robot must be one connected body; instead its parts form "
                                f"{len(u.faces)} separate pieces (an arm's root off the base?)")
    pts = [(e.start.x, e.start.y) for e in u.faces[0].wires[0].edges]
    P = np.array(pts, float)
    area = 0.5 * float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - P[:, 1] * np.roll(P[:, 0], -1)))
    return P if area > 0 else P[::-1]


def check_fabrication(robot, P, min_gap_m, min_edge_m):
    """The checks of the module docstring; returns a dict of the margins found (m)."""
    X = np.vstack([a.to_body(a.particles.positions[:, :2]) for a in robot.arms])
    R = np.concatenate([a.particles.radii for a in robot.arms])
    names = [f"{a.name}[{i}]" for a in robot.arms for i in range(len(a.particles))]
    worst = np.inf
    for x, r, nm in zip(X, R, names):
        inside, dist, _ = point_polygon(P, x)
        if not inside or dist - r < min_edge_m:
            raise MagflexInputError(
                f"Input sphere {nm} at ({x[0] * 1e3:.4g}, {x[1] * 1e3:.4g}) mm must lie inside the "
                f"mould at least {min_edge_m * 1e6:.3g} um from its wall; instead "
                + ("it is outside" if not inside else f"its surface is {(dist - r) * 1e6:.3g} um from it"))
        worst = min(worst, dist - r)
    X3 = np.column_stack([X, np.zeros(len(X))])
    g = min_gap(X3, R) if len(X) > 1 else np.inf
    if g < min_gap_m:
        raise MagflexInputError(f"Input spheres must be at least {min_gap_m * 1e6:.3g} um apart "
                                f"(surface to surface) for placing; instead the closest pair is "
                                f"{g * 1e6:.3g} um apart")
    return {"min_wall_clearance_m": float(worst), "min_particle_gap_m": float(g),
            "min_edge_required_m": min_edge_m, "min_gap_required_m": min_gap_m}


def _svg(P, X, R, name):
    lo = np.minimum(P.min(axis=0), (X - R[:, None]).min(axis=0)) * 1e3 - 0.5
    hi = np.maximum(P.max(axis=0), (X + R[:, None]).max(axis=0)) * 1e3 + 0.5
    w, h = hi - lo
    # SVG's y axis points down: flip y so that the drawing reads like the plots
    def tr(p):
        return (p[0] * 1e3 - lo[0], hi[1] - p[1] * 1e3)
    poly = " ".join(f"{a:.5f},{b:.5f}" for a, b in map(tr, P))
    circles = "\n".join(f'  <circle cx="{tr(x)[0]:.5f}" cy="{tr(x)[1]:.5f}" r="{r * 1e3:.5f}" '
                        'fill="none" stroke="#c00" stroke-width="0.02"/>' for x, r in zip(X, R))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.4f}mm" height="{h:.4f}mm" '
            f'viewBox="0 0 {w:.5f} {h:.5f}">\n  <title>{name}: mould outline and particle '
            f'placement, 1:1, mm</title>\n  <polygon points="{poly}" fill="none" stroke="black" '
            f'stroke-width="0.02"/>\n{circles}\n</svg>\n')


def fabricate(robot, out="out", name=None, min_gap="10 um", min_edge="10 um"):
    """Check the design and write the fabrication files (module docstring); returns the
    summary dict."""
    import ezdxf

    gmin = float(to_si(min_gap, "length", "min_gap"))
    emin = float(to_si(min_edge, "length", "min_edge"))
    for nm, v in (("min_gap", gmin), ("min_edge", emin)):
        if not v >= 0:
            raise MagflexInputError(f"Input {nm} must be a length >= 0; instead received {v!r}")
    name = name or robot.name
    P = body_outline(robot)
    checks = check_fabrication(robot, P, gmin, emin)
    X = np.vstack([a.to_body(a.particles.positions[:, :2]) for a in robot.arms])
    R = np.concatenate([a.particles.radii for a in robot.arms])
    t = max(a.thickness for a in robot.arms)
    folder = outdir(Path(out) / name)
    svg = folder / f"{name}_mould.svg"
    atomic_write_text(svg, _svg(P, X, R, name))
    doc = ezdxf.new("R2010")
    doc.units = ezdxf.units.MM
    doc.layers.add("MOULD")
    doc.layers.add("PARTICLES")
    msp = doc.modelspace()
    msp.add_lwpolyline([tuple(p * 1e3) for p in P], close=True, dxfattribs={"layer": "MOULD"})
    for x, r in zip(X, R):
        msp.add_circle(tuple(x * 1e3), r * 1e3, dxfattribs={"layer": "PARTICLES"})
    dxf = folder / f"{name}_mould.dxf"
    tmp = dxf.with_suffix(".dxf.tmp")
    doc.saveas(tmp)
    tmp.replace(dxf)
    csv = folder / f"{name}_particles.csv"
    write_csv(csv, [{"x_mm": x[0] * 1e3, "y_mm": x[1] * 1e3, "z_mm": t / 2 * 1e3, "radius_mm": r * 1e3}
                    for x, r in zip(X, R)])
    lo, hi = P.min(axis=0), P.max(axis=0)
    summary = {"name": name, "outline_mm": (P * 1e3).tolist(), "thickness_mm": t * 1e3,
               "bounding_box_mm": [(lo * 1e3).tolist(), (hi * 1e3).tolist()],
               "particles": len(R), "checks": checks,
               "files": [svg.name, dxf.name, csv.name, "fabrication.json"],
               "units": {"outline_mm": "mm", "checks": "m"}}
    write_json(folder / "fabrication.json", summary)
    return summary
