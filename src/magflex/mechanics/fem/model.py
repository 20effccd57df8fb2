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
* ``"sliding"``: u = 0 on the x_min end face; the x_max end face moves along x only
  (u_y = 0, and u_z = 0 in 3D, on it), as the rod's ``sliding``.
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
when the max-norm of the step < ``newton_rtol`` (units of the particle radius) or the observed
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

import math
import time
from collections import OrderedDict

import numpy as np

from ...design.body import as_body, positive_length
from ...errors import MissingDependencyError
from ...validate import fail
from ..base import MechanicsModel
from .common import PLANE_STRESS, FORMULATIONS, SOLVERS
from .laws import law_constants, min_max_eig_cf
from .contact import ContactMixin
from .mesh import MeshMixin
from .rigid import rotation_derivatives
from .solver import SolverMixin

BCS = ("free", "clamped", "clamped-both", "sliding", "clamped-all")


class FEMMechanics(ContactMixin, MeshMixin, SolverMixin, MechanicsModel):
    """Hyperelastic FEM matrix with rigid particles; see the module docstring.

    Parameters
    ----------
    geometry : Strip or Outline.
    particles : magflex Particles (or None: a matrix without particles, n = 0).
    material : MooneyRivlin, preset name or dict (default "silicone").
    dim : 2 (plane stress) or 3.
    bc : one of BCS.
    law : "auto" (the material's own law), "mooney-rivlin" or "neo-hookean" (a Mooney-Rivlin
        material with C01 = 0, C10 = C10 + C01).
    maxh, h_particle : bulk and particle-surface mesh sizes (m or strings with units).
    order : displacement polynomial order (>= 2 for the mixed 3D formulation).
    fixed : particle indices held fixed (default (0,) for bc="free", else none).
    plane_stress : "sigma33" or "incompressible" (dim 2).
    formulation : "mixed" or "displacement" (dim 3).
    solver : "auto", "sparsecholesky" or "umfpack".
    newton_rtol : Newton step tolerance in units of the particle radius.
    symmetric : mirror-symmetric model (see the module docstring).
    stretch_floor : "auto", None or a stretch: solutions with a smaller principal stretch
        are refused (see the module docstring).
    cache : number of solved states kept (None: ~200 MB worth).
    obstacles : rigid objects the outer surface touches (penalty contact,
        :mod:`magflex.mechanics.fem.contact`); ``contact_stiffness`` (N/m^2 per length of
        contact line, default 100 E), ``contact_smoothing`` (m, default 5 um) and
        ``h_contact`` (m, mesh size on the surface near an obstacle; default h_particle).
    max_increment : largest change of a q component per Newton solve (units of R or rad);
        larger steps from the last converged state are split into substeps (default None:
        no limit; on a Newton failure the step is split into 2, 4, 8 substeps anyway).
    """

    def __init__(self, geometry, particles=None, material="silicone", dim=2, bc="clamped",
                 law="auto", maxh=None, h_particle=None, order=2, fixed=None,
                 plane_stress="sigma33", formulation="mixed", solver="auto",
                 newton_rtol=1e-10, max_newton=15, grading=0.3, cache=None, max_increment=None,
                 symmetric=False, stretch_floor="auto", obstacles=None, contact_stiffness=None,
                 contact_smoothing=5e-6, h_contact=None):
        t0 = time.perf_counter()
        try:
            import ngsolve as ngs
        except ImportError:  # optional dependency
            raise MissingDependencyError(
                "NGSolve", "fem", "the FEM matrix model (and the rod's default 3D calibration: "
                "RodModel(local_compliance='stokes') needs no FEM)") from None
        self._ngs = ngs
        geo = as_body(geometry)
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
        if not (isinstance(newton_rtol, (int, float)) and 0 < newton_rtol < 1e-3):
            fail("newton_rtol", "a step tolerance in (0, 1e-3) (units of R)", newton_rtol)
        self.matrix_law = law_constants(material, law)
        self.material = self.matrix_law
        if isinstance(stretch_floor, str) and stretch_floor == "auto":
            # where the uniaxial nominal stress of the law returns to zero (C01 < 0): below
            # it the law's compressed "phase" has less energy than the stable one
            stretch_floor = self.matrix_law.zero_stress_stretch
        if stretch_floor is not None and not (isinstance(stretch_floor, (int, float)) and
                                              0 <= stretch_floor < 1):
            fail("stretch_floor", "'auto', None or a stretch in [0, 1)", stretch_floor)
        self.stretch_floor = None if stretch_floor is None else float(stretch_floor)
        self.G = self.matrix_law.G
        self.K_bulk = float(self.material.K)
        self.dim, self.bc, self.law = int(dim), bc, law
        self.order = int(order)
        self.variant = plane_stress if dim == 2 else formulation
        self.solver = solver
        self.newton_rtol = float(newton_rtol)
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
            maxh_si = positive_length(maxh, "maxh")
        if h_particle is None:
            hp_si = (Rref / 3.0 if dim == 2 else Rref / 2.0)
        else:
            hp_si = positive_length(h_particle, "h_particle")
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
        self._init_contact(obstacles, contact_stiffness, contact_smoothing, h_contact)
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
                Q, dQ, _ = rotation_derivatives(phi)
                W = np.array([[(dQ[k] @ Q.T)[2, 1], (dQ[k] @ Q.T)[0, 2], (dQ[k] @ Q.T)[1, 0]]
                              for k in range(3)])  # rows: spatial angular velocity per dphi_k
                out[b:b + 3] = F[i]
                out[b + 3:b + 6] = W @ T[i]
        return out

    def load_geometric_stiffness(self, q, F):
        return np.zeros((self.n, self.n))

    def mass_matrix(self, q):
        """Guyan-reduced mass matrix (n, n) at q: the matrix's kinetic energy for the quasi-static
        displacement fields of the particle motions (the extension fields Z of the
        condensation: u = Z dq), rho_m int |Z dq|^2 dV, plus each free particle's rigid-body
        mass (translations, kg) and rotary inertia 2/5 m R^2 (rotations, kg m^2).  In 2D the
        matrix is the sheet of the given thickness (holes through it) and the particles are
        spheres.  Exact for the kinetic energy of quasi-static matrix motion; the matrix's own
        vibration modes are not represented."""
        ngs = self._ngs
        with self._threads():
            ent = self._ensure(q)
            Z = ent["Z"] if ent["Z"] is not None else self._finish(ent["qn"])[2]
        if getattr(self, "_mass_form", None) is None:
            u, v = self.fes.TnT()
            if self._compound:
                u, v = u[0], v[0]
            m = ngs.BilinearForm(self.fes, symmetric=True)
            m += self._tn * ngs.InnerProduct(u, v) * ngs.dx
            m.Assemble()
            self._mass_form = m
        MZ = np.zeros_like(Z)
        t, x = self._tmp, self._tmp2
        for k in range(Z.shape[1]):
            t.FV().NumPy()[:] = Z[:, k]
            x.data = self._mass_form.mat * t
            MZ[:, k] = x.FV().NumPy()
        s = self._scale
        M = self.material.density * self.ell ** 5 * (Z.T @ MZ) / np.outer(s, s)
        R = np.asarray(self.particles.radii, float) if self.N else np.zeros(0)
        for a, i in enumerate(self.free):
            mp = self.particles.materials[i].density * 4.0 / 3.0 * np.pi * R[i] ** 3
            b = self.ndof_p * a
            ntr = 1 if self.symmetric else self.dim
            for c in range(self.ndof_p):
                M[b + c, b + c] += mp if c < ntr else 0.4 * mp * R[i] ** 2
        return 0.5 * (M + M.T)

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
        lo, hi = min_max_eig_cf(ngs, self._C(), self.dim, l3)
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
        lmin = self.matrix_law.stable_range()[0]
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

    def outline(self, q):
        """Deformed outer boundary for pictures: a list of polylines (2, 2) in m (x-y);
        see :meth:`deformed_outline`."""
        return list(self.deformed_outline(q)["outer"])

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
