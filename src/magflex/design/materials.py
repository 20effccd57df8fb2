"""Magnetic and mechanical materials.

Magnetic materials are isotropic and hysteresis-free (the paper's iron powder has a
loop "tending to zero").  Each gives the magnetization magnitude M(H) for a field
magnitude H (both A/m); vector form M = M(|H|) H/|H|.

Permeability assumption for the paper's iron powder
---------------------------------------------------
The paper's Fig. 3(f) plots the powder's permeability against field but prints no
numbers.  We assume solid soft iron: initial susceptibility chi0 = 1000 and
saturation mu0*Ms = 2.15 T (Ms = 1.71 MA/m), joined by the Froehlich-Kennelly law
``M = chi0*Ms*H/(Ms + chi0*H)``.  For an isolated sphere the result barely depends
on chi0 once chi0 >> 1 (the moment factor beta = (mu-1)/(mu+2) is 0.997 at
mu_r = 1001 and 0.970 at mu_r = 101), so the missing curve matters mostly through
saturation, which only bites at close gaps where the field concentrates.
Preset names: ``"iron"`` (saturating, as above), ``"iron-linear"`` (mu_r = 1000,
the paper's "constant permeability well below saturation" assumption).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..errors import MagflexInputError
from ..units import MU0, set_si_field, to_si
from .hyperelastic import (MATRIX_PRESETS, HyperelasticLaw, MooneyRivlin, Ogden,  # noqa: F401
                           matrix_material)
from ..validate import fail


class MagneticMaterial:
    """Base class: isotropic, anhysteretic magnetic material."""

    name: str = "material"
    density: float = 7870.0  # kg/m^3
    linear: bool = False

    def M(self, H):
        """Magnetization magnitude (A/m) at field magnitude ``H`` (A/m)."""
        raise NotImplementedError

    def dM_dH(self, H):
        """Differential susceptibility dM/dH."""
        raise NotImplementedError

    def M_integral(self, H):
        """int_0^H M(h) dh (A^2/m^2): the magnetic part of the co-energy density / mu0."""
        raise NotImplementedError

    @property
    def mu_r_initial(self) -> float:
        return 1.0 + float(self.dM_dH(np.array(0.0)))

    def mu_secant(self, H):
        """Secant relative permeability 1 + M(H)/H (initial value at H = 0)."""
        H = np.asarray(H, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            chi = np.where(H > 0, self.M(H) / np.where(H > 0, H, 1.0), self.mu_r_initial - 1.0)
        return 1.0 + chi

    def B(self, H):
        """Flux density magnitude (T) at field magnitude H (A/m)."""
        return MU0 * (np.asarray(H, dtype=float) + self.M(H))


@dataclass(frozen=True)
class LinearMaterial(MagneticMaterial):
    """Constant relative permeability ``mu_r`` (>= 1)."""

    mu_r: float
    name: str = "linear"
    density: float = 7870.0
    linear: bool = field(default=True, init=False)

    def __post_init__(self):
        set_si_field(self, "density", "density")
        if not self.density > 0:
            fail("density", "a positive density", self.density)
        if not isinstance(self.mu_r, (int, float, np.floating)) or isinstance(self.mu_r, bool) \
                or not np.isfinite(self.mu_r) or self.mu_r < 1.0:
            fail("mu_r", "a finite relative permeability >= 1 (soft magnetic or non-magnetic)",
                 self.mu_r)

    def M(self, H):
        return (self.mu_r - 1.0) * np.asarray(H, dtype=float)

    def dM_dH(self, H):
        return np.full_like(np.asarray(H, dtype=float), self.mu_r - 1.0)

    def M_integral(self, H):
        return 0.5 * (self.mu_r - 1.0) * np.asarray(H, dtype=float) ** 2


@dataclass(frozen=True)
class FrohlichKennelly(MagneticMaterial):
    """Saturating law M = chi0*Ms*H/(Ms + chi0*H)."""

    chi0: float
    Ms: float  # A/m
    name: str = "frohlich-kennelly"
    density: float = 7870.0

    def __post_init__(self):
        set_si_field(self, "Ms", "magnetization")
        set_si_field(self, "density", "density")
        if not self.density > 0:
            fail("density", "a positive density", self.density)
        if not isinstance(self.chi0, (int, float, np.floating)) or isinstance(self.chi0, bool) \
                or not np.isfinite(self.chi0) or self.chi0 <= 0:
            fail("chi0", "a positive initial susceptibility", self.chi0)
        if not np.isfinite(self.Ms) or self.Ms <= 0:
            fail("Ms", "a positive saturation magnetization in A/m", self.Ms)

    def M(self, H):
        H = np.asarray(H, dtype=float)
        return self.chi0 * self.Ms * H / (self.Ms + self.chi0 * H)

    def dM_dH(self, H):
        H = np.asarray(H, dtype=float)
        return self.chi0 * self.Ms ** 2 / (self.Ms + self.chi0 * H) ** 2

    def sphere_interior_field(self, H_loc):
        """h >= 0 solving h + M(h)/3 = H_loc (a uniformly magnetised sphere in the local
        field H_loc): the positive root of chi0 h^2 + b h - Ms H_loc = 0,
        b = Ms (1 + chi0/3) - chi0 H_loc, in the form without cancellation for either sign of b."""
        H = np.asarray(H_loc, dtype=float)
        b = self.Ms * (1.0 + self.chi0 / 3.0) - self.chi0 * H
        disc = np.sqrt(b * b + 4.0 * self.chi0 * self.Ms * H)
        with np.errstate(invalid="ignore", divide="ignore"):
            h = np.where(b > 0, 2.0 * self.Ms * H / np.where(b > 0, b + disc, 1.0),
                         (disc - b) / (2.0 * self.chi0))
        return np.where(H > 0, h, 0.0)

    def M_integral(self, H):
        H = np.asarray(H, dtype=float)
        a = self.Ms / self.chi0
        return self.Ms * (H - a * np.log1p(H / a))


class BHTable(MagneticMaterial):
    """A measured anhysteretic B-H curve (H in A/m, B in T), interpolated monotonically.

    M(H) = B/mu0 - H is interpolated with a shape-preserving PCHIP spline through
    (0, 0) and the table points; beyond the last point M stays at its last value
    (saturated), so B grows with slope mu0.  The table must have increasing H >= 0,
    increasing B and non-negative, non-decreasing M.
    """

    def __init__(self, H, B, name: str = "bh-table", density: float = 7870.0):
        H = np.asarray(H, dtype=float)
        B = np.asarray(B, dtype=float)
        if H.ndim != 1 or H.shape != B.shape or H.size < 2:
            fail("B-H table", "two equal-length 1-D columns H, B with at least 2 rows",
                 f"H shape {H.shape}, B shape {B.shape}")
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(B))):
            fail("B-H table", "finite numbers", "NaN or inf")
        if H[0] != 0.0:
            H = np.concatenate([[0.0], H])
            B = np.concatenate([[0.0], B])
        if np.any(np.diff(H) <= 0) or np.any(H < 0):
            fail("B-H table H column", "strictly increasing and >= 0", H.tolist())
        M = B / MU0 - H
        if np.any(np.diff(B) <= 0):
            fail("B-H table B column", "strictly increasing", B.tolist())
        if np.any(M < -1e-9 * np.max(np.abs(M))) or np.any(np.diff(M) < -1e-9 * np.max(np.abs(M))):
            fail("B-H table", "a soft magnetic curve with M = B/mu0 - H >= 0 and non-decreasing",
                 "a curve with M decreasing somewhere (check units: H in A/m, B in T)")
        density = float(to_si(density, "density", "density"))
        if not density > 0:
            fail("density", "a positive density", density)
        self.H_table, self.B_table = H, B
        self._M = PchipInterpolator(H, M, extrapolate=False)
        self._dM = self._M.derivative()
        self._IM = self._M.antiderivative()
        self._Hmax, self._Mmax = H[-1], M[-1]
        self.name, self.density = name, density

    @classmethod
    def from_csv(cls, path, **kw):
        """Read a CSV with header columns ``H`` (A/m) and ``B`` (T)."""
        from ..io.files import read_csv_columns

        c = read_csv_columns(path, "B-H table", ["H", "B"])
        return cls(c["H"], c["B"], **kw)

    def M(self, H):
        H = np.asarray(H, dtype=float)
        return np.where(H >= self._Hmax, self._Mmax, np.nan_to_num(self._M(np.minimum(H, self._Hmax))))

    def dM_dH(self, H):
        H = np.asarray(H, dtype=float)
        return np.where(H >= self._Hmax, 0.0, np.nan_to_num(self._dM(np.minimum(H, self._Hmax))))

    def M_integral(self, H):
        H = np.asarray(H, dtype=float)
        inner = np.nan_to_num(self._IM(np.minimum(H, self._Hmax)))
        return inner + np.where(H > self._Hmax, self._Mmax * (H - self._Hmax), 0.0)

    def __repr__(self):
        return f"BHTable(name={self.name!r}, points={self.H_table.size})"


# --- presets ----------------------------------------------------------------------------

IRON_MS = 2.15 / MU0  # 1.711 MA/m

MAGNETIC_PRESETS = {
    "iron": lambda: FrohlichKennelly(chi0=1000.0, Ms=IRON_MS, name="iron"),
    "iron-linear": lambda: LinearMaterial(mu_r=1000.0, name="iron-linear"),
}



def magnetic_material(spec, name: str = "material") -> MagneticMaterial:
    """Build a magnetic material from a preset name, a dict or a material object.

    Dict forms: ``{"mu_r": 1000}``, ``{"chi0": 1000, "Ms": "1.71 MA/m"}``,
    ``{"bh_table": "path.csv"}``, optionally with ``"preset"`` alone.
    """
    if isinstance(spec, MagneticMaterial):
        return spec
    if isinstance(spec, str):
        if spec not in MAGNETIC_PRESETS:
            fail(name, f"a preset name ({', '.join(sorted(MAGNETIC_PRESETS))}) or a table", spec)
        return MAGNETIC_PRESETS[spec]()
    if isinstance(spec, dict):
        keys = set(spec)
        density = to_si(spec["density"], "density", f"{name}.density") if "density" in spec else 7870.0
        keys.discard("density")
        if keys == {"preset"}:
            return magnetic_material(spec["preset"], name)
        if keys == {"mu_r"}:
            return LinearMaterial(mu_r=float(spec["mu_r"]), density=density)
        if keys == {"chi0", "Ms"}:
            return FrohlichKennelly(chi0=float(spec["chi0"]),
                                    Ms=to_si(spec["Ms"], "magnetization", f"{name}.Ms"),
                                    density=density)
        if keys == {"bh_table"}:
            return BHTable.from_csv(spec["bh_table"], density=density)
        raise MagflexInputError(
            f"Input {name} must be one of {{mu_r}}, {{chi0, Ms}}, {{bh_table}} or {{preset}} "
            f"(plus optional density); instead received keys {sorted(spec)}")
    fail(name, "a preset name, a dict or a MagneticMaterial", spec)
