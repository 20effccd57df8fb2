"""Hyperelastic laws of the matrix (nearly incompressible, isotropic), SI units (Pa, kg/m^3).

Each law has the initial shear modulus ``G``, Poisson's ratio ``nu`` (bulk modulus ``K``
from G and nu), ``density``, and its incompressible uniaxial response, used by the rod model
and by the fits: the nominal stress ``uniaxial_nominal_stress(l)`` P = dW/dl, its tangent
``uniaxial_tangent(l)``, the energy ``uniaxial_energy(l)`` (per reference volume) along the
path, the stretch range where the tangent is positive (``stable_range()``: a law is
admissible there) and, for laws that soften until their stress returns to zero in
compression, that ``zero_stress_stretch`` (below it the law's energy falls without bound:
a collapse of the law, not material behaviour; models refuse such states).

* :class:`MooneyRivlin`: W = C10 (I1b - 3) + C01 (I2b - 3) + K/2 (J - 1)^2, the paper's law
  (its Eq. (11) with the sign typos corrected).  G = 2 (C10 + C01) (the paper prints C10 +
  C01 = 0.0107 MPa; the correct value is 0.0214 MPa).  With C01 < 0 it is stable only for
  0.787 < l < 1.24 and its stress returns to zero at l = -C01/C10 = 0.653.
* :class:`Ogden`: W = sum_p mu_p / alpha_p (l1b^alpha_p + l2b^alpha_p + l3b^alpha_p - 3)
  + K/2 (J - 1)^2, with l_ib the isochoric principal stretches; G = 1/2 sum mu_p alpha_p.
  With every mu_p alpha_p > 0 it is stable for every stretch (each term is a convex,
  increasing function of the principal stretches' powers).  Even exponents alpha = 2k make
  l1^2k + l2^2k + l3^2k = tr(C^k), so the FEM evaluates them without principal stretches.

Presets (:data:`MATRIX_PRESETS`): ``silicone`` -- the paper's Mooney-Rivlin fit, C10 =
0.0308 MPa, C01 = -0.0201 MPa, nu = 0.49, 1030 kg/m^3; ``silicone-stable`` -- an Ogden law
(alpha = 2, 4) fitted to the paper's uniaxial curve over its tensile range (strain 0-100%)
with the same G (so every small-strain result is the paper law's) and positive moduli (so
it is stable in compression, where the paper never measured and its law collapses); see
:func:`magflex.mechanics.fit.fit_ogden` and the README for how the two laws compare.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..errors import MagflexInputError
from ..units import set_si_field, to_si
from ..validate import fail


class HyperelasticLaw:
    """Base of the matrix laws; see the module docstring."""

    nu: float
    density: float
    name: str

    def _check_common(self):
        """Poisson's ratio and density (a density with units is converted to SI)."""
        set_si_field(self, "density", "density")
        if isinstance(self.nu, bool) or not (0.0 <= float(self.nu) < 0.5):
            fail("nu (Poisson's ratio)", "in [0, 0.5)", self.nu)
        if not self.density > 0:
            fail("density", "a positive density", self.density)

    @property
    def K(self) -> float:
        """Bulk modulus from G and nu (small strain), Pa."""
        return 2.0 * self.G * (1.0 + self.nu) / (3.0 * (1.0 - 2.0 * self.nu))

    def stable_range(self, lo=0.05, hi=20.0):
        """(l_min, l_max): the uniaxial stretches around 1 between which dP/dl > 0
        (None = unbounded on that side)."""
        f = self.uniaxial_tangent
        grid = np.geomspace(lo, hi, 4000)
        ok = f(grid) > 0
        i1 = int(np.argmin(np.abs(grid - 1.0)))
        if not ok[i1]:
            return (1.0, 1.0)
        lmin = lmax = None
        j = i1
        while j > 0 and ok[j - 1]:
            j -= 1
        if j > 0:
            lmin = float(brentq(f, grid[j - 1], grid[j]))
        j = i1
        while j < grid.size - 1 and ok[j + 1]:
            j += 1
        if j < grid.size - 1:
            lmax = float(brentq(f, grid[j], grid[j + 1]))
        return (lmin, lmax)

    @property
    def zero_stress_stretch(self):
        """The compressive stretch where the uniaxial stress returns to zero (None if it
        never does): below it the law collapses."""
        return None

    def describe(self):
        """A hashable description (for caches and signatures)."""
        raise NotImplementedError


@dataclass(frozen=True)
class MooneyRivlin(HyperelasticLaw):
    """Two-parameter Mooney-Rivlin matrix, nearly incompressible (module docstring)."""

    C10: float  # Pa
    C01: float  # Pa
    nu: float = 0.49
    density: float = 1030.0  # kg/m^3
    name: str = "mooney-rivlin"

    def __post_init__(self):
        for name in ("C10", "C01"):
            set_si_field(self, name, "pressure")
        if not (np.isfinite(self.C10) and np.isfinite(self.C01)) or self.C10 + self.C01 <= 0:
            fail("C10 + C01", "positive (initial shear modulus G = 2(C10 + C01) > 0)",
                 (self.C10, self.C01))
        self._check_common()

    @property
    def G(self) -> float:
        return 2.0 * (self.C10 + self.C01)

    def uniaxial_nominal_stress(self, stretch):
        """Incompressible uniaxial nominal stress P(l) = 2(l - l^-2)(C10 + C01/l), Pa."""
        lam = np.asarray(stretch, dtype=float)
        return 2.0 * (lam - lam ** -2) * (self.C10 + self.C01 / lam)

    def uniaxial_tangent(self, stretch):
        """dP/dl = 2 (C10 + 2 C10 l^-3 + 3 C01 l^-4), Pa."""
        lam = np.asarray(stretch, dtype=float)
        return 2.0 * (self.C10 + 2.0 * self.C10 * lam ** -3 + 3.0 * self.C01 * lam ** -4)

    def uniaxial_energy(self, stretch):
        """W(l) = C10 (l^2 + 2/l - 3) + C01 (2 l + l^-2 - 3), J/m^3."""
        lam = np.asarray(stretch, dtype=float)
        return self.C10 * (lam ** 2 + 2 / lam - 3) + self.C01 * (2 * lam + lam ** -2 - 3)

    @property
    def zero_stress_stretch(self):
        return -self.C01 / self.C10 if self.C01 < 0 < self.C10 else None

    def describe(self):
        return ("mooney-rivlin", self.C10, self.C01, self.nu)


@dataclass(frozen=True)
class Ogden(HyperelasticLaw):
    """Ogden matrix, nearly incompressible (module docstring).  ``mu`` (Pa) and ``alpha``
    are sequences of equal length; every mu_p alpha_p must be positive (stable law)."""

    mu: tuple
    alpha: tuple
    nu: float = 0.49
    density: float = 1030.0  # kg/m^3
    name: str = "ogden"

    def __post_init__(self):
        mu, al = np.atleast_1d(self.mu), np.atleast_1d(self.alpha)
        if mu.ndim != 1 or al.ndim != 1 or mu.size != al.size or mu.size == 0:
            fail("Ogden mu, alpha", "two sequences of the same length (at least one term)",
                 (self.mu, self.alpha))
        mu = tuple(float(to_si(m, "pressure", f"mu[{i}]")) for i, m in enumerate(mu))
        try:
            al = tuple(float(a) for a in al)
        except (TypeError, ValueError):
            fail("Ogden alpha", "numbers", self.alpha)
        for i, (m, a) in enumerate(zip(mu, al)):
            if not (np.isfinite(m) and np.isfinite(a)) or a == 0:
                fail(f"Ogden term {i}", "a finite mu and a finite non-zero alpha", (m, a))
            if not m * a > 0:
                fail(f"Ogden term {i} (mu = {m:g} Pa, alpha = {a:g})",
                     "mu * alpha > 0 (each term stable: positive moduli)", m * a)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "alpha", al)
        self._check_common()

    @property
    def G(self) -> float:
        return 0.5 * float(sum(m * a for m, a in zip(self.mu, self.alpha)))

    @property
    def even(self) -> bool:
        """All exponents even integers (the FEM's trace form tr(C^k))."""
        return all(float(a).is_integer() and int(a) % 2 == 0 for a in self.alpha)

    def uniaxial_nominal_stress(self, stretch):
        """P(l) = sum mu_p (l^(alpha_p - 1) - l^(-alpha_p/2 - 1)), Pa."""
        lam = np.asarray(stretch, dtype=float)
        return sum(m * (lam ** (a - 1) - lam ** (-a / 2 - 1)) for m, a in zip(self.mu, self.alpha))

    def uniaxial_tangent(self, stretch):
        lam = np.asarray(stretch, dtype=float)
        return sum(m * ((a - 1) * lam ** (a - 2) + (a / 2 + 1) * lam ** (-a / 2 - 2))
                   for m, a in zip(self.mu, self.alpha))

    def uniaxial_energy(self, stretch):
        """W(l) = sum mu_p / alpha_p (l^alpha_p + 2 l^(-alpha_p/2) - 3), J/m^3."""
        lam = np.asarray(stretch, dtype=float)
        return sum(m / a * (lam ** a + 2 * lam ** (-a / 2) - 3) for m, a in zip(self.mu, self.alpha))

    def describe(self):
        return ("ogden", self.mu, self.alpha, self.nu)


# --- presets ----------------------------------------------------------------------------
# silicone-stable: fit_ogden(paper curve on 400 points of strain 0-100%, alpha = (2, 4),
# G = 0.0214 MPa) -- the test suite refits it and checks these values
SILICONE_STABLE_MU = (2035.24, 9682.38)   # Pa

MATRIX_PRESETS = {
    "silicone": lambda: MooneyRivlin(C10=0.0308e6, C01=-0.0201e6, nu=0.49, density=1030.0,
                                     name="silicone"),
    "silicone-stable": lambda: Ogden(mu=SILICONE_STABLE_MU, alpha=(2.0, 4.0), nu=0.49,
                                     density=1030.0, name="silicone-stable"),
}


def matrix_material(spec, name: str = "matrix.material") -> HyperelasticLaw:
    """A matrix law from a preset name, a dict (``{C10, C01[, nu, density]}`` Mooney-Rivlin
    or ``{mu = [...], alpha = [...][, nu, density]}`` Ogden; quantities as numbers in SI or
    strings with units) or a law object."""
    if isinstance(spec, HyperelasticLaw):
        return spec
    if isinstance(spec, str):
        if spec not in MATRIX_PRESETS:
            fail(name, f"a preset name ({', '.join(sorted(MATRIX_PRESETS))})", spec)
        return MATRIX_PRESETS[spec]()
    if isinstance(spec, dict):
        keys = set(spec)
        common = {"nu", "density"}
        if {"C10", "C01"} <= keys and keys <= {"C10", "C01"} | common:
            return MooneyRivlin(C10=to_si(spec["C10"], "pressure", f"{name}.C10"),
                                C01=to_si(spec["C01"], "pressure", f"{name}.C01"),
                                nu=float(spec.get("nu", 0.49)),
                                density=to_si(spec.get("density", 1030.0), "density", f"{name}.density"))
        if {"mu", "alpha"} <= keys and keys <= {"mu", "alpha"} | common:
            mu = spec["mu"] if isinstance(spec["mu"], (list, tuple)) else [spec["mu"]]
            al = spec["alpha"] if isinstance(spec["alpha"], (list, tuple)) else [spec["alpha"]]
            return Ogden(mu=tuple(to_si(m, "pressure", f"{name}.mu[{i}]") for i, m in enumerate(mu)),
                         alpha=tuple(al), nu=float(spec.get("nu", 0.49)),
                         density=to_si(spec.get("density", 1030.0), "density", f"{name}.density"))
        raise MagflexInputError(
            f"Input {name} must be a table with keys {{C10, C01}} (Mooney-Rivlin) or {{mu, alpha}} "
            f"(Ogden), optionally nu and density; instead received keys {sorted(keys)}")
    fail(name, "a preset name, a table or a HyperelasticLaw", spec)
