"""Fast multipole operator of the mutual point-dipole solver (``operator="fmm"``).

Contract
--------
In the scaled units of :mod:`magflex.magnetics.dipole` (lengths in the largest radius,
fields in the largest applied field, moments in that field times the radius cubed) and
for N dipoles ``m`` (N, 3) at centres ``y`` (N, 3):

* :func:`dipole_fields` returns the field of all the *other* dipoles at each centre,
  ``H_i = sum_{j != i} (3 r_hat (r_hat . m_j) - m_j) / (4 pi r^3)``, ``r = y_i - y_j``;
* :func:`dipole_fields_and_forces` returns that field and the pair force on each dipole
  ``F_i = (m_i . grad) H`` at ``y_i`` (times mu0 H^2 R^2 in SI, as in the dense operator).

Both are the same sums the dense operator evaluates, in O(N) time and memory instead of
O(N^2) time.

Method
------
The field of a point dipole is ``H = -grad phi`` with the scalar potential
``phi(x) = sum_j m_j . (x - x_j) / (4 pi |x - x_j|^3)``: the Laplace potential of
dipole sources of strength ``m_j``.  ``fmm3dpy.lfmm3d`` (Flatiron FMM3D; the adaptive
fast multipole method of Greengard & Rokhlin, J. Comput. Phys. 73 (1987) 325, in the
form of Cheng, Greengard & Rokhlin, J. Comput. Phys. 155 (1999) 468) evaluates phi, its
gradient and its Hessian at the sources with the self term dropped; then
``H_i = -grad phi`` and, the field being curl free (Hessian symmetric),
``F_i = -Hess(phi)(y_i) m_i``.

FMM3D sums pairs in neighbouring leaf boxes directly in float64 and all others through
multipole/local expansions truncated for a requested relative precision ``eps``.  So
close pairs -- the strong, exact-in-the-dense-path near field -- are exact up to
round-off here too, and no separate near-pair correction is needed: the dense path's
``near_field`` exists only to avoid cancellation in its own expanded far sum.

Precision
---------
``eps = FMM_EPS_RATIO * rtol`` (floored at ``FMM_EPS_MIN``): the operator error is kept
two orders below the Krylov tolerance, so the residual the solver reports, which is
evaluated with this operator, differs from the exact-operator residual by much less than
rtol.  The FMM is linear in the sources for a fixed tree, so the Krylov method sees one
fixed linear operator (symmetric up to eps).
"""
from __future__ import annotations

import numpy as np

#: FMM relative precision per unit Krylov tolerance: eps = FMM_EPS_RATIO * rtol
FMM_EPS_RATIO = 1e-2
#: smallest eps requested from FMM3D (float64 round-off of the sums sits just below)
FMM_EPS_MIN = 1e-14
#: working memory of a whole FMM solve per dipole, bytes, with a margin: FMM3D's tree and
#: expansions plus the solver's O(N) arrays (fmm3dpy 2.1.0, eps 1e-8, 10 % volume fraction:
#: peak RSS of the whole process 311 MB at N = 1e5, 1.9 GB at N = 1e6 during the Krylov
#: iterations, benchmarks/bench_dipole_largen.py)
FMM_BYTES_PER_DIPOLE = 3000


def fmm_eps(rtol: float) -> float:
    """FMM relative precision for a Krylov tolerance ``rtol`` (see the module docstring)."""
    return max(FMM_EPS_RATIO * float(rtol), FMM_EPS_MIN)


def _lfmm(y, m, eps, pg):
    import fmm3dpy  # core dependency, imported on first use (it loads a Fortran library)

    return fmm3dpy.lfmm3d(eps=eps, sources=np.ascontiguousarray(y.T, dtype=float),
                          dipvec=np.ascontiguousarray(m.T, dtype=float), pg=pg)


def dipole_fields(y, m, eps):
    """(N, 3) field of all other dipoles at each centre (scaled units), FMM precision eps."""
    if y.shape[0] < 2:
        return np.zeros_like(m, dtype=float)
    return -_lfmm(y, m, eps, 2).grad.T


def dipole_fields_and_forces(y, m, eps):
    """(H, F): field of the other dipoles and pair force ``(m_i . grad) H`` at each centre."""
    if y.shape[0] < 2:
        z = np.zeros_like(m, dtype=float)
        return z, z.copy()
    out = _lfmm(y, m, eps, 3)
    hxx, hyy, hzz, hxy, hxz, hyz = out.hess  # FMM3D's order of the 6 Hessian entries
    mx, my, mz = m.T
    F = -np.stack([hxx * mx + hxy * my + hxz * mz,
                   hxy * mx + hyy * my + hyz * mz,
                   hxz * mx + hyz * my + hzz * mz], axis=1)
    return -out.grad.T, F


class FMMDipoleOperator:
    """The dense operator's interface (``apply``, ``field_and_forces``, counters) over FMM3D."""

    blocks = None
    stored_bytes = 0
    n_near_pairs = 0  # no separate near-pair list: FMM3D sums neighbour boxes directly

    def __init__(self, y, eps):
        self.y = np.ascontiguousarray(y, dtype=float)
        self.N = self.y.shape[0]
        self.eps = float(eps)
        self.matvecs = 0

    def apply(self, m):
        self.matvecs += 1
        return dipole_fields(self.y, m, self.eps)

    def field_and_forces(self, m):
        self.matvecs += 1
        return dipole_fields_and_forces(self.y, m, self.eps)
