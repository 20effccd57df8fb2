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

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import curve_fit, nnls

from ..design.hyperelastic import MooneyRivlin, Ogden
from ..design.materials import FrohlichKennelly
from ..errors import MagflexInputError
from ..units import MU0, to_si


def uniaxial_stress(stretch, C10, C01):
    """Mooney-Rivlin incompressible uniaxial nominal stress (Pa)."""
    lam = np.asarray(stretch, dtype=float)
    return 2.0 * (lam - lam ** -2) * (C10 + C01 / lam)


def uniaxial_tangent(stretch, C10, C01):
    """Mooney-Rivlin dP/dlambda (Pa)."""
    lam = np.asarray(stretch, dtype=float)
    return 2.0 * (C10 + 2.0 * C10 * lam ** -3 + 3.0 * C01 * lam ** -4)


def stable_range(C10, C01, lo=0.05, hi=20.0):
    """(l_min, l_max): uniaxial stretches between which the Mooney-Rivlin dP/dl > 0
    (None = unbounded); see :meth:`HyperelasticLaw.stable_range`."""
    return _MR(C10, C01).stable_range(lo, hi)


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

    converged = True            # a linear least-squares problem: always solved
    status = "converged"
    message = "linear least squares"

    def to_dict(self):
        return {"law": "mooney-rivlin", "converged": True, "status": self.status,
                "message": self.message, "C10_Pa": self.C10, "C01_Pa": self.C01, "G_Pa": self.G, "r2": self.r2,
                "rms_residual_Pa": self.rms_residual,
                "stable_stretch_min": self.stable_stretch[0], "stable_stretch_max": self.stable_stretch[1],
                "zero_stress_stretch": self.zero_stress_stretch,
                "data_stretch_min": self.data_stretch_range[0], "data_stretch_max": self.data_stretch_range[1]}


def _uniaxial_data(stretch, stress):
    """(stretch, nominal stress) as checked float arrays."""
    lam = np.asarray(stretch, dtype=float)
    P = np.asarray(stress, dtype=float)
    if lam.shape != P.shape or lam.ndim != 1 or lam.size < 3:
        raise MagflexInputError("Input uniaxial data must be two equal 1-D columns with at least "
                                f"3 points; instead received shapes {lam.shape} and {P.shape}")
    if np.any(lam <= 0) or not np.all(np.isfinite(lam)) or not np.all(np.isfinite(P)):
        raise MagflexInputError("Input stretch must be positive and finite (stretch = 1 + engineering "
                                "strain); instead received values outside (0, inf)")
    return lam, P


def fit_mooney_rivlin(stretch, stress) -> MooneyRivlinFit:
    """Least-squares C10, C01 from uniaxial stretch (-) and nominal stress (Pa)."""
    lam, P = _uniaxial_data(stretch, stress)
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
    from ..io.files import read_csv_columns

    head = read_csv_columns(path, "uniaxial data file", [], optional=["stretch", "strain", *_STRESS_UNITS])
    if "stretch" in head:
        lam = head["stretch"]
    elif "strain" in head:
        lam = 1.0 + head["strain"]
    else:
        raise MagflexInputError(f"Input uniaxial data file {str(path)!r} must have a 'strain' or "
                                "'stretch' column")
    sc = [c for c in _STRESS_UNITS if c in head]
    if not sc:
        raise MagflexInputError(f"Input uniaxial data file {str(path)!r} must have a stress column "
                                "(stress, stress_Pa, stress_kPa or stress_MPa)")
    unit = stress_unit if (sc[0] == "stress" and stress_unit) else _STRESS_UNITS[sc[0]]
    scale = to_si(f"1 {unit}", "pressure", "stress unit")
    return lam, head[sc[0]] * scale


@dataclass
class SaturationFit:
    chi0: float
    Ms: float
    rms_residual_T: float
    converged: bool = True
    status: str = "converged"
    message: str = "nonlinear least squares converged"

    @property
    def material(self) -> FrohlichKennelly:
        return FrohlichKennelly(self.chi0, self.Ms)

    def to_dict(self):
        return {"law": "frohlich-kennelly", "converged": self.converged, "status": self.status,
                "message": self.message, "chi0": self.chi0, "Ms_A_per_m": self.Ms,
                "mu0_Ms_T": MU0 * self.Ms, "rms_residual_T": self.rms_residual_T,
                "units": {"Ms_A_per_m": "A/m", "mu0_Ms_T": "T", "rms_residual_T": "T"}}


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
    p0 = [np.log(chi00), np.log(Ms0)]
    try:
        (lchi, lMs), _ = curve_fit(model, H, B, p0=p0, maxfev=20000)
    except RuntimeError as exc:      # scipy: "Optimal parameters not found"
        res = B - model(H, *p0)
        return SaturationFit(float(np.exp(p0[0])), float(np.exp(p0[1])), float(np.sqrt(np.mean(res ** 2))),
                             converged=False, status="not_converged",
                             message=f"the fit did not converge ({exc}); the starting values are reported")
    res = B - model(H, lchi, lMs)
    return SaturationFit(float(np.exp(lchi)), float(np.exp(lMs)), float(np.sqrt(np.mean(res ** 2))))


def _MR(C10, C01):
    """A Mooney-Rivlin law object for the stability computations (validation skipped:
    fits may produce constants outside the admissible range, which the caller reports)."""
    law = object.__new__(MooneyRivlin)
    object.__setattr__(law, "C10", float(C10))
    object.__setattr__(law, "C01", float(C01))
    return law


@dataclass
class OgdenFit:
    """Ogden terms mu_p (Pa) for given exponents alpha_p, every mu_p alpha_p >= 0 (stable),
    fitted to uniaxial data by non-negative least squares (optionally with the initial
    shear modulus G fixed).  ``max_rel_error``: the largest |P_fit / P - 1| over the data
    (points with |P| > 1e-3 max|P|); ``rms_rel_error`` its RMS."""

    mu: tuple
    alpha: tuple
    G: float
    r2: float
    rms_residual: float
    max_rel_error: float
    rms_rel_error: float
    data_stretch_range: tuple
    converged: bool = True
    status: str = "converged"
    message: str = "non-negative least squares"

    @property
    def material(self) -> Ogden:
        mu = tuple(m for m in self.mu)
        keep = [k for k, m in enumerate(mu) if m != 0.0]
        return Ogden(tuple(mu[k] for k in keep), tuple(self.alpha[k] for k in keep))

    def to_dict(self):
        return {"law": "ogden", "converged": self.converged, "status": self.status,
                "message": self.message, "mu_Pa": list(self.mu), "alpha": list(self.alpha),
                "G_Pa": self.G, "r2": self.r2, "rms_residual_Pa": self.rms_residual,
                "max_rel_error": self.max_rel_error, "rms_rel_error": self.rms_rel_error,
                "stable_stretch_min": None, "stable_stretch_max": None,
                "data_stretch_min": self.data_stretch_range[0],
                "data_stretch_max": self.data_stretch_range[1],
                "units": {"mu_Pa": "Pa", "G_Pa": "Pa", "rms_residual_Pa": "Pa"}}


def fit_ogden(stretch, stress, alpha=(2.0, 4.0), G=None) -> OgdenFit:
    """Fit mu_p of an Ogden law with exponents ``alpha`` to uniaxial data (stretch, nominal
    stress in Pa), with mu_p alpha_p >= 0 for every term: a law stable for every stretch.
    ``G`` (Pa or a string with units) fixes the initial shear modulus 1/2 sum mu_p alpha_p
    (the first term takes the remainder, which must come out >= 0)."""
    lam, P = _uniaxial_data(stretch, stress)
    al = np.array([float(a) for a in alpha])
    if al.size < 1 or np.any(al == 0) or not np.all(np.isfinite(al)):
        raise MagflexInputError(f"Input alpha must be non-zero exponents; instead received {alpha!r}")
    # P = sum k_p b_p(l), k_p = mu_p alpha_p >= 0, b_p = (l^(a-1) - l^(-a/2-1)) / a
    A = np.stack([(lam ** (a - 1) - lam ** (-a / 2 - 1)) / a for a in al], axis=1)
    if G is None:
        k, _ = nnls(A, P)
    else:
        G = float(to_si(G, "pressure", "G"))
        if not G > 0:
            raise MagflexInputError(f"Input G must be a positive shear modulus; instead received {G!r}")
        k_rest, _ = nnls(A[:, 1:] - A[:, [0]], P - 2 * G * A[:, 0]) if al.size > 1 else (np.zeros(0), 0)
        k = np.concatenate([[2 * G - k_rest.sum()], k_rest])
        if k[0] < 0:
            return OgdenFit(tuple((k / al).tolist()), tuple(al.tolist()), G, float("nan"),
                            float("nan"), float("nan"), float("nan"),
                            (float(lam.min()), float(lam.max())), converged=False,
                            status="not_converged",
                            message=f"no stable fit with G = {G:g} Pa for exponents {al.tolist()}: "
                                    "the first term would need a negative modulus")
    Pf = A @ k
    res = P - Pf
    ss = np.sum((P - P.mean()) ** 2)
    sel = np.abs(P) > 1e-3 * np.abs(P).max()
    rel = np.abs(Pf[sel] / P[sel] - 1.0)
    return OgdenFit(tuple((k / al).tolist()), tuple(al.tolist()), float(0.5 * k.sum()),
                    float(1.0 - np.sum(res ** 2) / ss if ss > 0 else 1.0),
                    float(np.sqrt(np.mean(res ** 2))), float(rel.max()), float(np.sqrt(np.mean(rel ** 2))),
                    (float(lam.min()), float(lam.max())))
