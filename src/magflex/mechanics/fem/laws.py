"""Hyperelastic strain-energy densities of the matrix as NGSolve CoefficientFunctions
(non-dimensional: stresses in units of the initial shear modulus G), and principal
stretches for the stability checks."""
from __future__ import annotations

import math

from ...design.hyperelastic import MooneyRivlin, Ogden, matrix_material
from ...validate import fail

#: "auto": the material's own law; "neo-hookean": a Mooney-Rivlin material with C01 = 0 and
#: C10 = C10 + C01 (the same initial shear modulus)
LAWS = ("auto", "mooney-rivlin", "neo-hookean")


def law_constants(material, law="auto"):
    """The effective law of ``material`` (a preset, a dict or a law) for the FEM: checked,
    with the ``law`` variant applied.  Ogden laws need even exponents (tr(C^k) form)."""
    mat = matrix_material(material)
    if law not in LAWS:
        fail("law", f"one of {', '.join(LAWS)}", law)
    if law in ("mooney-rivlin", "neo-hookean") and not isinstance(mat, MooneyRivlin):
        fail("law", f"'auto' for a {type(mat).__name__} material ({law!r} is a Mooney-Rivlin variant)", law)
    if isinstance(mat, MooneyRivlin):
        C10, C01 = float(mat.C10), float(mat.C01)
        if law == "neo-hookean":
            mat = MooneyRivlin(C10 + C01, 0.0, nu=mat.nu, density=mat.density, name=mat.name)
            C10, C01 = mat.C10, mat.C01
        if not C10 > 0:
            fail("C10", "positive (the law must stiffen in tension: C10 > 0)", C10)
    elif isinstance(mat, Ogden):
        if not mat.even:
            fail("Ogden alpha (FEM matrix)", "even integers (2, 4, -2, ...: the FEM evaluates "
                 "l1^2k + l2^2k + l3^2k = tr(C^k))", mat.alpha)
    else:
        fail("material", "a Mooney-Rivlin or Ogden matrix law", type(mat).__name__)
    if not (0.0 <= mat.nu < 0.5):
        fail("nu (Poisson's ratio)", "in [0, 0.5)", mat.nu)
    return mat


def _trace_power(ngs, C, k):
    """tr(C^k) for an integer k != 0 (C^-1 for negative k)."""
    M = C if k > 0 else ngs.Inv(C)
    P = M
    for _ in range(abs(k) - 1):
        P = P * M
    return ngs.Trace(P)


def _ogden_iso(ngs, trace_power, J, law, G):
    """sum_p (mu_p / G) / alpha_p (J^(-alpha_p/3) tr(C^(alpha_p/2)) - 3)."""
    W = 0.0
    for mu, a in zip(law.mu, law.alpha):
        k = int(round(a / 2))
        W = W + (mu / G) / a * (J ** (-a / 3.0) * trace_power(k) - 3.0)
    return W


def energy_density(ngs, gradu, extra, law, k, dim, variant):
    """Non-dimensional (units of the law's G) strain-energy density of the formulation.

    dim 3, variant "mixed": extra = pressure p; "displacement": extra None.
    dim 2, variant "sigma33": extra = lambda3; "incompressible": extra None.
    """
    G = law.G
    ogden = isinstance(law, Ogden)
    c10, c01 = (0.0, 0.0) if ogden else (law.C10 / G, law.C01 / G)
    if dim == 3:
        F = ngs.Id(3) + gradu
        C = F.trans * F
        J = ngs.Det(F)
        if ogden:
            Wiso = _ogden_iso(ngs, lambda kk: _trace_power(ngs, C, kk), J, law, G)
        else:
            I1 = ngs.Trace(C)
            I2 = 0.5 * (I1 * I1 - ngs.Trace(C * C))
            Jm23 = J ** (-2.0 / 3.0)
            Wiso = c10 * (Jm23 * I1 - 3.0) + c01 * (Jm23 * Jm23 * I2 - 3.0)
        if variant == "mixed":
            return Wiso + extra * (J - 1.0) - extra * extra / (2.0 * k)
        return Wiso + 0.5 * k * (J - 1.0) * (J - 1.0)
    F = ngs.Id(2) + gradu
    C = F.trans * F
    d = ngs.Det(F)
    trC = ngs.Trace(C)
    if variant == "incompressible":
        if ogden:   # lambda3 = 1/det F2, J = 1
            return _ogden_iso(ngs, lambda kk: _trace_power(ngs, C, kk) + d ** (-2.0 * kk), 1.0, law, G)
        I1 = trC + 1.0 / (d * d)
        I2 = d * d + trC / (d * d)
        return c10 * (I1 - 3.0) + c01 * (I2 - 3.0)
    l3 = extra
    J = d * l3
    if ogden:
        Wiso = _ogden_iso(ngs, lambda kk: _trace_power(ngs, C, kk) + l3 ** (2.0 * kk), J, law, G)
        return Wiso + 0.5 * k * (J - 1.0) * (J - 1.0)
    I1 = trC + l3 * l3
    I2 = d * d + l3 * l3 * trC
    Jm23 = J ** (-2.0 / 3.0)
    return c10 * (Jm23 * I1 - 3.0) + c01 * (Jm23 * Jm23 * I2 - 3.0) + 0.5 * k * (J - 1.0) * (J - 1.0)


def min_max_eig_cf(ngs, C, dim, l3=None):
    """(smallest, largest) eigenvalue of the symmetric C as CoefficientFunctions."""
    if dim == 2:
        tr = C[0, 0] + C[1, 1]
        disc = ngs.sqrt((C[0, 0] - C[1, 1]) ** 2 + 4.0 * C[0, 1] ** 2 + 1e-300)
        lo, hi = 0.5 * (tr - disc), 0.5 * (tr + disc)
        if l3 is not None:
            l33 = l3 * l3
            lo = ngs.IfPos(lo - l33, l33, lo)
            hi = ngs.IfPos(l33 - hi, l33, hi)
        return lo, hi
    q = (C[0, 0] + C[1, 1] + C[2, 2]) / 3.0
    p1 = C[0, 1] ** 2 + C[0, 2] ** 2 + C[1, 2] ** 2
    p2 = (C[0, 0] - q) ** 2 + (C[1, 1] - q) ** 2 + (C[2, 2] - q) ** 2 + 2.0 * p1
    p = ngs.sqrt(p2 / 6.0) + 1e-150
    B = (C - q * ngs.Id(3)) / p
    r = ngs.Det(B) / 2.0
    r = ngs.IfPos(r - 1.0, 1.0, ngs.IfPos(-1.0 - r, -1.0, r))
    ph = ngs.acos(r) / 3.0
    hi = q + 2.0 * p * ngs.cos(ph)
    lo = q + 2.0 * p * ngs.cos(ph + 2.0 * math.pi / 3.0)
    return lo, hi
