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

Precision and its verification
------------------------------
The FMM's error enters the residual scaled by the interaction field, which is a fraction
of the applied one (6 % on the benchmark's 10 % cloud), and FMM3D beats its nominal
precision on such clouds (relative l2 error of the interaction field 9e-4 at eps 1e-2,
5e-4 at 1e-3, 4e-6 at 4e-4; benchmarks/bench_dipole_largen.py cloud, N = 1e5).  So the
first attempt asks for ``eps = FMM_EPS_RATIO * rtol`` (100 rtol, at most ``FMM_EPS_MAX``,
and out of the ``FMM_EPS_GAP`` where FMM3D gains nothing)
and the Krylov method stops at ``KRYLOV_SHARE * rtol``: the other part of the budget is
the FMM's.  A rule of this kind cannot know a given cloud, so the result is checked
*a posteriori* against direct pair sums (:func:`verify`): the exact field and pair force
at ``SAMPLE_N`` spheres drawn at random (seeded, O(SAMPLE_N * N) work) give

* an estimate of the exact-operator residual ``|S H_loc - v| / |S H_applied|`` (its
  square is an unbiased estimate from the sampled rows, scaled by N / SAMPLE_N), and
* the forces' relative error at those spheres, ``|F_fmm - F_direct| / |F_direct|``
  (root mean square over the sample, total force including the applied gradient).

If either is above its target (``rtol``, ``FORCE_TOL_FACTOR * rtol``) the FMM is rebuilt
at ``eps / FMM_TIGHTEN`` and the solution refined and checked again, up to
``FMM_MAX_TIGHTEN`` times; ``converged`` requires both checks to pass.  The forces get a
looser target because they are bilinear in the moments (a moment error of rtol is already
2 rtol in a force) and FMM3D's Hessians are less accurate than its fields at the same eps.
With fewer than ``SAMPLE_N`` spheres every sphere is checked (exact verification).
The FMM is linear in the sources for a fixed tree, so each Krylov solve sees one fixed
linear operator (symmetric up to eps).
"""
from __future__ import annotations

import numpy as np

#: FMM relative precision of the first attempt per unit rtol: eps = FMM_EPS_RATIO * rtol
FMM_EPS_RATIO = 100.0
#: loosest eps requested: FMM3D at eps 1e-1 errs by 1 % of the interaction field and saves
#: only ~20 % of the time of eps 1e-2 (N = 1e5: 1.2 against 1.45 s a field evaluation)
FMM_EPS_MAX = 1e-2
#: eps from 5e-4 up to 5e-3 buys FMM3D 2.1.0 little over 1e-2 (N = 1e5 cloud: 5e-4 against
#: 9e-4 relative error of the interaction field, at 1.3x the time) and 4e-4 is 100x more
#: accurate (4e-6): requests in [lo, hi) go to lo = 4e-4
FMM_EPS_GAP = (4e-4, 5e-3)
#: smallest eps requested from FMM3D (float64 round-off of the sums sits just below)
FMM_EPS_MIN = 1e-14
#: share of rtol given to the Krylov method; the rest is the FMM's
KRYLOV_SHARE = 0.5
#: eps is divided by this when the sampled check fails, at most FMM_MAX_TIGHTEN times
FMM_TIGHTEN = 10.0
FMM_MAX_TIGHTEN = 3
#: spheres checked against direct sums (O(SAMPLE_N N): 0.3 s at N = 1e5), and the seed
SAMPLE_N = 48
SAMPLE_SEED = 20261222
#: target of the sampled force error per unit rtol
FORCE_TOL_FACTOR = 10.0
#: sampled spheres per block of the direct sums (blocks of 4 x N stay in cache)
_SAMPLE_BLOCK = 4
#: working memory of a whole FMM solve per dipole, bytes, with a margin: FMM3D's tree and
#: expansions plus the solver's O(N) arrays (fmm3dpy 2.1.0, eps 1e-8, 10 % volume fraction:
#: peak RSS of the whole process 311 MB at N = 1e5, 1.9 GB at N = 1e6 during the Krylov
#: iterations, benchmarks/bench_dipole_largen.py)
FMM_BYTES_PER_DIPOLE = 3000


def fmm_eps(rtol: float) -> float:
    """FMM relative precision of the first attempt at ``rtol`` (see the module docstring)."""
    eps = min(max(FMM_EPS_RATIO * float(rtol), FMM_EPS_MIN), FMM_EPS_MAX)
    lo, hi = FMM_EPS_GAP
    return lo if lo <= eps < hi else eps


def sample_indices(N: int) -> np.ndarray:
    """The spheres the sampled check sums directly: all of them up to SAMPLE_N."""
    if N <= SAMPLE_N:
        return np.arange(N)
    return np.sort(np.random.default_rng(SAMPLE_SEED).choice(N, SAMPLE_N, replace=False))


def direct_sums(y, m, sample):
    """Exact field of all other dipoles and pair force ``(m_i . grad) H`` at the spheres
    ``sample`` (scaled units), summed pair by pair from the closed forms (module
    :mod:`magflex.magnetics.dipole` docstring) in float64: the check of the FMM."""
    H = np.empty((len(sample), 3))
    F = np.empty((len(sample), 3))
    yx, yy, yz = y.T
    mx, my, mz = m.T
    for s0 in range(0, len(sample), _SAMPLE_BLOCK):
        idx = sample[s0:s0 + _SAMPLE_BLOCK]
        rx, ry, rz = y[idx, 0:1] - yx, y[idx, 1:2] - yy, y[idx, 2:3] - yz  # (k, N)
        inv2 = rx * rx + ry * ry + rz * rz
        inv2[np.arange(len(idx)), idx] = np.inf  # no self term
        np.reciprocal(inv2, out=inv2)
        inv3 = np.sqrt(inv2)
        inv3 *= inv2
        inv5 = inv3 * inv2
        mi = m[idx]
        rm = rx * mx + ry * my + rz * mz                                  # r . m_j
        rmi = rx * mi[:, 0:1] + ry * mi[:, 1:2] + rz * mi[:, 2:3]         # r . m_i
        w = 3.0 * rm * inv5
        H[s0:s0 + len(idx)] = (np.stack([(w * rx).sum(1), (w * ry).sum(1), (w * rz).sum(1)], 1)
                               - inv3 @ m) / (4.0 * np.pi)
        q = (mi @ m.T - 5.0 * rm * rmi * inv2) * inv5                     # r's coefficient
        F[s0:s0 + len(idx)] = (3.0 / (4.0 * np.pi)) * (
            (rmi * inv5) @ m + (rm * inv5).sum(1)[:, None] * mi
            + np.stack([(q * rx).sum(1), (q * ry).sum(1), (q * rz).sum(1)], 1))
    return H, F


def verify(y, v, sq, h0, g0, Fpair, sample):
    """Sampled check of an FMM solution (scaled units; see the module docstring).

    ``v`` the symmetrised unknowns (3N), ``sq`` the square roots of the polarisabilities
    (3N), ``h0``/``g0`` the applied field and gradient (N, 3)/(N, 3, 3), ``Fpair`` the
    FMM's pair forces (N, 3).  Returns (residual estimate, force error) as floats."""
    N = h0.shape[0]
    s3 = sq.reshape(N, 3)
    m = s3 * v.reshape(N, 3)
    Hs, Fs = direct_sums(y, m, sample)
    r = s3[sample] * (h0[sample] + Hs) - v.reshape(N, 3)[sample]
    b = s3 * h0
    residual = np.sqrt(np.sum(r * r) * N / len(sample)) / max(np.linalg.norm(b), 1e-300)
    F = np.einsum("nij,nj->ni", g0[sample], m[sample]) + Fs
    err = np.linalg.norm(Fpair[sample] - Fs)
    return float(residual), float(err / np.linalg.norm(F) if err > 0 else 0.0)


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

    def __init__(self, y, eps, matvecs=0):
        self.y = np.ascontiguousarray(y, dtype=float)
        self.N = self.y.shape[0]
        self.eps = float(eps)
        self.matvecs = matvecs  # products so far (carried over when eps is tightened)

    def apply(self, m):
        self.matvecs += 1
        return dipole_fields(self.y, m, self.eps)

    def field_and_forces(self, m):
        self.matvecs += 1
        return dipole_fields_and_forces(self.y, m, self.eps)
