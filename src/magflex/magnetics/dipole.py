"""Mutual point dipoles: fast, approximate magnetics for many particles.

Model
-----
Sphere i carries a point moment ``m_i = alpha_i H_loc,i`` at its centre, where

    H_loc,i = H_applied(x_i) + sum_{j != i} H_dip(x_i - x_j; m_j),
    H_dip(r; m) = (3 r_hat (r_hat . m) - m) / (4 pi r^3),
    alpha_i = 4 pi R_i^3 (mu_i - 1)/(mu_i + 2)          (Clausius-Mossotti).

The moments solve the 3N x 3N linear system ``(I - A T) m = A H_applied``.  With
``S = A^(1/2)`` it is symmetrised to ``(I - S T S) v = S H_applied``, ``m = S v``,
which is symmetric positive definite for physical arrangements; conjugate gradients
solve it (GMRES takes over if CG fails, e.g. if the point-dipole model is
indefinite for some extreme cluster).  Non-convergence is reported in the result
(``converged=False``), never raised.

Forces, torques, co-energy
--------------------------
* ``F_i = mu0 (m_i . grad) H_loc`` at x_i: the applied gradient plus the exact
  dipole-dipole force ``3 mu0/(4 pi r^5) [(m_i.r) m_j + (m_j.r) m_i + (m_i.m_j) r
  - 5 (m_i.r)(m_j.r) r / r^2]`` from every other sphere.
* Torque on a sphere about its centre ``mu0 m_i x H_loc,i`` (zero up to round-off for
  isotropic spheres: m is parallel to H_loc).
* Co-energy ``W' = (mu0/2) sum_i m_i . H_applied(x_i)``.  For linear spheres this is
  the exact co-energy of the dipole model, and ``F_i = +dW'/dx_i`` at fixed applied
  field.  For saturating spheres the same expression is evaluated with the converged
  secant permeabilities: it is the co-energy of the equivalent *linear* system with
  those permeabilities frozen, not the true nonlinear co-energy (which would need
  ``mu0 int M dH`` along a field ramp).  Forces are always computed directly, never
  from W'.

Saturating materials
--------------------
Each sphere is treated as uniformly magnetised with the field law of its material:
its interior field h solves ``h + M(h)/3 = |H_loc,i|`` (demagnetising factor 1/3),
which is the secant rule ``H_in = 3 H_loc/(mu_eff + 2)``, ``mu_eff = 1 + M(h)/h``
solved exactly per sphere (safeguarded Newton).  The outer loop alternates linear
solves (warm-started) with this per-sphere update until the largest relative change
of ``mu_eff`` is below ``saturation_rtol``.  Like the multipole solver it ignores
saturation concentrated at the poles of close pairs.

Operators: dense or fast multipole
----------------------------------
``operator="dense"`` evaluates the pair sums in O(N^2) blocks (below): the reference for
small N.  ``operator="fmm"`` evaluates the same sums -- the field of all dipoles at all
centres inside the Krylov iterations, and its Hessian (for the forces) in the final
pass -- with the fast multipole method of FMM3D (``fmm3dpy``; Greengard & Rokhlin) in
O(N) time and memory; see :mod:`magflex.magnetics.dipole_fmm`.  Its default ``rtol`` is
``FMM_DEFAULT_RTOL`` (1e-6).  Its precision is set loose (``eps = 100 rtol``, the Krylov
method taking half of rtol) and every FMM result is checked against direct pair sums at
sampled spheres: an estimate of the exact-operator residual and the forces' error, which
must meet rtol and 10 rtol, or eps is tightened (up to 1000x) and the solution refined.
Saturation, refinement, forces, torques and co-energy are the same code for both.
``operator="auto"`` (default) uses the FMM from N = ``AUTO_FMM_N``, where it becomes the
faster of the two (benchmarks/bench_dipole_largen.py), unless a dense-only option
(``chunk``, ``precision="float32"``, ``near_field``) is given.

Numerics and performance of the dense operator
----------------------------------------------
The dense pair interaction is applied matrix-free in row blocks.  Within a block of
target spheres i the coordinates are shifted to the block centroid c, and
``(x_i - x_j)`` terms are expanded so that the whole block needs ONE matrix product
``W5[block, :] @ C`` with ``W5_ij = 1/r_ij^5`` and 19 source columns C built from
``m_j`` and ``y_j = x_j - c`` (``1/r^3 = r^2/r^5`` is expanded too).  The
``W5`` blocks are computed once and stored (float64 or float32) when they fit in
``memory_limit``; otherwise they are recomputed in every product (memory O(chunk*N)).
Pairs closer than ``near_field`` (in units of the largest radius) are excluded from
W5 and applied exactly in float64 through a sparse 3N x 3N matrix; this removes the
cancellation of the expansion where it is worst and keeps the strong near-field
coupling exact.  Spheres are ordered along a k-d tree so that every block is
spatially compact (small shifted coordinates = little cancellation).

``precision="float32"`` (chosen automatically for N > 4000) stores W5 in float32 and
runs the far field through single-precision BLAS: about twice as fast and half the
memory, with a far-field relative error of ~1e-6.  The linear solve then cannot go
below that level, so the tolerance is floored at ``FLOAT32_TOL_FLOOR`` (noted in the
message).  Use ``precision="float64"`` for tighter tolerances.

The far-field force needs ``1/r^7`` as well: one extra pass forms it block by block
as ``W5/r^2`` (not stored) and contracts it with 40 source columns.
"""
from __future__ import annotations

import re
import sys
import time
import tracemalloc

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from ..errors import MagflexInputError
from ..fields import as_field
from ..units import MU0
from ..validate import fail
from . import dipole_fmm as fmm
from .dipole_fmm import FMM_BYTES_PER_DIPOLE, FMMDipoleOperator, fmm_eps
from .dipole_krylov import linear_solve, observables
from .result import MagneticResult, assembly_torque

OPERATORS = ("auto", "dense", "fmm")
#: N from which operator="auto" uses the FMM.  Whole default solves at 10 % volume
#: fraction, 100 mT (benchmarks/bench_dipole_largen.py --case N OP None, quiet 2 cores,
#: 2026-12-22, the checked FMM of dipole_fmm): dense float32 / FMM 2.6 / 4.9 s at
#: N = 12 000, 4.4 / 4.4 s at 15 000, 8.1 / 5.4 s at 20 000
AUTO_FMM_N = 15000
#: up to this many spheres the default dense operator sums every pair exactly (no far-field
#: expansion) and solves the 3N x 3N system directly (LU) instead of by CG: for the robots'
#: 4-20 spheres the Krylov and expansion overhead (and the memory tracing, skipped here) was
#: most of the solve: 8 spheres 8.1 -> 0.9 ms linear, 17.5 -> 2.0 ms saturating iron; the
#: answer moves by round-off (1e-15 linear, 3e-11 iron: the CG residual).  Measured
#: crossover (saturating iron clouds, benchmarks/bench_dipole_small.py): direct / CG 5.8 /
#: 16.5 ms at N = 64, 19.4 / 20.4 ms at 100, 40.9 / 22.4 ms at 140.  Tuning the dense
#: operator (chunk, precision, near_field) keeps the iterative path
DIRECT_N = 100
#: default rtol with the FMM operator (the float32 dense path's accuracy level)
FMM_DEFAULT_RTOL = 1e-6
#: default memory_limit of the dense operator
DEFAULT_MEMORY = 2 * 10 ** 9
FLOAT32_TOL_FLOOR = 2e-6
#: N above which precision="auto" switches to float32 far-field storage
AUTO_FLOAT32_N = 4000
#: bytes of one working block (rows x N); keeps the elementwise passes in cache
_BLOCK_BYTES = 8 * 2 ** 20
_FOUR_PI = 4.0 * np.pi
_TILE = 1024        # columns per cache tile
_GROUP_ROWS = 2048  # rows sharing one coordinate shift in the float32 products

# symmetric index pairs (alpha <= beta) of the 4-vector h = [1, y] used in the 1/r^7 term
_PAIRS = [(a, b) for a in range(4) for b in range(a, 4)]
_PAIR_INDEX = np.zeros((4, 4), dtype=int)
for _k, (_a, _b) in enumerate(_PAIRS):
    _PAIR_INDEX[_a, _b] = _PAIR_INDEX[_b, _a] = _k
# the y_a y_b entries of the pair list, in the same order
_YY = (np.array([a - 1 for a, b in _PAIRS if a > 0]), np.array([b - 1 for a, b in _PAIRS if a > 0]))


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------
_MEM_UNITS = {"": 1, "b": 1, "kb": 1e3, "mb": 1e6, "gb": 1e9, "tb": 1e12,
              "kib": 2 ** 10, "mib": 2 ** 20, "gib": 2 ** 30, "tib": 2 ** 40}


def parse_memory(value, name: str = "memory_limit") -> int:
    """Bytes from a number or a string such as ``"2 GB"``, ``"512 MiB"``."""
    if isinstance(value, bool):
        fail(name, "a positive number of bytes or a string like '2 GB'", value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        if not np.isfinite(value) or value <= 0:
            fail(name, "a positive number of bytes or a string like '2 GB'", value)
        return int(value)
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", value)
        if m and m.group(2).lower() in _MEM_UNITS and float(m.group(1)) > 0:
            return int(float(m.group(1)) * _MEM_UNITS[m.group(2).lower()])
    fail(name, "a positive number of bytes or a string like '2 GB' (B, kB, MB, GB, MiB, GiB)",
         value)


def _check_particles(particles):
    try:
        pos = np.asarray(particles.positions, dtype=float)
        R = np.asarray(particles.radii, dtype=float)
        mats = tuple(particles.materials)
    except AttributeError:
        fail("particles", "a magflex Particles object (positions, radii, materials)",
             type(particles).__name__)
    n = pos.shape[0] if pos.ndim == 2 else -1
    if pos.ndim != 2 or pos.shape[1] != 3 or n < 1 or R.shape != (n,) or len(mats) != n:
        fail("particles", "N >= 1 positions (N, 3) with N radii and N materials",
             f"positions {pos.shape}, radii {R.shape}, {len(mats)} materials")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(R)) and np.all(R > 0)):
        fail("particles", "finite positions and positive finite radii", "NaN, inf or R <= 0")
    return pos, R, mats


def _check_options(rtol, max_iter, chunk, progress, precision, near_field, saturation_rtol,
                   max_saturation_iter):
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float, np.floating)) or \
            not (0.0 < float(rtol) < 1.0):
        fail("rtol", "a relative tolerance between 0 and 1 (e.g. 1e-10)", rtol)
    for name, v in (("max_iter", max_iter), ("max_saturation_iter", max_saturation_iter)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            fail(name, "a positive integer", v)
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer))
                              or chunk < 1):
        fail("chunk", "None (automatic) or a positive integer number of rows", chunk)
    if progress is not None and not isinstance(progress, bool):
        fail("progress", "None (automatic: only on a terminal), True or False", progress)
    if precision not in ("auto", "float64", "float32"):
        fail("precision", "one of 'auto', 'float64', 'float32'", precision)
    if isinstance(near_field, bool) or not isinstance(near_field, (int, float, np.floating)) \
            or not (np.isfinite(near_field) and near_field >= 0):
        fail("near_field", "a non-negative distance in units of the largest radius", near_field)
    if isinstance(saturation_rtol, bool) or not isinstance(saturation_rtol, (int, float, np.floating)) \
            or not (0.0 < float(saturation_rtol) < 1.0):
        fail("saturation_rtol", "a relative tolerance between 0 and 1", saturation_rtol)


def _check_operator(operator, chunk, precision, near_field):
    if not isinstance(operator, str) or operator not in OPERATORS:
        raise MagflexInputError(f"Input operator must be one of {', '.join(OPERATORS)}; "
                                f"instead received {operator!r}")
    if operator != "fmm":
        return
    # options of the dense operator that the FMM cannot honour: refuse, don't ignore
    if chunk is not None:
        fail("chunk", "None with operator='fmm' (row blocks belong to the dense operator)", chunk)
    if precision not in ("auto", "float64"):
        fail("precision", "'auto' or 'float64' with operator='fmm' (FMM3D works in float64)",
             precision)
    if near_field is not None:
        fail("near_field", "None with operator='fmm' (FMM3D sums neighbouring pairs directly)",
             near_field)


def _dense_settings(N, rtol, chunk, precision, budget):
    """precision, chunk, float32?, store blocks?, target and Krylov tolerances (dense)."""
    if precision == "auto":
        precision = "float64" if N <= AUTO_FLOAT32_N else "float32"
    f32 = precision == "float32"
    item = 4 if f32 else 8
    if chunk is None:
        chunk = int(np.clip(_BLOCK_BYTES // max(N * item, 1), 16, max(N, 16)))
    chunk = int(min(chunk, N))
    # block temporaries (the exact float64 pass holds ~4 blocks) + O(N) arrays
    work = 4 * chunk * N * 8 + 400 * N * 8
    if work > budget:
        raise MagflexInputError(
            f"Input memory_limit must allow at least the working set of {work / 1e6:.3g} MB "
            f"for N = {N} with chunk = {chunk}; instead received {budget / 1e6:.3g} MB "
            f"(lower chunk or raise memory_limit, or use operator='fmm')")
    store = N * N * item + work <= budget
    target = rtol if rtol is not None else (FLOAT32_TOL_FLOOR if f32 else 1e-10)
    krylov_tol = max(target, FLOAT32_TOL_FLOOR) if f32 else target
    return precision, chunk, f32, store, target, krylov_tol


# ---------------------------------------------------------------------------------------
# the pair operator
# ---------------------------------------------------------------------------------------
class DipoleOperator:
    """``T m`` (field of all other dipoles at every centre) and dipole-dipole forces.

    Works in scaled units (lengths in the largest radius) on spheres already in
    k-d-tree order.  ``y`` (N, 3): centres; ``store``: keep the W5 blocks.
    """

    def __init__(self, y, dtype, chunk, near_field, store):
        self.y = np.ascontiguousarray(y, dtype=float)
        N = self.N = self.y.shape[0]
        self.dtype = np.dtype(dtype)
        self.chunk = int(min(max(chunk, 1), N))
        self.starts = list(range(0, N, self.chunk))
        # near pairs (directed, sorted by target), handled exactly in float64
        if N > 1 and near_field > 0:
            pairs = cKDTree(self.y).query_pairs(float(near_field), output_type="ndarray")
        else:
            pairs = np.zeros((0, 2), dtype=int)
        ii = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.intp)
        jj = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.intp)
        order = np.argsort(ii * N + jj, kind="stable")
        self.ii, self.jj = ii[order], jj[order]
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(self.ii, minlength=N))])
        self.all_near = self.ii.size == N * (N - 1)   # no far field left
        self.T_dense = None
        r = self.y[self.ii] - self.y[self.jj]
        d2 = np.einsum("pa,pa->p", r, r)
        self.near_r = r
        self.near_w3 = d2 ** -1.5
        self.near_w5 = self.near_w3 / d2
        self.near_w7 = self.near_w5 / d2
        # exact 3x3 pair tensors (3 r r^T / r^5 - I / r^3) / 4 pi as a block-sparse matrix
        T = r[:, :, None] * r[:, None, :]
        T *= (3.0 / _FOUR_PI) * self.near_w5[:, None, None]
        k = np.arange(3)
        T[:, k, k] -= (self.near_w3 / _FOUR_PI)[:, None]
        self.T_near = sparse.bsr_array((T, self.jj, self.indptr), shape=(3 * N, 3 * N),
                                       blocksize=(3, 3))
        # shift groups: rows sharing one coordinate origin (their centroid)
        g = max(self.chunk, (_GROUP_ROWS // self.chunk) * self.chunk)
        self.group_of = [s // g for s in self.starts]
        self.shifts = [self.y[k * g:(k + 1) * g].mean(axis=0)
                       for k in range(self.group_of[-1] + 1)]
        self.blocks = None
        if store and N > 1 and not self.all_near:
            self.blocks = [self._w5_block(s, self.y - self.shifts[self.group_of[b]], self.dtype)
                           for b, s in enumerate(self.starts)]
        self.matvecs = 0

    @property
    def n_near_pairs(self) -> int:
        return int(self.ii.size // 2)

    @property
    def stored_bytes(self) -> int:
        return 0 if self.blocks is None else int(sum(b.nbytes for b in self.blocks))

    # -- W5 = 1/r^5 rows (near pairs and self zeroed) ----------------------------------
    @staticmethod
    def _r2_factors(yi, y, dt):
        """A (n, 5), B (5, N) with A @ B = squared distances between yi and y."""
        A = np.empty((yi.shape[0], 5), dtype=dt)
        A[:, :3] = yi
        A[:, 3] = np.einsum("ia,ia->i", yi, yi)
        A[:, 4] = 1.0
        B = np.empty((5, y.shape[0]), dtype=dt)
        B[:3] = -2.0 * y.T
        B[3] = 1.0
        B[4] = np.einsum("ia,ia->i", y, y)
        return A, B

    def _w5_block(self, s, y, dt):
        """Rows s:e of W5 in dtype ``dt``, tile by tile (tiles stay in cache).  r^2 comes
        from a float64 GEMM, so float32 entries carry only a few float32 roundings."""
        e = min(s + self.chunk, self.N)
        A, B = self._r2_factors(y[s:e], y, np.float64)
        W = np.empty((e - s, self.N), dtype=dt)
        for k0 in range(0, self.N, _TILE):
            k1 = min(k0 + _TILE, self.N)
            r2 = (A @ B[:, k0:k1]).astype(dt, copy=False)  # float64 GEMM: no cancellation
            self._fix_self(r2, s, e, k0, k1)
            w = np.sqrt(r2)
            w *= r2
            w *= r2
            np.reciprocal(w, out=W[:, k0:k1])
        d = np.arange(s, e)
        W[d - s, d] = 0.0
        p0, p1 = self.indptr[s], self.indptr[e]
        W[self.ii[p0:p1] - s, self.jj[p0:p1]] = 0.0
        return W

    @staticmethod
    def _fix_self(r2, s, e, k0, k1):
        """Self entries of a (rows s:e, cols k0:k1) tile: distance 1 (W5 is zeroed there)."""
        lo, hi = max(s, k0), min(e, k1)
        if lo < hi:
            d = np.arange(lo, hi)
            r2[d - s, d - k0] = 1.0

    @staticmethod
    def _cols19(y, m, dt):
        """Source columns [m, y.m, y_a m_b, y_a (y.m), |y|^2 m] of the expanded field."""
        N = y.shape[0]
        sdot = np.einsum("ja,ja->j", y, m)
        C = np.empty((N, 19), dtype=dt)
        C[:, 0:3] = m
        C[:, 3] = sdot
        C[:, 4:13] = (y[:, :, None] * m[:, None, :]).reshape(N, 9)
        C[:, 13:16] = y * sdot[:, None]
        C[:, 16:19] = m * np.einsum("ja,ja->j", y, y)[:, None]
        return C, sdot

    @staticmethod
    def _combine_field(G, yi):
        """Field at targets yi from the 19 contracted columns G (rows, 19)."""
        P, S, Q, U, V = G[:, 0:3], G[:, 3], G[:, 4:13].reshape(-1, 3, 3), G[:, 13:16], G[:, 16:19]
        yP = np.einsum("ib,ib->i", yi, P)
        yQ = np.einsum("ib,iab->ia", yi, Q)    # sum_b y_ib Q_ab
        Qy = np.einsum("ic,ica->ia", yi, Q)    # sum_c y_ic Q_ca
        first = yi * (yP - S)[:, None] - yQ + U                        # sum w5 r (r.m_j)
        second = np.einsum("ia,ia->i", yi, yi)[:, None] * P - 2.0 * Qy + V  # sum w3 m_j
        return (3.0 * first - second) / _FOUR_PI

    # -- products ----------------------------------------------------------------------
    def apply(self, m):
        """(N, 3) field at each centre from all the other dipoles (scaled units), in the
        storage precision (float32 BLAS for float32 operators)."""
        self.matvecs += 1
        H = (self.T_near @ m.ravel()).reshape(self.N, 3)
        if self.N == 1 or self.all_near:
            return H
        C, grp = None, -1
        for b, s in enumerate(self.starts):
            e = min(s + self.chunk, self.N)
            if self.group_of[b] != grp:
                grp = self.group_of[b]
                y = self.y - self.shifts[grp]
                C, _ = self._cols19(y, m, self.dtype)
            W = self.blocks[b] if self.blocks is not None else self._w5_block(s, y, self.dtype)
            H[s:e] += self._combine_field((W @ C).astype(float), y[s:e])
        return H

    def field_and_forces(self, m):
        """(T m, F_pair) in float64 arithmetic, F_pair the dipole-dipole force on each
        sphere (scaled units).  Stored float32 W5 tiles are converted to float64 (their
        rounding is a ~1e-7 relative perturbation of each pair, harmless); all sums run
        in float64, so the cancellations of the expansion do not hurt."""
        self.matvecs += 1
        N = self.N
        H = (self.T_near @ m.ravel()).reshape(N, 3)
        F = self._near_forces(m)
        if N == 1 or self.all_near:
            return H, F
        y = self.y  # centred coordinates: float64 tolerates the global origin
        C19, sdot = self._cols19(y, m, np.float64)
        hh = np.empty((N, 10))                          # h_x h_y for h = [1, y_j]
        hh[:, 0] = 1.0
        hh[:, 1:4] = y
        hh[:, 4:] = y[:, _YY[0]] * y[:, _YY[1]]
        f = np.concatenate([m, sdot[:, None]], axis=1)  # [m_j, s_j]
        C40T = np.ascontiguousarray((hh[:, :, None] * f[:, None, :]).reshape(N, 40).T)
        C19T = np.ascontiguousarray(C19.T)
        for b, s in enumerate(self.starts):
            e = min(s + self.chunk, N)
            if self.blocks is not None:
                Wb = self.blocks[b]
            else:
                Wb = self._w5_block(s, y, np.float64)
            A, B = self._r2_factors(y[s:e], y, np.float64)
            G19 = np.zeros((19, e - s))
            G40 = np.zeros((40, e - s))
            for k0 in range(0, N, _TILE):
                k1 = min(k0 + _TILE, N)
                W5 = np.array(Wb[:, k0:k1], dtype=np.float64)
                r2 = A @ B[:, k0:k1]
                self._fix_self(r2, s, e, k0, k1)
                W7 = np.divide(W5, r2, out=r2)
                G19 += C19T[:, k0:k1] @ W5.T
                G40 += C40T[:, k0:k1] @ W7.T
            G19, G40 = G19.T, G40.T
            yi, mi = y[s:e], m[s:e]
            H[s:e] += self._combine_field(G19, yi)
            P, S, Q = G19[:, 0:3], G19[:, 3], G19[:, 4:13].reshape(-1, 3, 3)
            yP = np.einsum("ib,ib->i", yi, P)
            p = np.einsum("ia,ia->i", yi, mi)
            termA = mi * (yP - S)[:, None]                               # m_i (r.m_j)
            termB = yi * np.einsum("ib,ib->i", mi, P)[:, None] \
                - np.einsum("ib,iab->ia", mi, Q)                         # r (m_i.m_j)
            termC = p[:, None] * P - np.einsum("ic,ica->ia", mi, Q)      # m_j (r.m_i)
            ZW = G40.reshape(-1, 10, 4)[:, _PAIR_INDEX, :]               # (rows, 4, 4, 4)
            kv = np.concatenate([p[:, None], -mi], axis=1)          # r.m_i = kv . [1, y_j]
            gv = np.concatenate([yi, -np.ones((e - s, 1))], axis=1)  # r.m_j = gv . [m_j, s_j]
            Phi = np.einsum("iy,iz,ixyz->ix", kv, gv, ZW)            # r_a = y_ia - y_ja
            D = yi * Phi[:, :1] - Phi[:, 1:]
            F[s:e] += (3.0 * (termA + termB + termC) - 15.0 * D) / _FOUR_PI
        return H, F

    def _near_forces(self, m):
        F = np.zeros((self.N, 3))
        if self.ii.size == 0:
            return F
        r = self.near_r
        mi, mj = m[self.ii], m[self.jj]
        ri = np.einsum("pa,pa->p", mi, r)
        rj = np.einsum("pa,pa->p", mj, r)
        mm = np.einsum("pa,pa->p", mi, mj)
        w7 = self.near_w7
        f = (3.0 / _FOUR_PI) * (self.near_w5[:, None] * (ri[:, None] * mj + rj[:, None] * mi
                                                         + mm[:, None] * r)
                                - 5.0 * (w7 * ri * rj)[:, None] * r)
        for a in range(3):
            F[:, a] = np.bincount(self.ii, weights=f[:, a], minlength=self.N)
        return F


# ---------------------------------------------------------------------------------------
# saturation
# ---------------------------------------------------------------------------------------
def interior_field(material, H_loc):
    """h solving h + M(h)/3 = H_loc (>= 0) for a uniformly magnetised sphere (the
    material's closed form where it has one, ``sphere_interior_field``; else a safeguarded
    Newton iteration)."""
    if hasattr(material, "sphere_interior_field"):
        return material.sphere_interior_field(H_loc)
    Hl = np.asarray(H_loc, dtype=float)
    lo, hi = np.zeros_like(Hl), Hl.copy()
    h = 3.0 * Hl / (material.mu_r_initial + 2.0)
    for _ in range(100):
        f = h + material.M(h) / 3.0 - Hl
        lo = np.where(f < 0, h, lo)
        hi = np.where(f >= 0, h, hi)
        step = f / (1.0 + material.dM_dH(h) / 3.0)
        hn = h - step
        bad = ~((hn > lo) & (hn < hi))
        hn = np.where(bad, 0.5 * (lo + hi), hn)
        done = np.abs(hn - h) <= 1e-14 * np.maximum(Hl, 1e-300)
        h = hn
        if np.all(done):
            break
    return h


def _effective_mu(mats, groups, Hloc_mag):
    mu = np.empty(Hloc_mag.size)
    for mat, idx in groups:
        if mat.linear:
            mu[idx] = mat.mu_r_initial
        else:
            h = interior_field(mat, Hloc_mag[idx])
            mu[idx] = np.asarray(mat.mu_secant(h), dtype=float)
    return mu


# ---------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------
def solve(particles, field, rtol: float | None = None, max_iter: int = 500,
          chunk: int | None = None, memory_limit=None, progress: bool | None = None,
          precision: str = "auto", near_field: float | None = None, max_refine: int = 5,
          saturation_rtol: float = 1e-6, max_saturation_iter: int = 100,
          operator: str = "auto", stiffness=False) -> MagneticResult:
    """Self-consistent mutual point dipoles; see the module docstring.

    Parameters
    ----------
    rtol : target relative residual ``|S H_loc - v| / |S H_applied|`` of the symmetrised
        system (equal to ``|m - alpha H_loc| / |alpha H_applied|`` for equal spheres).
        Default 1e-10 with the dense float64 operator, ``FLOAT32_TOL_FLOOR`` (2e-6) with
        float32, ``FMM_DEFAULT_RTOL`` (1e-6) with the FMM.  Whenever the true residual
        after the Krylov solve is above ``rtol`` -- the recurrence residual drifts from it,
        and a float32 far field limits it -- the solution is refined against the true
        residual (iterative refinement, up to ``max_refine`` rounds).  ``converged`` means
        the reported residual (float64 dense, or of the FMM operator) is <= ``rtol``; with
        the FMM also that the sampled check against direct sums (``info["sampled_residual"]``,
        ``info["sampled_force_error"]``) meets rtol and ``FORCE_TOL_FACTOR`` rtol.
    max_iter : Krylov iteration limit per linear solve.
    operator : how the pair sums are evaluated: "dense" (O(N^2) matrix-free blocks, the
        reference), "fmm" (fast multipole method, O(N) time and memory, see
        :mod:`magflex.magnetics.dipole_fmm`) or "auto" (FMM from N = ``AUTO_FMM_N`` unless
        ``chunk``, ``precision="float32"`` or ``near_field`` is given).
    chunk : dense only: rows per block of the pair operator (default: blocks of ~8 MB).
    memory_limit : dense: budget for stored far-field blocks plus temporaries (default
        "2 GB"; blocks that do not fit are recomputed in every product, memory
        O(chunk N)).  FMM: when given, an upper bound checked against the FMM's estimated
        working set (``FMM_BYTES_PER_DIPOLE`` per sphere); by default unchecked.
    progress : tqdm bar over Krylov iterations; None = only when stderr is a terminal
        and N >= 2000.
    precision : "auto" (dense: float64 up to N = 4000, float32 above), "float64",
        "float32" (dense only; the FMM works in float64).
    near_field : dense only: centre distance, in units of the largest radius, below which
        pairs are applied exactly in float64 (sparse) instead of through the expanded far
        field (default 8).  The FMM sums neighbouring pairs directly by itself.
    saturation_rtol, max_saturation_iter : effective-permeability fixed point.
    stiffness : True adds the exact magnetic stiffness dF_i/dx_k of the model (3N x 3N,
        N/m, saturation included) as ``result.stiffness``; a sequence of flat indices
        3k + c keeps only those columns (the others are zero).  Dense: up to
        ``dipole_stiffness.MAX_N`` spheres (:mod:`magflex.magnetics.dipole_stiffness`).
    """
    t0 = time.perf_counter()
    pos, R, mats = _check_particles(particles)
    field = as_field(field)
    _check_options(1e-10 if rtol is None else rtol, max_iter, chunk, progress, precision,
                   8.0 if near_field is None else near_field, saturation_rtol,
                   max_saturation_iter)
    _check_operator(operator, chunk, precision, near_field)
    tuned = chunk is not None or precision == "float32" or near_field is not None
    # few spheres, untuned dense operator: every pair exact, a direct solve (see DIRECT_N)
    direct = operator in ("auto", "dense") and not tuned and pos.shape[0] <= DIRECT_N
    if operator == "auto" and tuned:
        operator = "dense"  # the caller tuned the dense operator
    if isinstance(max_refine, bool) or not isinstance(max_refine, (int, np.integer)) \
            or max_refine < 0:
        fail("max_refine", "a non-negative integer", max_refine)
    budget = None if memory_limit is None else parse_memory(memory_limit)
    # peak memory by tracemalloc, except on the direct path: tracing every allocation made
    # an 8-sphere solve 3x slower (10 -> 3 ms); there the dense system's size is reported
    own_trace = not direct and not tracemalloc.is_tracing()
    if own_trace:
        tracemalloc.start()
    mem0 = tracemalloc.get_traced_memory()[0] if not direct else None
    try:
        res = _solve(pos, R, mats, field, None if rtol is None else float(rtol), int(max_iter),
                     chunk, budget, progress, precision,
                     np.inf if direct else 8.0 if near_field is None else float(near_field),
                     int(max_refine),
                     float(saturation_rtol), int(max_saturation_iter), operator, t0, mem0)
    finally:
        if own_trace:
            tracemalloc.stop()
    if stiffness is not False and stiffness is not None:
        from .dipole_stiffness import stiffness as dipole_stiffness

        K = dipole_stiffness(pos, R, mats, field, res.moments)
        if stiffness is not True:
            want = np.zeros(K.shape[1], bool)
            want[np.asarray(stiffness, int)] = True
            K[:, ~want] = 0.0
        res.stiffness = K
    return res


def _solve(pos, R, mats, field, rtol, max_iter, chunk, budget, progress, precision, near_field,
           max_refine, saturation_rtol, max_saturation_iter, operator, t0, mem0):
    N = pos.shape[0]
    if operator == "auto":
        operator = "fmm" if N >= AUTO_FMM_N else "dense"
    H0 = np.asarray(field.H(pos), dtype=float).reshape(N, 3)
    G0 = np.asarray(field.grad_H(pos), dtype=float).reshape(N, 3, 3)
    Hs = float(np.max(np.linalg.norm(H0, axis=1)))
    centroid = pos.mean(axis=0)
    if Hs == 0.0:  # point dipoles see no field at their centres: nothing is magnetised
        z = np.zeros((N, 3))
        return MagneticResult("dipole", z, z.copy(), z.copy(), np.zeros(3), centroid, 0.0,
                              True, "zero applied field at the particle centres", degree=None,
                              info={"time_s": time.perf_counter() - t0, "operator": operator,
                                    "peak_memory_bytes": 0})
    R0 = float(R.max())

    if operator == "fmm":
        precision, chunk, f32 = "float64", None, False
        target = rtol if rtol is not None else FMM_DEFAULT_RTOL
        krylov_tol = fmm.KRYLOV_SHARE * target
        eps = fmm_eps(target)
        work = FMM_BYTES_PER_DIPOLE * N
        if budget is not None and work > budget:
            raise MagflexInputError(
                f"Input memory_limit must allow the FMM working set of ~{work / 1e6:.3g} MB "
                f"for N = {N}; instead received {budget / 1e6:.3g} MB")
    else:
        precision, chunk, f32, store, target, krylov_tol = _dense_settings(
            N, rtol, chunk, precision, DEFAULT_MEMORY if budget is None else budget)

    # -- geometry in k-d-tree order, scaled units -------------------------------------------
    y_unsorted = (pos - centroid) / R0
    perm = np.asarray(cKDTree(y_unsorted, leafsize=8).indices if N > 1 else [0], dtype=np.intp)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(N)
    y = y_unsorted[perm]
    h0 = H0[perm] / Hs
    g0 = G0[perm] * (R0 / Hs)
    rho = R[perm] / R0
    mats_s = [mats[k] for k in perm]
    groups_d: dict[int, tuple] = {}  # spheres by material (vectorised saturation update)
    for k, mat in enumerate(mats_s):
        groups_d.setdefault(id(mat), (mat, []))[1].append(k)
    groups = [(mat, np.asarray(idx)) for mat, idx in groups_d.values()]
    linear = all(mat.linear for mat, _ in groups)

    t_setup = time.perf_counter()
    if operator == "fmm":
        op = FMMDipoleOperator(y, eps)
    else:
        op = DipoleOperator(y, np.float32 if f32 else np.float64, chunk, near_field, store)
    t_setup = time.perf_counter() - t_setup

    show = progress if progress is not None else (sys.stderr.isatty() and N >= 2000)
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=max_iter, desc=f"dipole solve N={N}", unit="it", leave=False)

    # -- effective permeability fixed point around the linear solve -----------------------
    mu = _effective_mu(mats_s, groups, np.linalg.norm(h0, axis=1) * Hs)
    v = None
    total_its, sat_its, refinements = 0, 0, 0
    lin_ok, sat_ok = True, True
    sat_change = 0.0
    t_solve = time.perf_counter()
    while True:
        sq = np.repeat(np.sqrt(_FOUR_PI * rho ** 3 * (mu - 1.0) / (mu + 2.0)), 3)
        b = sq * h0.ravel()
        v, its, lin_ok, solver_used = linear_solve(op, sq, b, v, krylov_tol, max_iter, bar,
                                                   DIRECT_N)
        total_its += its
        if linear:
            break
        Hl = h0 + op.apply((sq * v).reshape(N, 3))
        mu_new = _effective_mu(mats_s, groups, np.linalg.norm(Hl, axis=1) * Hs)
        sat_its += 1
        sat_change = float(np.max(np.abs(mu_new - mu) / mu))
        if sat_change < saturation_rtol:  # keep mu: the moments v belong to it
            break
        if sat_its >= max_saturation_iter:
            sat_ok = False
            break
        mu = mu_new
    t_solve = time.perf_counter() - t_solve

    # -- observables: one float64 field + force pass (and refinement for float32) ---------
    t_force = time.perf_counter()
    bn = max(float(np.linalg.norm(b)), 1e-300)
    v, Tm, Fpair, residual, its, refinements = observables(op, sq, h0, v, bn, target,
                                                           max_refine, max_iter, bar, DIRECT_N)
    total_its += its
    check = None
    if operator == "fmm":  # the FMM checked against direct sums at sampled spheres
        sample, tightenings = fmm.sample_indices(N), 0
        check = fmm.verify(y, v, sq, h0, g0, Fpair, sample)
        while not _fmm_check_ok(check, target) and tightenings < fmm.FMM_MAX_TIGHTEN \
                and eps > fmm.FMM_EPS_MIN:
            eps = max(eps / fmm.FMM_TIGHTEN, fmm.FMM_EPS_MIN)
            op, tightenings = FMMDipoleOperator(y, eps, op.matvecs), tightenings + 1
            v, Tm, Fpair, residual, its, r2 = observables(op, sq, h0, v, bn, target,
                                                          max_refine, max_iter, bar, DIRECT_N)
            total_its, refinements = total_its + its, refinements + r2
            check = fmm.verify(y, v, sq, h0, g0, Fpair, sample)
    if bar is not None:
        bar.close()
    m = (sq * v).reshape(N, 3)
    Hloc = h0 + Tm
    force_si, torque_si = MU0 * Hs ** 2 * R0 ** 2, MU0 * Hs ** 2 * R0 ** 3
    Fext = np.einsum("nij,nj->ni", g0, m)
    if operator == "fmm":
        # the pair forces sum to zero (Newton's third law); the FMM's error in their sum
        # is removed (a shift by that error / N: far below its error per sphere)
        Fpair = Fpair - Fpair.mean(axis=0)
    F = (Fext + Fpair) * force_si
    Tq = np.cross(m, Hloc) * torque_si
    m_si = m * (Hs * R0 ** 3)
    W = 0.5 * MU0 * float(np.sum(m_si * (h0 * Hs)))
    t_force = time.perf_counter() - t_force

    m_si, F, Tq = m_si[inv], F[inv], Tq[inv]  # back to the caller's order
    if operator == "fmm":
        # the internal forces and couples exert no net torque (the pair energy is invariant
        # under a joint rotation of centres and moments), so the assembly torque is the
        # applied field's: sum r x (m . grad) H0 + m x H0 (equal to the dense path's
        # sum r x F + m x H_loc to round-off), free of the FMM's error in the pair terms
        torque, c = assembly_torque(pos, Fext[inv] * force_si, np.cross(m, h0)[inv] * torque_si)
    else:
        torque, c = assembly_torque(pos, F, Tq)

    lin_conv = residual <= target
    checked = check is None or _fmm_check_ok(check, target)
    converged = bool(lin_conv and sat_ok and checked)
    parts = [(f"converged: relative residual {residual:.2e} (target {target:g})"
              if lin_conv else
              f"not converged: relative residual {residual:.2e} > target {target:g} "
              f"(max_iter={max_iter}{', max_refine=%d' % max_refine if f32 else ''})")
             + f" after {total_its} Krylov iterations"
             + (f" and {refinements} float64 refinements" if refinements else "")]
    if not linear:
        parts.append(f"{sat_its} saturation iterations, last permeability change "
                     f"{sat_change:.2e}" + ("" if sat_ok else
                                          f" > saturation_rtol {saturation_rtol:g} (not converged)"))
    if f32:
        parts.append("float32 far field in the Krylov iterations, float64 observables")
    if operator == "fmm":
        parts.append(f"FMM operator (FMM3D, relative precision {eps:.1e}"
                     + (f" after {tightenings} tightenings" if tightenings else "") + ")")
        parts.append(f"checked against direct sums at {len(sample)} spheres: residual "
                     f"{check[0]:.2e}, force error {check[1]:.2e} (targets {target:g}, "
                     f"{fmm.FORCE_TOL_FACTOR * target:g})" + ("" if checked else " (not converged)"))
    if mem0 is None:      # direct path: the pair matrix, the system and its LU
        peak, mem0 = 3 * (3 * N) ** 2 * 8, 0
    else:
        peak = tracemalloc.get_traced_memory()[1]
    info = {"time_s": time.perf_counter() - t0, "peak_memory_bytes": int(max(peak - mem0, 0)),
            "setup_s": t_setup, "solve_s": t_solve, "observables_s": t_force,
            "precision": precision, "stored_blocks": op.blocks is not None,
            "stored_bytes": op.stored_bytes, "chunk": chunk, "near_pairs": op.n_near_pairs,
            "near_field": None if operator == "fmm" or op.all_near else near_field,
            "operator": operator, "fmm_eps": eps if operator == "fmm" else None,
            "sampled_residual": None if check is None else check[0],
            "sampled_force_error": None if check is None else check[1],
            "fmm_tightenings": tightenings if operator == "fmm" else None,
            "products": op.matvecs, "solver": solver_used,
            "refinements": refinements, "saturation_iterations": sat_its, "target_tol": target}
    if not linear:
        info["mu_effective"] = mu[inv]
    return MagneticResult("dipole", m_si, F, Tq, torque, c, W, converged, "; ".join(parts),
                          degree=None, residual=residual, error_estimate=None,
                          iterations=total_its, info=info)


def _fmm_check_ok(check, target) -> bool:
    return check[0] <= target and check[1] <= fmm.FORCE_TOL_FACTOR * target
