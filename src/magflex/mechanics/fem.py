"""Finite-strain hyperelastic FEM of the matrix (NGSolve), condensed onto the particles'
rigid-body degrees of freedom.

Model
-----
The matrix is a nearly incompressible Mooney-Rivlin (or neo-Hookean) solid,
W = C10 (I1b - 3) + C01 (I2b - 3) + K/2 (J - 1)^2, I1b = J^-2/3 I1, I2b = J^-4/3 I2.
The iron spheres (~1e7 times stiffer) are rigid bodies: each sphere is a hole in the mesh
whose surface follows the rigid motion u = U + (Q - I)(X - X_c) prescribed by the
generalized coordinates q (Dirichlet data).  The matrix equilibrium for given q is solved
by Newton's method (NGSolve symbolic energy ``Variation`` with automatic linearisation),
and the model returns the condensed quantities the coupled solver needs:

* ``f_int(q) = dPi/dq``: the force/moment that must be applied to the particles to hold
  them at q (reactions of the matrix, sign such that the stiffness is positive).  It is
  computed by virtual work, f_k = r(u) . g_k, where r is the full residual vector of the
  weak form (non-zero only on Dirichlet dofs at equilibrium) and g_k the discrete field
  equal to the k-th rigid mode on that particle's surface and zero elsewhere.
* ``K(q) = df_int/dq``: the Schur complement of the tangent matrix onto the particle
  dofs, from the factorised tangent with one solve per dof (z_k = g_k - A_ff^-1 A_f. g_k,
  K_lk = g_l . A z_k), plus the geometric term r . d2u_D/dq_k dq_l of finite rotations.
  The extension fields z_k also give the Newton predictor of the next solve
  (u(q + dq) ~ u(q) + Z dq).

Generalized coordinates (SI): for every particle that is not fixed, displacements from
the reference configuration, 2D: (U_x, U_y, theta_z) [m, m, rad]; 3D: (U_x, U_y, U_z,
phi_x, phi_y, phi_z) with phi the rotation vector (Q = exp([phi]x)).  ``q0`` = zeros.
``particle_positions(q)`` returns the absolute centres (N, 3) m.  (The rotation DOFs are in
rad, the others in m: DOFs whose ``particle_jacobian`` column is zero are rotations.)

Mirror symmetry (``symmetric=True``): for a row of particles on the strip's axis (y = 0,
and z = 0 in 3D) of an outline symmetric about y = 0, under loads with the same symmetry
(forces along x, e.g. a field along the row).  Only y >= 0 (3D: y >= 0, z >= 0) is meshed,
with u_y = 0 on y = 0 (u_z = 0 on z = 0), and each free particle has the single DOF U_x;
f and K are those of the whole body (the energy of the meshed part times 2, or 4).  Half
(a quarter of) the unknowns at the same resolution, and n = one DOF per particle.  Exact for
the symmetric path, but the stability (``K``'s eigenvalues) is judged within the symmetric
motions only; a load with other components is reduced to its x forces (a warning).

Kinematic variants
------------------
* ``dim=3``: full 3D solid with spherical holes; mixed displacement-pressure Taylor-Hood
  (u P2, p P1 continuous) with the Lagrangian W_iso(F) + p (J - 1) - p^2/(2K) (locking-free
  at nu -> 1/2; stationarity in p gives p = K (J - 1), i.e. the law above).
  ``formulation="displacement"`` uses u alone with K/2 (J - 1)^2 (locks at low order;
  kept to demonstrate locking).
* ``dim=2``: plane stress sheet of the given thickness in the x-y plane; each particle is a
  circular hole of the sphere radius in the mid-plane.  *Reduction:* the hole runs through
  the whole sheet, i.e. each sphere is treated as a rigid cylinder through the sheet for the
  elastic coupling (stiffer and with a larger contact area than the sphere).  The magnetic
  force on a particle acts on its hole (generalized load (F_x, F_y, T_z)).  Out-of-plane
  stretch ``plane_stress="sigma33"`` (default): lambda3 is an extra discontinuous field
  (L2, order - 1) and the energy is stationary in it, which enforces sigma33 = 0 weakly per
  element for the compressible law (small-strain E = 2G(1 + nu)).  ``"incompressible"``:
  lambda3 = 1/det F2 (J = 1, the K term drops, small-strain E = 3G; cheaper, and nu is
  ignored).
* ``law="neo-hookean"``: C01 = 0 with C10 = C10 + C01 (same initial shear modulus G).

Geometry
--------
``Strip(length, width, thickness)``: x in [-L/2, L/2] (centred on the origin like
``Particles.row``), y in [-W/2, W/2], z in [-T/2, T/2].  ``Outline(polygon_xy, thickness)``:
a simple polygon in the x-y plane extruded over z in [-T/2, T/2].  The "end faces" are the
polygon edges lying on x = x_min and x = x_max (named ``xmin``/``xmax``; clamped boundary
conditions need them).

Mesh: Netgen OCC, P2 curved elements (``mesh.Curve(order)``), size ``maxh`` in the bulk
(default: half the smaller cross-section dimension, at most 4R), ``h_particle`` on the particle
surfaces (default R/3 in 2D, R/2 in 3D) and min(h_particle, gap/3) along the line of closest
approach between two particles closer than 2R and between a particle and the outer surface
closer than 2R (``RestrictHLine``).

Admissible particles: inside the matrix with a clearance (surface to outer surface) of at
least ``MIN_CLEARANCE`` = 0.05 R and pairwise surface gaps of at least ``MIN_GAP`` = 0.05 R.
Below that the matrix layer needs elements < 0.02 R across it (3 across the gap) and the
meshes become large and poorly shaped; in 2D particles must lie in the mid-plane z = 0.

Boundary conditions (``bc=``)
-----------------------------
* ``"free"``: no outer constraint; particle 0 (or ``fixed=``) is held fixed (all its rigid dofs)
  to remove the rigid-body modes.
* ``"clamped"``: u = 0 on the x_min end face (cantilever).
* ``"clamped-both"``: u = 0 on both end faces.
* ``"sliding"``: u_x = 0 on the x_max end face; the remaining rigid modes are removed by
  pinning the mesh vertex of that face nearest its centre (u_y, and u_z in 3D) and, in 3D,
  one component (u_y or u_z, the one with the longer lever arm about x) at the face vertex
  farthest from the centre.
* ``"clamped-all"``: u = 0 on the whole outer surface (used for validation; see
  ``set_outer_motion`` to prescribe an affine motion of the clamped faces instead).

Solvers: sparse direct, ``solver="auto"`` (default): UMFPACK below ``UMFPACK_MAX_DOFS``
factorised unknowns (2D), NGSolve's ``"sparsecholesky"`` above (LDL^T: the 3D Taylor-Hood
matrix is quasi-definite while the displacement block is positive definite); or either by
name.  Element-local dofs (2D ``sigma33``: the discontinuous lambda3) are condensed
statically (``BilinearForm(condense=True)``): the factorisation sees only the coupling dofs,
the local ones follow element by element (exact).

Newton (per solve at q): predictor u(q_b) + Z (q - q_b) from the base state q_b (the last
solved state, or the nearest cached one when that is much nearer); *chord* steps with the
factorised tangent left by the previous solve while they contract the error >= 4x per step,
fresh tangents otherwise, with residual-based backtracking for fresh steps (halved while the
free residual does not decrease or is not finite, e.g. from an inverted element); converged
when the max-norm of the step < ``newton_tol`` (units of the particle radius) or the observed
contraction predicts that; then one factorisation at the solution gives K and Z (so a solve
costs one factorisation when the chord converges).  Failures: three damped or two growing
fresh steps in a row.  A failed step is retried in 4 substeps (if they are >= ``MIN_SUBSTEP``)
and from the nearest solved state before a :class:`MechanicsConvergenceError` (a
``RuntimeError``) is raised; the last converged state is kept.  Solutions are rejected (the
same error) when (a) the smallest principal stretch is below ``stretch_floor`` (default
"auto": the stretch -C01/C10 where the Mooney-Rivlin uniaxial stress returns to zero, 0.653
for the paper's law; below it the law's compressed phase has less energy and the matrix
collapses: not material behaviour), or (b) Newton jumped to another equilibrium branch of
the matrix (a correction as large as the step with a drop of the smallest stretch), so that
f_int is a function of q, not of the solve history.

Internally lengths are in units of ell (largest particle radius, or the smaller cross-section
dimension without particles) and stresses in units of G, so Netgen/NGSolve tolerances are sane.

Observables
-----------
``length_change`` (m): x-centroid displacement of the x_max end face minus that of the x_min
face; with ``bc="free"`` the x-displacement difference of the particles with the largest and
smallest reference x (the end faces then carry the rigid motion around particle 0 as well).
``end_distance_change`` (m): change of the distance between the two end-face centroids.
``bending_angle`` (deg, counter-clockwise about +z): rotation of the x_max face minus that of the
x_min face, each from the least-squares direction of the deformed face,
d = int (Y - Ybar) x(X) dS, angle = atan2(-d_x, d_y).  ``min_stretch`` / ``max_stretch``:
extreme principal stretches (sqrt of the eigenvalues of C = F^T F, including lambda3 in 2D)
over the integration points of all elements.  NaN when the needed faces are absent.
``check(q)`` reports ``stretch_instability`` when min_stretch < the law's stable limit
(:func:`magflex.mechanics.fit.stable_range`; 0.787 for the paper's constants), a uniaxial
criterion applied to the smallest principal stretch.  With ``symmetric=True`` the end-face
observables are those of the whole faces (bending_angle = 0 by symmetry).

Counters in ``stats``: solves, newton_iterations (incl. chord_steps), factorizations,
failures (failed attempts), cache_hits, time_s.  ``info``: ndof, ndof_full_equivalent
(symmetric: the whole body's at the same mesh density), solver, condensed_local_dofs.
"""
from __future__ import annotations

import contextlib
import math
import time
from collections import OrderedDict

import numpy as np
from scipy.linalg import expm

from ..design.materials import MooneyRivlin, matrix_material
from ..errors import MagflexInputError, OverlapError
from ..units import to_si
from ..validate import fail
from .base import MechanicsModel
from .fit import stable_range

MIN_CLEARANCE = 0.05  # x R: smallest matrix layer between a sphere and the outer surface
MIN_GAP = 0.05        # x R: smallest surface gap between two spheres in the reference state
BCS = ("free", "clamped", "clamped-both", "sliding", "clamped-all")
LAWS = ("mooney-rivlin", "neo-hookean")
PLANE_STRESS = ("sigma33", "incompressible")
FORMULATIONS = ("mixed", "displacement")
SOLVERS = ("auto", "sparsecholesky", "umfpack")
# "auto": UMFPACK below this many factorised unknowns, NGSolve's sparse Cholesky above.
# Measured (2D strip, one core busy elsewhere): sparsecholesky has a ~40 ms floor per
# factorisation (1.3e3 unknowns: umfpack 7 ms, sparsecholesky 45 ms; 7e3: 80 vs 60 ms;
# 2.2e4: 0.84 s vs 0.13 s); in 3D (2e4 unknowns, Taylor-Hood) umfpack is 20x slower.
UMFPACK_MAX_DOFS = 4000
# NGSolve's TaskManager costs ~50 ms to enter: use threads only for big systems, and enter
# it once per public call (solve + condensation), never per assembly
THREAD_MIN_DOFS = 30000
# smallest substep (units of ell, or rad) a failed Newton solve is split into
MIN_SUBSTEP = 0.01


class MechanicsConvergenceError(RuntimeError):
    """Newton's method for the matrix equilibrium did not converge."""


# ---------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------
def _length(value, name):
    v = to_si(value, "length", name)
    if not (np.ndim(v) == 0 and np.isfinite(v) and v > 0):
        fail(name, "a positive length (m or a string with units, e.g. '2 mm')", value)
    return float(v)


class Outline:
    """A simple polygon (M, 2) in the x-y plane extruded over z in [-T/2, T/2].

    ``polygon_xy``: vertices in metres (or in ``unit``); orientation is normalised to
    counter-clockwise.  ``thickness``: m or a string with units.
    """

    def __init__(self, polygon_xy, thickness, unit: str | None = None):
        scale = to_si(f"1 {unit}", "length", "unit") if unit is not None else 1.0
        try:
            P = np.asarray(polygon_xy, dtype=float) * scale
        except (TypeError, ValueError):
            fail("polygon_xy", "an (M, 2) array of vertex coordinates (m)", polygon_xy)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3 or not np.all(np.isfinite(P)):
            fail("polygon_xy", "an (M, 2) array of at least 3 finite vertices (m)", polygon_xy)
        if np.linalg.norm(P[0] - P[-1]) == 0:
            P = P[:-1]
        area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
        if not abs(area) > 0:
            fail("polygon_xy", "a polygon with positive area", polygon_xy)
        if area < 0:
            P = P[::-1].copy()
        _check_simple(P)
        self.polygon = P
        self.thickness = _length(thickness, "thickness")

    @property
    def bbox(self):
        return self.polygon.min(axis=0), self.polygon.max(axis=0)

    def __repr__(self):
        return f"Outline({self.polygon.shape[0]} vertices, thickness={self.thickness:g} m)"


class Strip(Outline):
    """Box x in [-L/2, L/2], y in [-W/2, W/2], z in [-T/2, T/2] (centred on the origin)."""

    def __init__(self, length, width, thickness):
        L, W = _length(length, "length"), _length(width, "width")
        super().__init__([(-L / 2, -W / 2), (L / 2, -W / 2), (L / 2, W / 2), (-L / 2, W / 2)],
                         thickness)
        self.length, self.width = L, W

    def __repr__(self):
        return f"Strip(length={self.length:g}, width={self.width:g}, thickness={self.thickness:g}) m"


def _check_simple(P):
    M = P.shape[0]
    seg = [(P[k], P[(k + 1) % M]) for k in range(M)]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(M):
        for j in range(i + 1, M):
            if j == i + 1 or (i == 0 and j == M - 1):
                continue
            a, b = seg[i]
            c, d = seg[j]
            if (cross(a, b, c) * cross(a, b, d) < 0) and (cross(c, d, a) * cross(c, d, b) < 0):
                fail("polygon_xy", "a simple (non-self-intersecting) polygon",
                     f"edges {i} and {j} cross")


def _point_polygon(P, pt):
    """(inside?, distance to the boundary, nearest boundary point) for a 2D point."""
    M = P.shape[0]
    inside = False
    best, near = np.inf, None
    for k in range(M):
        a, b = P[k], P[(k + 1) % M]
        if (a[1] > pt[1]) != (b[1] > pt[1]):
            xc = a[0] + (pt[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            if pt[0] < xc:
                inside = not inside
        ab = b - a
        t = np.clip(np.dot(pt - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        c = a + t * ab
        d = np.linalg.norm(pt - c)
        if d < best:
            best, near = d, c
    return inside, best, near


def _as_geometry(geometry):
    if not isinstance(geometry, Outline):
        fail("geometry", "a Strip or an Outline", geometry)
    return geometry


# ---------------------------------------------------------------------------------------
# rotations
# ---------------------------------------------------------------------------------------
def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


_E = [_skew(e) for e in np.eye(3)]


def _rotation_derivatives(phi):
    """Q = exp([phi]x), dQ/dphi_k (3,3,3) and d2Q/dphi_k dphi_l (3,3,3,3), exact
    (block-triangular matrix exponentials give the Frechet derivatives)."""
    A = _skew(phi)
    Q = expm(A)
    d1 = np.zeros((3, 3, 3))
    Z = np.zeros((3, 3))
    for k in range(3):
        B = expm(np.block([[A, _E[k]], [Z, A]]))
        d1[k] = B[:3, 3:]
    d2 = np.zeros((3, 3, 3, 3))
    half = np.zeros((3, 3, 3, 3))
    for k in range(3):
        for l in range(3):
            B = expm(np.block([[A, _E[k], Z], [Z, A, _E[l]], [Z, Z, A]]))
            half[k, l] = B[:3, 6:]
    for k in range(3):
        for l in range(3):
            d2[k, l] = half[k, l] + half[l, k]
    return Q, d1, d2


def _rot2(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------------------------------
# material law (symbolic)
# ---------------------------------------------------------------------------------------
def _law_constants(material, law):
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


def _energy_density(ngs, gradu, extra, c10, c01, k, dim, variant):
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


def _min_max_eig_cf(ngs, C, dim, l3=None):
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


# ---------------------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------------------
class FEMMechanics(MechanicsModel):
    """Hyperelastic FEM matrix with rigid particles; see the module docstring.

    Parameters
    ----------
    geometry : Strip or Outline.
    particles : magflex Particles (or None: a matrix without particles, n = 0).
    material : MooneyRivlin, preset name or dict (default "silicone").
    dim : 2 (plane stress) or 3.
    bc : one of BCS.
    law : "mooney-rivlin" or "neo-hookean".
    maxh, h_particle : bulk and particle-surface mesh sizes (m or strings with units).
    order : displacement polynomial order (>= 2 for the mixed 3D formulation).
    fixed : particle indices held fixed (default (0,) for bc="free", else none).
    plane_stress : "sigma33" or "incompressible" (dim 2).
    formulation : "mixed" or "displacement" (dim 3).
    solver : "auto", "sparsecholesky" or "umfpack".
    newton_tol : Newton step tolerance in units of the particle radius.
    symmetric : mirror-symmetric model (see the module docstring).
    stretch_floor : "auto", None or a stretch: solutions with a smaller principal stretch
        are refused (see the module docstring).
    cache : number of solved states kept (None: ~200 MB worth).
    max_increment : largest change of a q component per Newton solve (units of R or rad);
        larger steps from the last converged state are split into substeps (default None:
        no limit; on a Newton failure the step is split into 2, 4, 8 substeps anyway).
    """

    def __init__(self, geometry, particles=None, material="silicone", dim=2, bc="clamped",
                 law="mooney-rivlin", maxh=None, h_particle=None, order=2, fixed=None,
                 plane_stress="sigma33", formulation="mixed", solver="auto",
                 newton_tol=1e-10, max_newton=15, grading=0.3, cache=None, max_increment=None,
                 symmetric=False, stretch_floor="auto"):
        t0 = time.perf_counter()
        try:
            import ngsolve as ngs
        except ImportError as exc:  # optional dependency
            raise ImportError("the FEM mechanics model needs NGSolve: pip install 'magflex[fem]' "
                              f"(import failed: {exc})") from None
        self._ngs = ngs
        geo = _as_geometry(geometry)
        if dim not in (2, 3) or isinstance(dim, bool):
            fail("dim", "2 (plane stress) or 3", dim)
        if bc not in BCS:
            fail("bc", f"one of {', '.join(repr(b) for b in BCS)}", bc)
        if plane_stress not in PLANE_STRESS:
            fail("plane_stress", f"one of {', '.join(PLANE_STRESS)}", plane_stress)
        if formulation not in FORMULATIONS:
            fail("formulation", f"one of {', '.join(FORMULATIONS)}", formulation)
        if solver not in SOLVERS:
            fail("solver", f"one of {', '.join(SOLVERS)}", solver)
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 6:
            fail("order", "an integer polynomial order from 1 to 6", order)
        if dim == 3 and formulation == "mixed" and order < 2:
            fail("order", "at least 2 for the mixed (Taylor-Hood) formulation", order)
        if dim == 2 and plane_stress == "sigma33" and order < 1:
            fail("order", "at least 1", order)
        if not isinstance(symmetric, (bool, np.bool_)):
            fail("symmetric", "True or False", symmetric)
        self.symmetric = bool(symmetric)
        if not (isinstance(newton_tol, (int, float)) and 0 < newton_tol < 1e-3):
            fail("newton_tol", "a step tolerance in (0, 1e-3) (units of R)", newton_tol)
        self.material, self.C10, self.C01 = _law_constants(material, law)
        if isinstance(stretch_floor, str) and stretch_floor == "auto":
            # where the uniaxial nominal stress of the law returns to zero (C01 < 0): below
            # it the law's compressed "phase" has less energy than the stable one
            stretch_floor = -self.C01 / self.C10 if self.C01 < 0 else None
        if stretch_floor is not None and not (isinstance(stretch_floor, (int, float)) and
                                              0 <= stretch_floor < 1):
            fail("stretch_floor", "'auto', None or a stretch in [0, 1)", stretch_floor)
        self.stretch_floor = None if stretch_floor is None else float(stretch_floor)
        self.G = 2.0 * (self.C10 + self.C01)
        self.K_bulk = float(self.material.K)
        self.dim, self.bc, self.law = int(dim), bc, law
        self.order = int(order)
        self.variant = plane_stress if dim == 2 else formulation
        self.solver = solver
        self.newton_tol = float(newton_tol)
        self.max_newton = int(max_newton)
        self.max_increment = float(max_increment) if max_increment is not None else np.inf
        self.geometry = geo
        self.particles = particles
        if particles is not None:
            for attr in ("positions", "radii"):
                if not hasattr(particles, attr):
                    fail("particles", "a magflex Particles object or None", type(particles).__name__)
            X0 = np.asarray(particles.positions, float)
            Rp = np.asarray(particles.radii, float)
        else:
            X0, Rp = np.zeros((0, 3)), np.zeros(0)
        self.N = X0.shape[0]
        self.X0 = X0.copy()
        ymin, ymax = geo.bbox[0][1], geo.bbox[1][1]
        cross_dim = min(ymax - ymin, geo.thickness) if dim == 3 else (ymax - ymin)
        self.ell = float(Rp.max()) if self.N else float(cross_dim)
        ell = self.ell
        # sizes
        Rref = float(Rp.min()) if self.N else ell
        if maxh is None:
            maxh_si = min(0.5 * cross_dim, 4.0 * Rref) if self.N else 0.5 * cross_dim
        else:
            maxh_si = _length(maxh, "maxh")
        if h_particle is None:
            hp_si = (Rref / 3.0 if dim == 2 else Rref / 2.0)
        else:
            hp_si = _length(h_particle, "h_particle")
        self.maxh, self.h_particle = maxh_si, min(hp_si, maxh_si)
        self._check_particles(X0, Rp)
        # fixed particles
        if fixed is None:
            fixed = (0,) if (bc == "free" and self.N) else ()
        fixed = tuple(sorted({int(f) for f in fixed}))
        for f in fixed:
            if not 0 <= f < self.N:
                fail("fixed", f"particle indices in 0..{self.N - 1}", fixed)
        if bc == "free" and self.N == 0:
            fail("bc", "not 'free' for a matrix without particles (nothing removes the rigid modes)", bc)
        if bc == "free" and not fixed:
            fail("fixed", "at least one particle for bc='free' (to remove the rigid-body modes)", fixed)
        self.fixed = fixed
        self.free = [i for i in range(self.N) if i not in fixed]
        if self.symmetric:
            self._check_symmetric(X0, Rp)
            self.ndof_p = 1
            self._copies = 2 if dim == 2 else 4      # mirror images of the meshed part
            self._scale = np.full(len(self.free), ell)
        else:
            self.ndof_p = 3 if dim == 2 else 6
            self._copies = 1
            self._scale = np.tile(np.array([ell, ell, 1.0] if dim == 2 else [ell] * 3 + [1.0] * 3),
                                  len(self.free))
        self.n = self.ndof_p * len(self.free)
        self.q0 = np.zeros(self.n)
        P = np.zeros((3 * self.N, self.n))
        for a, i in enumerate(self.free):
            for c in range(1 if self.symmetric else dim):
                P[3 * i + c, self.ndof_p * a + c] = 1.0
        self._P = P
        self._warned_asymmetric = False
        # mesh + spaces
        tm = time.perf_counter()
        self._build_mesh(X0 / ell, Rp / ell, grading)
        self._mesh_time = time.perf_counter() - tm
        self._threaded = False
        self._build_spaces()
        self._cache = OrderedDict()
        # cached states keep their extension fields Z (the predictor) when these are small
        self._keep_Z = self.fes.ndof * max(self.n, 1) <= 500_000
        if cache is None:   # ~200 MB of solved states
            per = 8 * self.fes.ndof * (1 + (self.n if self._keep_Z else 0))
            cache = int(np.clip(2e8 / per, 64, 1000))
        self._cache_size = int(cache)
        self._last = None  # base state of the next solve: dict(qn, u, Z, ext)
        self._ext = (1.0, 1.0)  # extreme principal stretches of the state in gf
        self.stats = {"solves": 0, "newton_iterations": 0, "chord_steps": 0, "last_newton": 0,
                      "last_time_s": 0.0, "time_s": 0.0, "factorizations": 0, "failures": 0,
                      "cache_hits": 0}
        self._outer_F = None
        self.info = {"ndof": int(self.fes.ndof), "n_elements": int(self.mesh.ne),
                     "mesh_time_s": self._mesh_time, "setup_time_s": time.perf_counter() - t0,
                     "maxh_m": self.maxh, "h_particle_m": self.h_particle, "dim": self.dim,
                     "variant": self.variant, "order": self.order, "symmetric": self.symmetric,
                     "ndof_full_equivalent": int(self.fes.ndof) * self._copies,
                     "solver": self._solver_kind, "condensed_local_dofs": int(self._local.sum())}

    # -- input checks ---------------------------------------------------------------------
    def _check_particles(self, X0, R):
        geo, dim = self.geometry, self.dim
        T = geo.thickness
        for i in range(self.N):
            c, r = X0[i], R[i]
            inside, d, _ = _point_polygon(geo.polygon, c[:2])
            if not inside:
                fail(f"particles.positions[{i}]", "inside the matrix outline",
                     f"centre ({c[0]:.6g}, {c[1]:.6g}) m outside the polygon")
            if dim == 2 and abs(c[2]) > 1e-6 * r:
                fail(f"particles.positions[{i}]",
                     "in the mid-plane z = 0 for the plane-stress model (dim=2)", c.tolist())
            clear = min(d - r, 0.5 * T - abs(c[2]) - r)
            if clear < 0:
                fail(f"particles.positions[{i}]", "inside the matrix (the sphere crosses the outer "
                     "surface)", f"centre {c.tolist()} m with clearance {clear:.4g} m")
            if clear < MIN_CLEARANCE * r:
                fail(f"particles.positions[{i}]",
                     f"at least {MIN_CLEARANCE} R = {MIN_CLEARANCE * r:.4g} m from the matrix surface "
                     "(thinner layers cannot be meshed reasonably)",
                     f"clearance {clear:.4g} m")
        for i in range(self.N):
            for j in range(i + 1, self.N):
                g = np.linalg.norm(X0[i] - X0[j]) - R[i] - R[j]
                if g <= 0:
                    raise OverlapError(f"particles {i} and {j} overlap: surface gap {g:.6g} m; "
                                       "particles need a positive gap")
                if g < MIN_GAP * min(R[i], R[j]):
                    fail(f"gap between particles {i} and {j}",
                         f"at least {MIN_GAP} R = {MIN_GAP * min(R[i], R[j]):.4g} m for the FEM mesh",
                         f"{g:.4g} m")

    def _check_symmetric(self, X0, R):
        geo, dim = self.geometry, self.dim
        P = geo.polygon
        scale = float(np.max(np.abs(P)))
        mirrored = P * np.array([1.0, -1.0])
        # every mirrored vertex must be a vertex of the outline (mirror symmetry about y = 0)
        d = np.min(np.linalg.norm(mirrored[:, None, :] - P[None, :, :], axis=2), axis=1)
        if np.max(d) > 1e-9 * scale:
            fail("geometry", "symmetric about y = 0 for symmetric=True", repr(geo))
        for i in range(self.N):
            off = np.abs(X0[i, 1:3] if dim == 3 else X0[i, 1:2])
            if np.max(off) > 1e-9 * R[i]:
                fail(f"particles.positions[{i}]",
                     "on the x axis (y = 0" + (", z = 0" if dim == 3 else "") + ") for symmetric=True",
                     X0[i].tolist())
        if self.bc == "clamped-all":
            fail("bc", "not 'clamped-all' for symmetric=True (set_outer_motion needs the whole "
                 "outer surface)", self.bc)

    # -- mesh -------------------------------------------------------------------------------
    def _build_mesh(self, Xn, Rn, grading):
        ngs = self._ngs
        from netgen.meshing import MeshingParameters, Pnt as MPnt
        from netgen.occ import Axes, Box, OCCGeometry, Pnt, Sphere, WorkPlane, X, Z

        geo, dim, ell = self.geometry, self.dim, self.ell
        Pg = geo.polygon / ell
        T = geo.thickness / ell
        xlo, xhi = Pg[:, 0].min(), Pg[:, 0].max()
        tol = 1e-9 * max(1.0, xhi - xlo)
        M = Pg.shape[0]
        names = []
        for k in range(M):
            a, b = Pg[k], Pg[(k + 1) % M]
            if abs(a[0] - xlo) < tol and abs(b[0] - xlo) < tol:
                names.append("xmin")
            elif abs(a[0] - xhi) < tol and abs(b[0] - xhi) < tol:
                names.append("xmax")
            else:
                names.append("side")
        self._has_ends = ("xmin" in names, "xmax" in names)
        need = {"clamped": (True, False), "clamped-both": (True, True), "sliding": (False, True)}
        if self.bc in need:
            for want, have, nm in zip(need[self.bc], self._has_ends, ("x_min", "x_max")):
                if want and not have:
                    fail("bc", f"compatible with the outline: bc={self.bc!r} needs an outline edge "
                         f"on x = {nm}", self.bc)
        hp = self.h_particle / ell
        hmax = self.maxh / ell
        if dim == 2:
            wp = WorkPlane()
        else:
            wp = WorkPlane(Axes((0, 0, -T / 2), n=Z, h=X))
        wp.MoveTo(*Pg[0])
        for k in range(1, M):
            wp.LineTo(*Pg[k], name=names[k - 1])
        wp.LineTo(*Pg[0], name=names[M - 1])
        face = wp.Face()
        ylo, yhi = Pg[:, 1].min(), Pg[:, 1].max()
        if dim == 2:
            body = face
            for i in range(self.N):
                c = WorkPlane().Circle(Xn[i, 0], Xn[i, 1], Rn[i]).Face()
                c.edges.name = f"p{i}"
                c.edges.maxh = hp
                body = body - c
            if self.symmetric:   # keep y >= 0; the cut edges are the mirror plane
                half = WorkPlane().MoveTo(xlo - 1.0, 0.0).Rectangle(xhi - xlo + 2.0, yhi + 1.0).Face()
                body = body * half
                for e in body.edges:
                    if abs(e.center.y) < tol and e.name not in [f"p{i}" for i in range(self.N)]:
                        e.name = "symy"
            body.faces.name = "matrix"
            occ = OCCGeometry(body, dim=2)
        else:
            body = face.Extrude(T)
            for f in body.faces:
                cx = f.center.x
                if abs(cx - xlo) < tol and "xmin" in names:
                    f.name = "xmin"
                elif abs(cx - xhi) < tol and "xmax" in names:
                    f.name = "xmax"
                else:
                    f.name = "side"
            for i in range(self.N):
                s = Sphere(Pnt(*Xn[i]), Rn[i])
                s.faces.name = f"p{i}"
                s.faces.maxh = hp
                body = body - s
            if self.symmetric:   # keep y >= 0, z >= 0; the cut faces are the mirror planes
                quarter = Box(Pnt(xlo - 1.0, 0.0, 0.0), Pnt(xhi + 1.0, yhi + 1.0, T))
                body = body * quarter
                pn = [f"p{i}" for i in range(self.N)]
                for f in body.faces:
                    if f.name in pn:
                        continue
                    c = f.center
                    if abs(c.y) < tol:
                        f.name = "symy"
                    elif abs(c.z) < tol:
                        f.name = "symz"
            body.solids.name = "matrix"
            occ = OCCGeometry(body)
        mp = MeshingParameters(maxh=hmax, grading=grading)
        # refinement in the gaps and in thin layers to the outer surface
        for i in range(self.N):
            for j in range(i + 1, self.N):
                dvec = Xn[j] - Xn[i]
                dist = np.linalg.norm(dvec)
                g = dist - Rn[i] - Rn[j]
                if g < 2.0 * max(Rn[i], Rn[j]):
                    u = dvec / dist
                    a, b = Xn[i] + Rn[i] * u, Xn[j] - Rn[j] * u
                    mp.RestrictHLine(MPnt(*a), MPnt(*b), min(hp, g / 3.0))
            _, d, near = _point_polygon(Pg, Xn[i, :2])
            targets = [np.array([near[0], near[1], Xn[i, 2]])]
            if dim == 3:
                targets += [np.array([Xn[i, 0], Xn[i, 1], T / 2]), np.array([Xn[i, 0], Xn[i, 1], -T / 2])]
            for tpt in targets:
                dv = tpt - Xn[i]
                dist = np.linalg.norm(dv)
                clear = dist - Rn[i]
                if clear < 2.0 * Rn[i] and dist > 0:
                    a = Xn[i] + Rn[i] * dv / dist
                    mp.RestrictHLine(MPnt(*a), MPnt(*tpt), min(hp, clear / 3.0))
        self.mesh = ngs.Mesh(occ.GenerateMesh(mp=mp))
        self.mesh.Curve(max(self.order, 2))
        self._xbounds = (xlo, xhi)

    # -- spaces, forms, Dirichlet data --------------------------------------------------
    def _build_spaces(self):
        ngs, mesh, dim, bc = self._ngs, self.mesh, self.dim, self.bc
        pnames = "|".join(f"p{i}" for i in range(self.N))
        outer = {"free": [], "clamped": ["xmin"], "clamped-both": ["xmin", "xmax"],
                 "sliding": [], "clamped-all": ["xmin", "xmax", "side"]}[bc]
        bnds = set(mesh.GetBoundaries())
        outer = [b for b in outer if b in bnds]
        dirichlet = "|".join([pnames] * bool(pnames) + outer)
        kw = {"dirichlet": dirichlet} if dirichlet else {}
        if bc == "sliding":
            kw["dirichletx"] = "xmax"
        if self.symmetric:   # mirror planes: no normal displacement
            kw["dirichlety"] = "symy"
            if dim == 3:
                kw["dirichletz"] = "symz"
        V = ngs.VectorH1(mesh, order=self.order, **kw)
        if dim == 3 and self.variant == "mixed":
            fes = V * ngs.H1(mesh, order=self.order - 1)
        elif dim == 2 and self.variant == "sigma33":
            fes = V * ngs.L2(mesh, order=max(self.order - 1, 0))
        else:
            fes = V
        self.fes = fes
        self._compound = fes is not V
        r0 = fes.Range(0) if self._compound else range(fes.ndof)
        self._udofs = slice(r0.start, r0.stop)   # displacement dofs
        freedofs = ngs.BitArray(fes.FreeDofs())
        if bc == "sliding" and not self.symmetric:   # the mirror planes remove the rigid modes
            self._pin_sliding(freedofs)
        self.freedofs = freedofs
        self.gf = ngs.GridFunction(fes)
        self.ufield = self.gf.components[0] if self._compound else self.gf
        if self._compound and self.variant == "sigma33":
            self.gf.components[1].Set(1.0)
        nd = fes.ndof
        free = np.array([freedofs[i] for i in range(nd)], dtype=bool)
        self._free = free
        self._dir = ~free
        # static condensation of the element-local dofs (2D: the discontinuous lambda3
        # field, ~40% of the unknowns): the sparse factorisation only sees the coupling
        # dofs; the local ones follow element by element (exact, same discrete solution)
        local = np.array([fes.CouplingType(i) == ngs.COUPLING_TYPE.LOCAL_DOF for i in range(nd)],
                         dtype=bool)
        self._condensed = bool(local.any())
        self._local = local
        self._cfree = free & ~local              # dofs of the factorised system
        cfree = ngs.BitArray(freedofs)
        for i in np.nonzero(local)[0]:
            cfree.Clear(int(i))
        self._cfree_ba = cfree
        nfact = int(self._cfree.sum())
        if self.solver == "auto":
            self._solver_kind = "umfpack" if nfact <= UMFPACK_MAX_DOFS else "sparsecholesky"
        else:
            self._solver_kind = self.solver
        # energy
        k = self.K_bulk / self.G
        c10, c01 = self.C10 / self.G, self.C01 / self.G
        if self._compound:
            (u, e), _ = fes.TnT()
        else:
            u, _ = fes.TnT()
            e = None
        W = _energy_density(ngs, ngs.Grad(u), e, c10, c01, k, dim, self.variant)
        tn = self.geometry.thickness / self.ell if dim == 2 else 1.0
        tn *= self._copies   # f and K of the whole body (symmetric: the meshed part x copies)
        a = ngs.BilinearForm(fes, symmetric=False, condense=self._condensed)
        a += ngs.Variation((tn * W).Compile() * ngs.dx)  # Compile: ~2.5x faster assembly
        self.a = a
        self._tn = tn
        self._res = self.gf.vec.CreateVector()
        self._tmp = self.gf.vec.CreateVector()
        self._tmp2 = self.gf.vec.CreateVector()
        self._tmp3 = self.gf.vec.CreateVector()
        self._inv = None
        self._inv_at = None   # u vector at which the factorised tangent was assembled
        self._inv_base = None
        self._mat_at = None   # u vector at which self.a.mat was assembled
        # Dirichlet index sets and affine basis vectors (values of X_j e_a, e_a on a region)
        self._pidx, self._pbasis = [], []
        for i in range(self.N):
            idx = self._region_dirichlet(f"p{i}")
            self._pidx.append(idx)
            self._pbasis.append(self._affine_basis(f"p{i}", idx))
        if outer:
            oreg = "|".join(outer)
            self._oidx = self._region_dirichlet(oreg)
            self._obasis = self._affine_basis(oreg, self._oidx)
        else:
            self._oidx, self._obasis = np.zeros(0, int), np.zeros((0, dim * (dim + 1)))
        # mode matrix columns are built per q (rotations make them q-dependent)
        self._ir_space = None

    def _pin_sliding(self, freedofs):
        ngs, mesh, dim = self._ngs, self.mesh, self.dim
        verts = set()
        for el in mesh.Elements(ngs.BND):
            if el.mat == "xmax":
                verts.update(v.nr for v in el.vertices)
        verts = sorted(verts)
        pts = np.array([mesh.vertices[v].point for v in verts])
        ctr = pts.mean(axis=0)
        d = np.linalg.norm(pts - ctr, axis=1)
        v0 = verts[int(np.argmin(d))]
        dofs = self.fes.GetDofNrs(ngs.NodeId(ngs.VERTEX, v0))
        freedofs.Clear(dofs[1])
        if dim == 3:
            freedofs.Clear(dofs[2])
            k = int(np.argmax(d))
            v1 = verts[k]
            dy, dz = np.abs(pts[k, 1] - pts[int(np.argmin(d)), 1]), np.abs(pts[k, 2] - pts[int(np.argmin(d)), 2])
            dofs1 = self.fes.GetDofNrs(ngs.NodeId(ngs.VERTEX, v1))
            freedofs.Clear(dofs1[1] if dz >= dy else dofs1[2])

    def _region_dirichlet(self, region):
        ba = self.fes.GetDofs(self.mesh.Boundaries(region))
        mask = np.array([ba[i] for i in range(self.fes.ndof)], dtype=bool) & self._dir
        return np.nonzero(mask)[0]

    def _affine_basis(self, region, idx):
        """Columns: dofs (at idx) of the fields X_j e_a (j < dim) and e_a (a < dim) on region,
        ordered [a * (dim + 1) + j] with j = dim for the constant."""
        ngs, dim = self._ngs, self.dim
        coords = [ngs.x, ngs.y, ngs.z][:dim]
        g = ngs.GridFunction(self.fes)
        uf = g.components[0] if self._compound else g
        cols = []
        for a in range(dim):
            for j in range(dim + 1):
                val = coords[j] if j < dim else ngs.CF(1.0)
                comp = [ngs.CF(0.0)] * dim
                comp[a] = val
                g.vec[:] = 0.0
                uf.Set(ngs.CF(tuple(comp)), ngs.BND, definedon=self.mesh.Boundaries(region))
                cols.append(g.vec.FV().NumPy()[idx].copy())
        return np.array(cols).T if cols else np.zeros((len(idx), 0))

    def _affine_dofs(self, basis, Mmat, cvec):
        """Dof values of the affine field u(X) = M X + c from a region's basis."""
        dim = self.dim
        coef = np.zeros(dim * (dim + 1))
        for a in range(dim):
            coef[a * (dim + 1):a * (dim + 1) + dim] = Mmat[a]
            coef[a * (dim + 1) + dim] = cvec[a]
        return basis @ coef

    # -- kinematics of q -------------------------------------------------------------------
    def _check_q(self, q):
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            fail("q", f"a finite vector of length {self.n}", q)
        return q

    def _particle_motion(self, qn):
        """Per particle (U (dim,), Q (dim,dim), dQ list, d2Q array) in ell units."""
        dim = self.dim
        out = []
        for i in range(self.N):
            if i in self.fixed:
                U = np.zeros(dim)
                rot = 0.0 if dim == 2 else np.zeros(3)
            elif self.symmetric:   # x translation only
                a = self.free.index(i)
                U = np.zeros(dim)
                U[0] = qn[a]
                rot = 0.0 if dim == 2 else np.zeros(3)
            else:
                a = self.free.index(i)
                blk = qn[self.ndof_p * a:self.ndof_p * (a + 1)]
                U, rot = blk[:dim], (blk[2] if dim == 2 else blk[3:])
            if self.symmetric:
                Q, dQ, d2Q = np.eye(dim), np.zeros((0, dim, dim)), np.zeros((0, 0, dim, dim))
            elif dim == 2:
                Q = _rot2(rot)
                S = np.array([[0.0, -1.0], [1.0, 0.0]])
                dQ = np.array([Q @ S])
                d2Q = np.array([[-Q]])
            else:
                Q, dQ, d2Q = _rotation_derivatives(np.asarray(rot, float))
            out.append((U, Q, dQ, d2Q))
        return out

    def _dirichlet_values(self, qn):
        """Full-length vector of prescribed Dirichlet values (zeros elsewhere)."""
        vals = np.zeros(self.fes.ndof)
        dim = self.dim
        for i, (U, Q, _, _) in enumerate(self._particle_motion(qn)):
            Xc = self.X0[i, :dim] / self.ell
            Mm = Q - np.eye(dim)
            vals[self._pidx[i]] = self._affine_dofs(self._pbasis[i], Mm, U - Mm @ Xc)
        if self._outer_F is not None and len(self._oidx):
            Mm = self._outer_F - np.eye(dim)
            vals[self._oidx] = self._affine_dofs(self._obasis, Mm, np.zeros(dim))
        return vals

    def _modes(self, qn):
        """Mode matrix Gm (ndof, n): d u_D / d q_nd, and second-derivative blocks per particle."""
        dim = self.dim
        Gm = np.zeros((self.fes.ndof, self.n))
        second = []  # (particle, [(k, l, vector)])
        motion = self._particle_motion(qn)
        for a, i in enumerate(self.free):
            U, Q, dQ, d2Q = motion[i]
            Xc = self.X0[i, :dim] / self.ell
            idx, B = self._pidx[i], self._pbasis[i]
            base = self.ndof_p * a
            for c in range(1 if self.symmetric else dim):
                e = np.zeros(dim)
                e[c] = 1.0
                Gm[idx, base + c] = self._affine_dofs(B, np.zeros((dim, dim)), e)
            nrot = dQ.shape[0]
            for kk in range(nrot):
                Gm[idx, base + dim + kk] = self._affine_dofs(B, dQ[kk], -dQ[kk] @ Xc)
            blocks = []
            for kk in range(nrot):
                for ll in range(kk, nrot):
                    blocks.append((base + dim + kk, base + dim + ll,
                                   self._affine_dofs(B, d2Q[kk, ll], -d2Q[kk, ll] @ Xc), idx))
            second.append(blocks)
        return Gm, second

    # -- Newton -----------------------------------------------------------------------------
    def _vec(self):
        return self.gf.vec.FV().NumPy()

    def _residual(self, uvec=None):
        if uvec is not None:
            self._tmp.FV().NumPy()[:] = uvec
            src = self._tmp
        else:
            src = self.gf.vec
        self.a.Apply(src, self._res)
        return self._res.FV().NumPy().copy()

    def _factor(self):
        """Assemble the tangent at the current gf and factorise it (the condensed system
        of the coupling dofs when there are element-local dofs)."""
        self.a.AssembleLinearization(self.gf.vec)
        self._inv = self.a.mat.Inverse(self._cfree_ba, inverse=self._solver_kind)
        self._inv_at = self._mat_at = self._vec().copy()
        self.stats["factorizations"] += 1

    def _solve_free(self, rhs):
        """x with x_free = A_ff^-1 rhs_free (A the full tangent, also when the local dofs
        are condensed), zero on the Dirichlet dofs."""
        t, x = self._tmp, self._tmp2
        t.FV().NumPy()[:] = np.where(self._free, rhs, 0.0)
        if self._condensed:
            t.data += self.a.harmonic_extension_trans * t
        x.data = self._inv * t
        if self._condensed:
            x.data += self.a.harmonic_extension * x
            x.data += self.a.inner_solve * t
        out = x.FV().NumPy().copy()
        out[~self._free] = 0.0
        return out

    def _newton(self):
        """Newton on the free dofs from the current gf; returns iterations or raises.

        Chord first: the factorised tangent left by the previous solve (the tangent at
        its solution, which also gave K there) is reused while it contracts the error by
        at least 4x per step; a step that contracts slowly or does not decrease the
        residual refreshes the tangent at the current iterate (a plain Newton step, with
        backtracking).  Converged when the max-norm of the step is < newton_tol, or when
        the observed contraction predicts the next step below it.  The caller then
        refactorises at the solution for the condensed stiffness (:meth:`_finish`).
        """
        free = self._free
        u = self._vec()
        r = self._residual()
        rn = float(np.linalg.norm(r[free]))
        if not np.isfinite(rn):
            raise MechanicsConvergenceError("the initial guess has a non-finite residual "
                                            "(an inverted element)")
        need = self._inv is None
        damped, prev, fresh_steps = 0, None, 0
        prev_fresh, growing = None, 0
        step = float("nan")
        for it in range(1, 3 * self.max_newton + 1):
            if need:
                self._factor()
                fresh_steps += 1
                if fresh_steps > self.max_newton:
                    break
            fresh, need = need, False
            du = self._solve_free(r)
            if not np.all(np.isfinite(du)):
                if not fresh:
                    need = True
                    continue
                raise MechanicsConvergenceError(f"Newton step {it}: singular tangent matrix")
            step = float(np.max(np.abs(du[free]))) if free.any() else 0.0
            alpha = 1.0
            u0 = u.copy()
            while True:
                trial = u0 - alpha * du
                r_new = self._residual(trial)
                rn_new = float(np.linalg.norm(r_new[free]))
                if np.isfinite(rn_new) and (rn_new < rn or step * alpha < 10 * self.newton_tol):
                    break
                if not fresh:
                    break
                alpha *= 0.5
                if alpha < 1.0 / 256:
                    raise MechanicsConvergenceError(
                        f"Newton step {it}: no decrease of the residual along the step "
                        f"(|du| = {step:.3g} R, residual {rn:.3g})")
            if not fresh and not (np.isfinite(rn_new) and
                                  (rn_new < rn or step < 10 * self.newton_tol)):
                need, prev = True, None   # stale tangent: refresh it here and redo the step
                continue
            u[:] = trial
            if not fresh:
                self.stats["chord_steps"] += 1
            if alpha == 1.0 and step < self.newton_tol:
                return it
            if fresh:
                # Newton steps with fresh tangents that grow twice in a row: diverging (no
                # equilibrium nearby); measured: such attempts never recovered
                growing = growing + 1 if (prev_fresh is not None and step > prev_fresh) else 0
                prev_fresh = step
                if growing >= 2:
                    raise MechanicsConvergenceError(
                        f"Newton step {it}: diverging (|du| = {step:.3g} R, growing)")
            rho = step / prev if (alpha == 1.0 and prev) else (rn_new / rn if rn > 0 else 0.0)
            r, rn = r_new, rn_new
            if alpha == 1.0 and prev is not None and rho < 0.1 and rho * step < self.newton_tol:
                return it
            prev = step if alpha == 1.0 else None
            need = rho > 0.25 or alpha < 1.0
            damped = damped + 1 if alpha < 1.0 else 0
            if damped >= 3:  # far from the quadratic range: substeps are cheaper
                raise MechanicsConvergenceError(f"Newton step {it}: three damped steps in a row "
                                                f"(|du| = {step:.3g} R)")
        raise MechanicsConvergenceError(f"Newton did not converge in {self.max_newton} tangent "
                                        f"updates (last step {step:.3g} R)")

    def _solve_at(self, qn):
        """Equilibrium at q (non-dimensional), warm-started from the base state
        (``self._last``: u + Z dq); returns Newton iterations.

        Branch guard: on the path the Newton correction is second order in the step, small
        next to the predictor's change.  When it is not (> 30% of it) and the smallest
        principal stretch fell by more than 0.1 below the predictor's, Newton has landed on
        another equilibrium of the matrix (elements collapsed into the compressed phase of
        a law that softens, e.g. Mooney-Rivlin with C01 < 0): rejected, so that f_int stays
        a function of q instead of the history (measured on the 3D compression sweep: a
        step of 0.09 R took the smallest stretch from 0.82 to 0.56, and the states solved
        afterwards from it kept the collapsed elements, down to 0.29 at 100 mT).
        """
        u = self._vec()
        D = self._dir
        base = self._last
        if base is not None:
            Z = base["Z"]
            u[:] = base["u"] + (Z @ (qn - base["qn"]) if Z is not None and Z.size else 0.0)
        vals = self._dirichlet_values(qn)
        u[D] = vals[D]
        u_pred = u.copy()
        its = self._newton()
        ext = self._extreme_stretch()
        if self.stretch_floor is not None and ext[0] < self.stretch_floor:
            raise MechanicsConvergenceError(
                f"the smallest principal stretch {ext[0]:.3f} is below the law's floor "
                f"{self.stretch_floor:.3f} (where its uniaxial stress returns to zero: the "
                "matrix would collapse there); no admissible equilibrium")
        if base is not None:
            ud = self._udofs
            corr = float(np.max(np.abs(u[ud] - u_pred[ud])))
            change = float(np.max(np.abs(u_pred[ud] - base["u"][ud])))
            if corr > 0.3 * change + 1e-3:
                u_sol = u.copy()
                u[:] = u_pred
                ext_pred = self._extreme_stretch()
                u[:] = u_sol
                if ext[0] < min(ext_pred[0], base["ext"][0]) - 0.1:
                    raise MechanicsConvergenceError(
                        "Newton left the solution branch: the smallest stretch fell from "
                        f"{min(ext_pred[0], base['ext'][0]):.3f} (predicted) to {ext[0]:.3f} "
                        "(a localised collapse of the matrix where the law softens)")
        self._ext = ext
        return its

    def _finish(self, qn):
        """(f, K, Z) at the converged state in gf, with the tangent refactorised there
        (unless the factorised one is within 1e-6 ell of it: K then off by ~1e-6)."""
        u = self._vec()
        if self._inv is None or self._inv_at is not self._mat_at or \
                float(np.max(np.abs(u - self._inv_at))) > 1e-6:
            self._factor()
        # the tangent at a solved state: restored after a failed attempt, so that the next
        # solve's chord steps start from it instead of from the failed iterate's
        self._inv_base = (self._inv, self._inv_at)
        return self._condense(qn)

    def _force(self, qn):
        """f (n,) at the converged state in gf (virtual work of the residual)."""
        Gm, _ = self._modes(qn)
        return Gm.T @ self._residual()

    def _condense(self, qn):
        """f (n,), K (n, n), Z (ndof, n) at the converged state in gf (non-dimensional),
        with the factorised tangent (assembled at that state by :meth:`_finish`)."""
        r = self._residual()
        Gm, second = self._modes(qn)
        n = self.n
        f = Gm.T @ r
        Z = np.zeros_like(Gm)
        AZ = np.zeros_like(Gm)
        t, x, y = self._tmp, self._tmp2, self._tmp3
        A, cf = self.a.mat, self._cfree
        for k in range(n):
            # z_k = g_k - A_ff^-1 A_f. g_k (when condensed: A is the Schur complement S on the
            # coupling dofs, and the local dofs of z_k are its element-wise extension)
            t.FV().NumPy()[:] = Gm[:, k]
            x.data = A * t
            xv = x.FV().NumPy()
            xv[~cf] = 0.0
            y.data = self._inv * x
            z = Gm[:, k] - np.where(cf, y.FV().NumPy(), 0.0)
            t.FV().NumPy()[:] = z
            x.data = A * t
            AZ[:, k] = x.FV().NumPy()
            if self._condensed:
                y.data = self.a.harmonic_extension * t
                z = z + np.where(self._local, y.FV().NumPy(), 0.0)
            Z[:, k] = z
        K = Gm.T @ AZ
        for blocks in second:
            for kk, ll, vec, idx in blocks:
                v = float(r[idx] @ vec)
                K[kk, ll] += v
                if ll != kk:
                    K[ll, kk] += v
        K = 0.5 * (K + K.T)
        return f, K, Z

    @contextlib.contextmanager
    def _threads(self):
        if self._threaded or self.fes.ndof < THREAD_MIN_DOFS:
            yield
            return
        self._threaded = True
        try:
            with self._ngs.TaskManager():
                yield
        finally:
            self._threaded = False

    def _key(self, q):
        return np.asarray(q, float).tobytes()

    def _store(self, key, qn, f, K, Z):
        s = self._scale
        E = self.G * self.ell ** 3
        ent = {"u": self._vec().copy(), "f": E * f / s,
               "K": None if K is None else E * K / np.outer(s, s), "qn": qn.copy(),
               "ext": self._ext, "Z": Z if self._keep_Z else None}
        self._cache[key] = ent
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return ent

    def _set_last(self, qn, Z):
        self._last = {"qn": qn.copy(), "u": self._vec().copy(), "Z": Z, "ext": self._ext}

    def _use_base(self, ent):
        """Make a cached state the base of the next solve (its Z recomputed if not kept)."""
        self._vec()[:] = ent["u"]
        self._ext = ent["ext"]
        Z = ent["Z"]
        if Z is None:
            Z = self._finish(ent["qn"])[2]
        self._set_last(ent["qn"], Z)

    def _nearest(self, qn):
        if not self._cache:
            return None, np.inf
        ent = min(self._cache.values(), key=lambda e: float(np.max(np.abs(e["qn"] - qn))))
        return ent, float(np.max(np.abs(ent["qn"] - qn)))

    def _ensure(self, q, tangent=True):
        """Solve at q (SI) unless cached; leaves gf at the solution; returns the cache entry
        (with K unless ``tangent`` is False)."""
        q = self._check_q(q)
        key = self._key(q)
        if key in self._cache:
            ent = self._cache[key]
            self._cache.move_to_end(key)
            self._vec()[:] = ent["u"]
            self._ext = ent["ext"]
            self.stats["cache_hits"] += 1
            if tangent and ent["K"] is None:
                f, K, Z = self._finish(ent["qn"])
                self._set_last(ent["qn"], Z)
                ent = self._store(key, ent["qn"], f, K, Z)
            return ent
        qn = q / self._scale
        if self._last is None and np.any(qn != 0.0):
            # never cold-start with a jump in the Dirichlet data (a boundary layer of highly
            # strained elements, where the C01 < 0 law is not convex): solve the reference
            # state first, whose extension fields Z give a smooth predictor
            self._ensure(np.zeros(self.n))
        t0 = time.perf_counter()
        if self._last is not None:
            # warm start from the nearest solved state when it is much nearer than the last
            # one (e.g. back along the path): f_int then depends on q, not on the history
            span = float(np.max(np.abs(qn - self._last["qn"]))) if self.n else 0.0
            near, d = self._nearest(qn)
            if span > MIN_SUBSTEP and d < 0.5 * span:
                self._use_base(near)
        its, first = self._march(qn)
        if its is None:
            # the jump from the last state failed: restart from the nearest solved state
            near, _ = self._nearest(qn)
            if near is not None and not (self._last is not None and
                                         np.array_equal(near["qn"], self._last["qn"])):
                self._use_base(near)
                its, first2 = self._march(qn)
                first = first or first2
        if its is None:
            raise MechanicsConvergenceError(
                f"matrix equilibrium not found at q = {np.array2string(q, precision=4)} "
                f"(also with substeps from the last and the nearest converged states): {first}")
        if tangent:
            f, K, Z = self._finish(qn)
        else:
            f, K = self._force(qn), None
            Z = self._last["Z"] if self._last is not None else None   # approximate predictor
        ent = self._store(key, qn, f, K, Z if K is not None else None)
        self._set_last(qn, Z)
        dt = time.perf_counter() - t0
        self.stats.update(solves=self.stats["solves"] + 1, last_newton=its, last_time_s=dt)
        self.stats["newton_iterations"] += its
        self.stats["time_s"] += dt
        return ent

    def _march(self, qn):
        """Newton from the base state to qn in n0 or 4 n0 substeps (n0 from max_increment).
        Returns (iterations or None, first error)."""
        q_last = self._last["qn"] if self._last is not None else qn
        span = float(np.max(np.abs(qn - q_last))) if self.n else 0.0
        n0 = max(1, int(math.ceil(span / self.max_increment)))
        its, first = None, None
        for nsub in (n0, 4 * n0):
            if nsub > n0 and span / nsub < MIN_SUBSTEP:
                # the linear predictor's error ~ substep^2 is already negligible: a failure
                # here is not the predictor's (e.g. no nearby equilibrium where the law
                # softens): more substeps only repeat it (measured on the compression sweep)
                break
            last0, u0 = self._last, self._vec().copy()
            try:
                total = 0
                for k in range(1, nsub + 1):
                    qs = q_last + (qn - q_last) * k / nsub
                    total += self._solve_at(qs)
                    if k < nsub:
                        Zs = self._finish(qs)[2]
                        self._set_last(qs, Zs)
                its = total
                break
            except MechanicsConvergenceError as exc:
                first = first or exc
                self._last = last0
                self._vec()[:] = u0 if last0 is None else last0["u"]
                if last0 is not None:
                    self._ext = last0["ext"]
                if self._inv_base is not None and not self._condensed:
                    # (condensed: the element-local solves belong to the latest assembly,
                    # an older factorisation does not match them)
                    self._inv, self._inv_at = self._inv_base
                self.stats["failures"] += 1
        return its, first

    # -- MechanicsModel interface ----------------------------------------------------------
    def internal(self, q, tangent=True):
        """(f_int (n,), K (n, n)) in SI (N, N m; N/m, N, N m/rad) at q.  With
        ``tangent=False`` K is None and the solve skips the condensation (and the
        factorisation at the solution)."""
        with self._threads():
            ent = self._ensure(q, tangent=tangent)
        return ent["f"].copy(), (ent["K"].copy() if ent["K"] is not None else None)

    def particle_positions(self, q):
        q = self._check_q(q)
        return self.X0 + (self._P @ q).reshape(-1, 3)

    def particle_jacobian(self, q):
        return self._P.copy()

    def generalized_load(self, q, F, T):
        q = self._check_q(q)
        F = np.asarray(F, float).reshape(self.N, 3)
        T = np.zeros((self.N, 3)) if T is None else np.asarray(T, float).reshape(self.N, 3)
        out = np.zeros(self.n)
        if self.symmetric:
            # only the x forces do work on the symmetric motions; a load that breaks the
            # symmetry is outside this model
            side = np.abs(F[:, 1:]).max() if self.N else 0.0
            side = max(side, np.abs(T).max() / self.ell if self.N else 0.0)
            if side > 1e-6 * max(np.abs(F).max(), 1e-300) and not self._warned_asymmetric:
                import warnings
                warnings.warn("FEMMechanics(symmetric=True) received particle forces or torques "
                              "that break the mirror symmetry; only the x forces are used",
                              RuntimeWarning, stacklevel=2)
                self._warned_asymmetric = True
            for a, i in enumerate(self.free):
                out[a] = F[i, 0]
            return out
        for a, i in enumerate(self.free):
            b = self.ndof_p * a
            if self.dim == 2:
                out[b:b + 3] = (F[i, 0], F[i, 1], T[i, 2])
            else:
                phi = q[b + 3:b + 6]
                Q, dQ, _ = _rotation_derivatives(phi)
                W = np.array([[(dQ[k] @ Q.T)[2, 1], (dQ[k] @ Q.T)[0, 2], (dQ[k] @ Q.T)[1, 0]]
                              for k in range(3)])  # rows: spatial angular velocity per dphi_k
                out[b:b + 3] = F[i]
                out[b + 3:b + 6] = W @ T[i]
        return out

    def load_geometric_stiffness(self, q, F):
        return np.zeros((self.n, self.n))

    def set_outer_motion(self, F_macro=None):
        """Prescribe u = (F_macro - I) X on the clamped outer faces (None: back to u = 0)."""
        if self.symmetric and F_macro is not None:
            fail("F_macro", "None for a symmetric model (a general motion breaks the symmetry)",
                 F_macro)
        if F_macro is None:
            self._outer_F = None
        else:
            Fm = np.asarray(F_macro, float)
            if Fm.shape != (self.dim, self.dim) or not np.all(np.isfinite(Fm)) or np.linalg.det(Fm) <= 0:
                fail("F_macro", f"a ({self.dim}, {self.dim}) deformation gradient with det > 0", F_macro)
            self._outer_F = Fm
            # initial guess: the affine field everywhere (a jump only at the boundary would
            # strain one element layer strongly, where the C01 < 0 law is not convex)
            ngs = self._ngs
            X = ngs.CF((ngs.x, ngs.y, ngs.z)[:self.dim])
            M = Fm - np.eye(self.dim)
            self.ufield.Set(ngs.CF(tuple(sum(M[a, j] * X[j] for j in range(self.dim))
                                         for a in range(self.dim))))
            self._last = None
        self._cache.clear()

    # -- fields and observables -----------------------------------------------------------
    def _C(self):
        ngs = self._ngs
        F = ngs.Id(self.dim) + ngs.Grad(self.ufield)
        return F.trans * F

    def _stretch_cfs(self):
        ngs = self._ngs
        l3 = None
        if self.dim == 2:
            if self.variant == "sigma33":
                l3 = self.gf.components[1]
            else:
                l3 = 1.0 / ngs.Det(ngs.Id(2) + ngs.Grad(self.ufield))
        lo, hi = _min_max_eig_cf(ngs, self._C(), self.dim, l3)
        return ngs.sqrt(ngs.IfPos(lo, lo, 0.0)), ngs.sqrt(ngs.IfPos(hi, hi, 0.0))

    def _extreme_stretch(self):
        ngs = self._ngs
        from ngsolve.comp import IntegrationRuleSpace
        if self._ir_space is None:
            self._ir_space = IntegrationRuleSpace(self.mesh, order=2 * self.order)
            self._ir_gf = ngs.GridFunction(self._ir_space)
            lo, hi = self._stretch_cfs()
            self._ir_cfs = (lo.Compile(), hi.Compile())  # compiled: ~40x faster evaluation
        lo, hi = self._ir_cfs
        self._ir_gf.Interpolate(lo)
        mn = float(np.min(self._ir_gf.vec.FV().NumPy()))
        self._ir_gf.Interpolate(hi)
        mx = float(np.max(self._ir_gf.vec.FV().NumPy()))
        return mn, mx

    def _face_stats(self, name):
        """(area, mean displacement (dim,), rotation about z (rad), centroid X (dim,))."""
        ngs, mesh, dim = self._ngs, self.mesh, self.dim
        reg = mesh.Boundaries(name)
        X = ngs.CF((ngs.x, ngs.y, ngs.z)[:dim])
        area = float(ngs.Integrate(ngs.CF(1.0), mesh, ngs.BND, definedon=reg))
        Xbar = np.array(ngs.Integrate(X, mesh, ngs.BND, definedon=reg)) / area
        ubar = np.array(ngs.Integrate(self.ufield, mesh, ngs.BND, definedon=reg)) / area
        d = np.array(ngs.Integrate((ngs.y - Xbar[1]) * (X + self.ufield), mesh, ngs.BND, definedon=reg))
        theta = math.atan2(-d[0], d[1])
        return area, ubar, theta, Xbar

    def observables(self, q):
        with self._threads():
            return self._observables(q)

    def _observables(self, q):
        ent = self._ensure(q)
        if "obs" not in ent:
            ent["obs"] = self._compute_observables(q)
        return dict(ent["obs"])

    def _compute_observables(self, q):
        ell = self.ell
        out = {}
        hasmin, hasmax = self._has_ends
        if hasmin and hasmax:
            _, u0, t0, c0 = self._face_stats("xmin")
            _, u1, t1, c1 = self._face_stats("xmax")
            if self.bc == "free" and self.N >= 2:
                i0, i1 = int(np.argmin(self.X0[:, 0])), int(np.argmax(self.X0[:, 0]))
                X = self.particle_positions(q)
                out["length_change"] = float((X[i1, 0] - self.X0[i1, 0]) - (X[i0, 0] - self.X0[i0, 0]))
            else:
                out["length_change"] = float((u1[0] - u0[0]) * ell)
            if self.symmetric:
                # the meshed part's face centroids are off the axis; the whole faces' are on
                # it (their mean y, z displacements vanish), and nothing bends
                for v in (u0, u1, c0, c1):
                    v[1:] = 0.0
                t0 = t1 = 0.0
            out["end_distance_change"] = float((np.linalg.norm(c1 + u1 - c0 - u0) -
                                                np.linalg.norm(c1 - c0)) * ell)
            out["bending_angle"] = float(math.degrees(t1 - t0))
        else:
            out.update(length_change=float("nan"), end_distance_change=float("nan"),
                       bending_angle=float("nan"))
        mn, mx = self._ext   # evaluated with the solve (same state)
        out["min_stretch"], out["max_stretch"] = float(mn), float(mx)
        return out

    def check(self, q):
        lmin = stable_range(self.C10, self.C01)[0]
        if lmin is None:
            return []
        obs = self.observables(q)
        if obs["min_stretch"] < lmin:
            return [{"kind": "stretch_instability", "min_stretch": obs["min_stretch"],
                     "stable_limit": float(lmin)}]
        return []

    def displacement(self, q, points):
        """Displacement (m) at reference points (M, 3) m (z ignored in 2D)."""
        self._ensure(q)
        P = np.asarray(points, float).reshape(-1, 3) / self.ell
        sign = np.ones((len(P), self.dim))
        if self.symmetric:   # mirror images of the meshed part
            for c in range(1, self.dim):
                sign[:, c] = np.where(P[:, c] < 0, -1.0, 1.0)
            P = P.copy()
            P[:, 1:self.dim] = np.abs(P[:, 1:self.dim])
        if self.dim == 2:
            mp = self.mesh(P[:, 0], P[:, 1])
        else:
            mp = self.mesh(P[:, 0], P[:, 1], P[:, 2])
        return np.asarray(self.ufield(mp)).reshape(len(P), self.dim) * sign * self.ell

    def export_vtu(self, q, path, subdivision=1):
        """Write the deformed configuration (coordinates in m) with fields displacement_m,
        reference_position_m, min_stretch, max_stretch to a ParaView .vtu file (symmetric=True:
        the meshed part; mirror it in ParaView with Reflect).  Returns the path."""
        from pathlib import Path

        ngs = self._ngs
        self._ensure(q)
        path = Path(path)
        base = str(path.with_suffix("")) if path.suffix == ".vtu" else str(path)
        ell = self.ell
        X = ngs.CF((ngs.x, ngs.y, ngs.z)[:self.dim])
        Vd = ngs.VectorH1(self.mesh, order=self.order)
        defo = ngs.GridFunction(Vd)
        defo.Set(self.ufield + (ell - 1.0) * X)
        lo, hi = self._stretch_cfs()
        coefs = [self.ufield * ell, X * ell, lo, hi]
        names = ["displacement_m", "reference_position_m", "min_stretch", "max_stretch"]
        self.mesh.SetDeformation(defo)
        try:
            ngs.VTKOutput(ma=self.mesh, coefs=coefs, names=names, filename=base,
                          subdivision=subdivision).Do()
        finally:
            self.mesh.UnsetDeformation()
        return Path(base + ".vtu")

    def deformed_outline(self, q, n_circle=64):
        """Points for a matplotlib picture of the deformed state (m, x-y plane):
        {"outer": (K, 2, 2) segments of the deformed outer boundary (2D: boundary edges; 3D:
        the geometric edges of the solid projected to x-y), "particles": list of (n, 2)
        circles (each rigid sphere's silhouette at its moved centre)}."""
        ngs, mesh, dim = self._ngs, self.mesh, self.dim
        self._ensure(q)
        u = self._vec()
        vb = ngs.BND if dim == 2 else ngs.BBND
        segs = []
        Xn = self.X0 / self.ell
        Rn = np.asarray(self.particles.radii, float) / self.ell if self.N else np.zeros(0)
        for el in mesh.Elements(vb):
            if dim == 2 and (el.mat.startswith("p") or el.mat == "symy"):
                continue
            vs = [v.nr for v in el.vertices]
            pts = []
            for v in vs:
                Xv = np.array(mesh.vertices[v].point)
                dofs = self.fes.GetDofNrs(ngs.NodeId(ngs.VERTEX, v))[:dim]
                pts.append((Xv[:dim] + u[list(dofs)])[:2])
            if dim == 3 and self.N:
                Xa = np.array([mesh.vertices[v].point for v in vs])
                dmin = np.min(np.linalg.norm(Xa[:, None, :] - Xn[None, :, :], axis=2) - Rn[None, :])
                if dmin < 1e-6:
                    continue
            if dim == 3 and self.symmetric:
                Xa = np.array([mesh.vertices[v].point for v in vs])
                if np.all(np.abs(Xa[:, 1]) < 1e-9):   # an edge of the cut (mirror plane y = 0)
                    continue
            segs.append(pts)
            if self.symmetric:
                segs.append([np.array([p_[0], -p_[1]]) for p_ in pts])
        t = np.linspace(0, 2 * np.pi, n_circle)
        X = self.particle_positions(q)
        circles = [np.stack([X[i, 0] + self.particles.radii[i] * np.cos(t),
                             X[i, 1] + self.particles.radii[i] * np.sin(t)], axis=1)
                   for i in range(self.N)]
        return {"outer": np.array(segs) * self.ell, "particles": circles}


# ---------------------------------------------------------------------------------------
# dead-load equilibrium and homogeneous tests through the same energy code
# ---------------------------------------------------------------------------------------
def equilibrium(model, F=None, T=None, steps=1, tol=1e-8, max_iter=30, q_start=None):
    """q with f_int(q) = generalized_load(q, F, T) for fixed particle forces F (N, 3) and
    torques T (N, 3), by Newton on q with load stepping (``steps`` equal increments).
    Returns q (SI).  The torque's dependence on a 3D rotation vector is not linearised
    (exact in 2D)."""
    N = model.N
    F = np.zeros((N, 3)) if F is None else np.asarray(F, float).reshape(N, 3)
    T = np.zeros((N, 3)) if T is None else np.asarray(T, float).reshape(N, 3)
    q = model.q0.copy() if q_start is None else np.asarray(q_start, float).copy()
    s = model._scale
    for k in range(1, steps + 1):
        lam = k / steps
        for it in range(max_iter):
            f, K = model.internal(q)
            g = f - lam * model.generalized_load(q, F, T)
            dq = np.linalg.solve(K, -g)
            q = q + dq
            if np.max(np.abs(dq / s)) < tol:
                break
        else:
            raise MechanicsConvergenceError(f"dead-load equilibrium: no convergence in load step {k}")
    return q


def uniaxial_test(stretches, material="silicone", law="mooney-rivlin", dim=3, variant=None,
                  order=2, maxh=0.5):
    """Homogeneous uniaxial stress of a unit bar through the FEM energy code.

    Symmetry conditions u_x = 0 on x = 0, u_y = 0 on y = 0 (u_z = 0 on z = 0), prescribed u_x
    = (l - 1) on x = 1, all else traction-free: the exact solution is homogeneous and lies in
    the FE space.  Returns (nominal stress P (Pa) per stretch, lateral stretch per stretch);
    P = reaction / reference area (virtual work with the x-unit field on x = 1).
    Stretches are solved in order of |l - 1| (continuation from the reference).
    """
    import ngsolve as ngs
    from netgen.occ import Box, OCCGeometry, Pnt, WorkPlane, X, Y, Z

    mat, C10, C01 = _law_constants(material, law)
    G = 2 * (C10 + C01)
    k, c10, c01 = mat.K / G, C10 / G, C01 / G
    if variant is None:
        variant = "mixed" if dim == 3 else "sigma33"
    if dim == 3:
        shape = Box(Pnt(0, 0, 0), Pnt(1, 1, 1))
        shape.faces.Min(X).name, shape.faces.Max(X).name = "x0", "x1"
        shape.faces.Min(Y).name, shape.faces.Min(Z).name = "y0", "z0"
        mesh = ngs.Mesh(OCCGeometry(shape).GenerateMesh(maxh=maxh))
        V = ngs.VectorH1(mesh, order=order, dirichletx="x0|x1", dirichlety="y0", dirichletz="z0")
    else:
        f = WorkPlane().Rectangle(1, 1).Face()
        f.edges.Min(X).name, f.edges.Max(X).name, f.edges.Min(Y).name = "x0", "x1", "y0"
        mesh = ngs.Mesh(OCCGeometry(f, dim=2).GenerateMesh(maxh=maxh))
        V = ngs.VectorH1(mesh, order=order, dirichletx="x0|x1", dirichlety="y0")
    compound = (dim == 3 and variant == "mixed") or (dim == 2 and variant == "sigma33")
    if compound:
        fes = V * (ngs.H1(mesh, order=order - 1) if dim == 3 else ngs.L2(mesh, order=order - 1))
        (u, e), _ = fes.TnT()
    else:
        fes = V
        u, _ = fes.TnT()
        e = None
    W = _energy_density(ngs, ngs.Grad(u), e, c10, c01, k, dim, variant)
    a = ngs.BilinearForm(fes, symmetric=False)
    a += ngs.Variation(W.Compile() * ngs.dx)
    gf = ngs.GridFunction(fes)
    uf = gf.components[0] if compound else gf
    if compound and dim == 2:
        gf.components[1].Set(1.0)
    ex = [ngs.CF(1.0)] + [ngs.CF(0.0)] * (dim - 1)
    gx = ngs.GridFunction(fes)
    (gx.components[0] if compound else gx).Set(ngs.CF(tuple(ex)), ngs.BND,
                                               definedon=mesh.Boundaries("x1"))
    fd = fes.FreeDofs()
    freemask = np.array([fd[i] for i in range(fes.ndof)])
    x1mask = np.abs(gx.vec.FV().NumPy()) > 0
    res = gf.vec.CreateVector()
    lam_arr = np.asarray(stretches, float)
    P = np.zeros_like(lam_arr)
    lat = np.zeros_like(lam_arr)
    ref = gf.vec.FV().NumPy().copy()
    inv_type = "umfpack"  # robust for the small saddle-point systems here

    def solve_to(lam):
        v = gf.vec.FV().NumPy()
        v[x1mask & ~freemask] = (lam - 1.0) * gx.vec.FV().NumPy()[x1mask & ~freemask]
        for it in range(40):
            a.AssembleLinearization(gf.vec)
            a.Apply(gf.vec, res)
            du = gf.vec.CreateVector()
            du.data = a.mat.Inverse(fd, inverse=inv_type) * res
            d = du.FV().NumPy()
            d[~freemask] = 0.0
            v -= d
            if np.max(np.abs(d)) < 1e-12:
                return
        raise MechanicsConvergenceError(f"uniaxial test: no convergence at stretch {lam}")

    # two branches (compression, tension) from the reference, stretch increments <= 0.05,
    # predictor: the homogeneous state scaled to the new stretch
    for branch in (np.nonzero(lam_arr < 1.0)[0], np.nonzero(lam_arr >= 1.0)[0]):
        if not len(branch):
            continue
        gf.vec.FV().NumPy()[:] = ref
        order_b = branch[np.argsort(np.abs(lam_arr[branch] - 1.0))]
        cur = 1.0
        for idx in order_b:
            target = lam_arr[idx]
            nsub = max(1, int(np.ceil(abs(target - cur) / 0.05)))
            for s_ in range(1, nsub + 1):
                new = cur + (target - cur) * s_ / nsub
                prev = cur + (target - cur) * (s_ - 1) / nsub
                if prev != 1.0:
                    v = gf.vec.FV().NumPy()
                    v[:] = ref + (v - ref) * (new - 1.0) / (prev - 1.0)
                solve_to(new)
            cur = target
            a.Apply(gf.vec, res)
            P[idx] = float(np.dot(res.FV().NumPy(), gx.vec.FV().NumPy())) * G
            pt = mesh(1.0, 1.0, 1.0) if dim == 3 else mesh(1.0, 1.0)
            lat[idx] = 1.0 + float(uf(pt)[1])
    return P, lat


__all__ = ["FEMMechanics", "Strip", "Outline", "equilibrium", "uniaxial_test",
           "MechanicsConvergenceError", "BCS", "LAWS", "MIN_CLEARANCE", "MIN_GAP"]
