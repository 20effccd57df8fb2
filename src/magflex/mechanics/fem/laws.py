"""Hyperelastic strain-energy densities of the matrix as NGSolve CoefficientFunctions
(non-dimensional: stresses in units of the initial shear modulus G), and principal
stretches for the stability checks."""
from __future__ import annotations

import math

from ...design.materials import MooneyRivlin, matrix_material
from ...validate import fail

LAWS = ("mooney-rivlin", "neo-hookean")


def law_constants(material, law):
    mat = matrix_material(material) if not isinstance(material, MooneyRivlin) else material
    if law not in LAWS:
        fail("law", f"one of {', '.join(LAWS)}", law)
    C10, C01 = float(mat.C10), float(mat.C01)
    if law == "neo-hookean":
        C10, C01 = C10 + C01, 0.0
    if not C10 > 0:
        fail("C10", "positive (the law must stiffen in tension: C10 > 0)", C10)
    if not (C10 + C01 > 0):
        fail("C10 + C01", "positive (initial shear modulus G = 2(C10 + C01) > 0)", (C10, C01))
    if not (0.0 <= mat.nu < 0.5):
        fail("nu (Poisson's ratio)", "in [0, 0.5)", mat.nu)
    return mat, C10, C01


def energy_density(ngs, gradu, extra, c10, c01, k, dim, variant):
    """Non-dimensional (units of G) strain-energy density of the chosen formulation.

    dim 3, variant "mixed": extra = pressure p; "displacement": extra None.
    dim 2, variant "sigma33": extra = lambda3; "incompressible": extra None.
    """
    if dim == 3:
        F = ngs.Id(3) + gradu
        C = F.trans * F
        J = ngs.Det(F)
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
        I1 = trC + 1.0 / (d * d)
        I2 = d * d + trC / (d * d)
        return c10 * (I1 - 3.0) + c01 * (I2 - 3.0)
    l3 = extra
    J = d * l3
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
