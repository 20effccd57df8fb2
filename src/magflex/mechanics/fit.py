"""Material characterisation: fit Mooney-Rivlin constants to a uniaxial test and a
saturation law to a B-H curve, and report where the fitted laws are safe to use.

Mooney-Rivlin, incompressible uniaxial tension/compression (stretch l):
    P(l) = 2 (l - l^-2) (C10 + C01 / l)           (nominal stress)
is linear in (C10, C01), so the fit is an ordinary least-squares problem.

Stability.  The law is physically admissible while the uniaxial tangent dP/dl > 0
(stress grows with stretch).  dP/dl = 2 (C10 + 2 C10 l^-3 + 3 C01 l^-4), so with
C01 < 0 it vanishes at the root of C10 l^4 + 2 C10 l + 3 C01 = 0: for the paper's
constants l_c = 0.787 in compression (peak compressive stress); the nominal stress
itself returns to zero at l0 = -C01/C10 = 0.653.  Below l_c a compressed region of
matrix softens and can collapse: magflex reports it.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, curve_fit

from ..design.materials import FrohlichKennelly, MooneyRivlin
from ..errors import MagflexInputError
from ..units import MU0, to_si


def uniaxial_stress(stretch, C10, C01):
    lam = np.asarray(stretch, dtype=float)
    return 2.0 * (lam - lam ** -2) * (C10 + C01 / lam)


def uniaxial_tangent(stretch, C10, C01):
    lam = np.asarray(stretch, dtype=float)
    return 2.0 * (C10 + 2.0 * C10 * lam ** -3 + 3.0 * C01 * lam ** -4)


def stable_range(C10, C01, lo=0.05, hi=20.0):
    """(l_min, l_max): uniaxial stretches between which dP/dl > 0 (None = unbounded)."""
    f = lambda l: uniaxial_tangent(l, C10, C01)
    grid = np.geomspace(lo, hi, 4000)
    ok = f(grid) > 0
    if not ok[np.argmin(np.abs(grid - 1.0))]:
        return (1.0, 1.0)
    i1 = np.argmin(np.abs(grid - 1.0))
    lmin, lmax = None, None
    j = i1
    while j > 0 and ok[j - 1]:
        j -= 1
    if j > 0:
        lmin = brentq(f, grid[j - 1], grid[j])
    j = i1
    while j < grid.size - 1 and ok[j + 1]:
        j += 1
    if j < grid.size - 1:
        lmax = brentq(f, grid[j], grid[j + 1])
    return (lmin, lmax)


@dataclass
class MooneyRivlinFit:
    C10: float
    C01: float
    G: float
    r2: float
    rms_residual: float          # Pa
    stable_stretch: tuple        # (l_min or None, l_max or None)
    zero_stress_stretch: float | None
    data_stretch_range: tuple

    @property
    def material(self) -> MooneyRivlin:
        return MooneyRivlin(self.C10, self.C01)

    def to_dict(self):
        return {"C10_Pa": self.C10, "C01_Pa": self.C01, "G_Pa": self.G, "r2": self.r2,
                "rms_residual_Pa": self.rms_residual,
                "stable_stretch_min": self.stable_stretch[0], "stable_stretch_max": self.stable_stretch[1],
                "zero_stress_stretch": self.zero_stress_stretch,
                "data_stretch_min": self.data_stretch_range[0], "data_stretch_max": self.data_stretch_range[1]}


def fit_mooney_rivlin(stretch, stress) -> MooneyRivlinFit:
    """Least-squares C10, C01 from uniaxial stretch (-) and nominal stress (Pa)."""
    lam = np.asarray(stretch, dtype=float)
    P = np.asarray(stress, dtype=float)
    if lam.shape != P.shape or lam.ndim != 1 or lam.size < 3:
        raise MagflexInputError("Input uniaxial data must be two equal 1-D columns with at least "
                                f"3 points; instead received shapes {lam.shape} and {P.shape}")
    if np.any(lam <= 0) or not np.all(np.isfinite(lam)) or not np.all(np.isfinite(P)):
        raise MagflexInputError("Input stretch must be positive and finite (stretch = 1 + engineering "
                                "strain); instead received values outside (0, inf)")
    A = np.stack([2 * (lam - lam ** -2), 2 * (lam - lam ** -2) / lam], axis=1)
    (C10, C01), *_ = np.linalg.lstsq(A, P, rcond=None)
    res = P - A @ [C10, C01]
    ss = np.sum((P - P.mean()) ** 2)
    r2 = 1.0 - np.sum(res ** 2) / ss if ss > 0 else 1.0
    l0 = -C01 / C10 if C10 != 0 and -C01 / C10 > 0 else None
    return MooneyRivlinFit(float(C10), float(C01), float(2 * (C10 + C01)), float(r2),
                           float(np.sqrt(np.mean(res ** 2))), stable_range(C10, C01), l0,
                           (float(lam.min()), float(lam.max())))


_STRESS_UNITS = {"stress": "Pa", "stress_pa": "Pa", "stress_kpa": "kPa", "stress_mpa": "MPa"}


def read_uniaxial_csv(path, stress_unit: str | None = None):
    """CSV with a ``strain`` (engineering) or ``stretch`` column and a stress column
    (``stress`` in ``stress_unit``, default Pa, or ``stress_Pa`` / ``stress_kPa`` / ``stress_MPa``)."""
    path = Path(path)
    if not path.is_file():
        raise MagflexInputError(f"Input data file must exist; instead received {str(path)!r}")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise MagflexInputError(f"Input data file {path} has no rows")
    cols = {c.strip().lower(): c for c in rows[0]}
    if "stretch" in cols:
        lam = np.array([float(r[cols["stretch"]]) for r in rows])
    elif "strain" in cols:
        lam = 1.0 + np.array([float(r[cols["strain"]]) for r in rows])
    else:
        raise MagflexInputError(f"Input data file {path} must have a 'strain' or 'stretch' column; "
                                f"instead received columns {list(rows[0])}")
    sc = [c for c in _STRESS_UNITS if c in cols]
    if not sc:
        raise MagflexInputError(f"Input data file {path} must have a stress column (stress, stress_Pa, "
                                f"stress_kPa or stress_MPa); instead received columns {list(rows[0])}")
    unit = stress_unit if (sc[0] == "stress" and stress_unit) else _STRESS_UNITS[sc[0]]
    scale = to_si(f"1 {unit}", "pressure", "stress unit")
    P = np.array([float(r[cols[sc[0]]]) for r in rows]) * scale
    return lam, P


@dataclass
class SaturationFit:
    chi0: float
    Ms: float
    rms_residual_T: float

    @property
    def material(self) -> FrohlichKennelly:
        return FrohlichKennelly(self.chi0, self.Ms)

    def to_dict(self):
        return {"chi0": self.chi0, "Ms_A_per_m": self.Ms, "mu0_Ms_T": MU0 * self.Ms,
                "rms_residual_T": self.rms_residual_T}


def fit_frohlich_kennelly(H, B) -> SaturationFit:
    """Fit chi0, Ms of M = chi0 Ms H/(Ms + chi0 H) to a B-H curve (H in A/m, B in T)."""
    H = np.asarray(H, float)
    B = np.asarray(B, float)
    if H.shape != B.shape or H.size < 3:
        raise MagflexInputError("Input B-H data must be two equal columns with >= 3 points")
    M = B / MU0 - H
    if np.any(M < 0):
        raise MagflexInputError("Input B-H data must have B >= mu0 H (soft magnetic); check units "
                                "(H in A/m, B in T)")
    sel = H > 0
    Ms0 = 1.2 * M.max()
    chi00 = max(np.max(M[sel] / H[sel]), 1.0)

    def model(h, lchi, lMs):
        chi, Ms = np.exp(lchi), np.exp(lMs)
        return MU0 * (h + chi * Ms * h / (Ms + chi * h))
    (lchi, lMs), _ = curve_fit(model, H, B, p0=[np.log(chi00), np.log(Ms0)], maxfev=20000)
    res = B - model(H, lchi, lMs)
    return SaturationFit(float(np.exp(lchi)), float(np.exp(lMs)), float(np.sqrt(np.mean(res ** 2))))
