"""Particles: centres (N, 3) in m, radii (N,) in m and a magnetic material each."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pint
from ..errors import OverlapError
from ..geometry import close_pairs, min_gap
from ..units import to_si
from ..validate import array, fail, unit_vector
from .materials import MagneticMaterial, magnetic_material


class Particles:
    """A set of spherical soft-magnetic particles.

    Parameters
    ----------
    positions : (N, 3) numbers in ``unit`` (default metres), or a pint Quantity.
    radius : one radius or N radii: numbers in metres or strings with units.
    material : preset name, dict, material object, or a list of those (one per particle).
    unit : unit of ``positions`` when they are plain numbers, e.g. ``"um"``.

    Touching or overlapping spheres are rejected (the multipole series diverges at
    contact and the FEM mesh degenerates): the error names the pair and the overlap.
    """

    def __init__(self, positions, radius="180 um", material="iron", unit: str | None = None):
        if unit is not None:
            pos = array(positions, "positions", (-1, 3)) * to_si(f"1 {unit}", "length", "unit")
        elif isinstance(positions, pint.Quantity):
            pos = array(to_si(positions, "length", "positions"), "positions", (-1, 3))
        else:
            pos = array(positions, "positions", (-1, 3))
        n = pos.shape[0]
        if n == 0:
            fail("positions", "at least one particle", "an empty array")
        if isinstance(radius, (list, tuple, np.ndarray)) and np.ndim(radius) == 1:
            radii = np.array([to_si(r, "length", f"radius[{i}]") for i, r in enumerate(radius)])
            if radii.shape != (n,):
                fail("radius", f"one value or {n} values (one per particle)", f"{radii.size} values")
        else:
            radii = np.full(n, to_si(radius, "length", "radius"))
        for i, r in enumerate(radii):
            if not r > 0:
                fail(f"radius[{i}]" if n > 1 else "radius", "a positive length", r)
        if isinstance(material, (list, tuple)):
            if len(material) != n:
                fail("material", f"one material or a list of {n}", f"a list of {len(material)}")
            mats = tuple(magnetic_material(m, f"material[{i}]") for i, m in enumerate(material))
        else:
            m = magnetic_material(material)
            mats = (m,) * n
        self.positions = pos
        self.radii = radii
        self.materials: tuple[MagneticMaterial, ...] = mats
        check_overlap(pos, radii)

    # -- constructors -------------------------------------------------------------------
    @classmethod
    def row(cls, count: int, gap, radius="180 um", direction=(1.0, 0.0, 0.0),
            center=(0.0, 0.0, 0.0), material="iron"):
        """``count`` equal spheres on a line with surface gap ``gap`` between neighbours.

        ``gap`` may be a length (``"36 um"``) or a multiple of the radius (``"0.2 R"``).
        The row is centred on ``center`` (m) along unit vector ``direction``.
        """
        if int(count) != count or count < 1:
            fail("count", "a positive integer", count)
        R = to_si(radius, "length", "radius")
        D = parse_gap(gap, R)
        u = unit_vector(direction, "direction")
        c = array(center, "center", (3,))
        s = (np.arange(count) - (count - 1) / 2.0) * (2 * R + D)
        return cls(c + s[:, None] * u, radius=R, material=material)

    @classmethod
    def from_csv(cls, path, unit: str = "m", radius="180 um", material="iron"):
        """Read centres from a CSV with header ``x,y,z`` (and optionally ``radius``, same unit)."""
        from ..io.files import read_csv_columns

        c = read_csv_columns(path, "particle CSV", ["x", "y", "z"], optional=["radius"])
        scale = to_si(f"1 {unit}", "length", "unit")
        pos = np.stack([c["x"], c["y"], c["z"]], axis=1)
        if "radius" in c:
            radius = list(c["radius"] * scale)
        return cls(pos * scale, radius=radius, material=material)

    # -- derived ------------------------------------------------------------------------
    def __len__(self):
        return self.positions.shape[0]

    @property
    def centroid(self) -> np.ndarray:
        return self.positions.mean(axis=0)

    def min_gap(self) -> float:
        """Smallest surface-to-surface gap (m); inf for one particle."""
        if len(self) < 2:
            return np.inf
        return min_gap(self.positions, self.radii)

    def moved(self, positions) -> "Particles":
        """A copy at new centres (m), same radii and materials."""
        return Particles(positions, radius=self.radii, material=list(self.materials))

    def __repr__(self):
        names = sorted({m.name for m in self.materials})
        return (f"Particles(N={len(self)}, radius={np.unique(self.radii).tolist()} m, "
                f"materials={names})")


def parse_gap(gap, R: float) -> float:
    """A surface gap as a length or as a multiple of R (``"0.5 R"``, ``"0.5R"``)."""
    if isinstance(gap, str) and gap.strip().endswith("R") and not gap.strip().endswith("mR"):
        txt = gap.strip()[:-1].strip() or "1"
        try:
            D = float(txt) * R
        except ValueError:
            fail("gap", "a length ('36 um') or a multiple of R ('0.2 R')", gap)
    else:
        D = to_si(gap, "length", "gap")
    if D < 0:
        fail("gap", "a non-negative surface gap", gap)
    return float(D)


def check_overlap(pos: np.ndarray, radii: np.ndarray) -> None:
    """Raise :class:`OverlapError` naming the worst touching/overlapping pair."""
    n = pos.shape[0]
    if n < 2:
        return
    i, j, g = close_pairs(pos, radii, reach=2e-9 * float(radii.max()))
    if g.size == 0:
        return
    # touching = gap below 1e-9 of the radius: the series and meshes need a real gap
    bad = g <= 1e-9 * np.minimum(radii[i], radii[j])
    if np.any(bad):
        k = np.argmin(np.where(bad, g, np.inf))
        raise OverlapError(
            f"particles {int(i[k])} and {int(j[k])} "
            f"{'touch' if abs(g[k]) <= 1e-9 * radii[i[k]] else 'overlap'}: surface gap "
            f"{g[k]:.6g} m (centre distance {g[k] + radii[i[k]] + radii[j[k]]:.6g} m, "
            f"radii {radii[i[k]]:.6g} m and {radii[j[k]]:.6g} m); particles need a positive gap"
            + (f"; {int(bad.sum())} pairs in all" if bad.sum() > 1 else ""))
