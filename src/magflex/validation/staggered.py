"""Staggered (segregated) magneto-elastic solve: a COMSOL-like fully coupled FEM reference.

What it is
----------
For each field value of a sweep (load control, in the order given) the coupled problem is
solved by a *partitioned* fixed-point iteration between a magnetics solver and a
mechanics model, as a COMSOL "Solid Mechanics" + "Magnetic Fields, No Currents" model
with a meshed air domain does with its segregated solver:

1. particle positions X_k = X(q_k) (the current, deformed configuration);
2. magnetostatics at X_k -> forces F_k and sphere torques T_k.  With ``load.method="fem"``:
   NGSolve (total scalar potential in an air box, curved elements, nonlinear B-H by
   Newton, Maxwell-stress forces) on an air mesh at the current positions, either
   ``air_mesh="remesh"`` (built afresh by :func:`magflex.magnetics.solve`) or ``"moving"``
   (one mesh moved with the particles by Laplace smoothing, :class:`MovingMeshMagnetics`:
   COMSOL's Moving Mesh).  Any other method or a ``force_law`` works the same way;
3. mechanics under these loads: Newton on f_int(q) = generalized_load(q, F_k, T_k) from
   q_k (each step one ``model.internal`` call; for :class:`~magflex.mechanics.fem.FEMMechanics`
   a finite-strain hyperelastic FEM solve condensed on the rigid particles) -> q~_k.
   With ``coupling_stiffness`` (below) the load is linearised about X_k,
   F_k + K~ (X(q) - X_k), instead of being held dead;
4. convergence test on the change of the particle positions (below); otherwise accelerate
   (Anderson by default) and repeat.

Convergence test (relative, on positions): with X0 the reference centres,

    change_k = max_i |X_i(q~_k) - X_i(q_k)| / max(max_i |X_i(q~_k) - X0_i|, atol)

and the field value is converged when change_k <= ``rtol``: the positions the magnetics
saw and the positions the mechanics returned differ by less than ``rtol`` of the largest
particle displacement (``atol``, default 1e-6 R, keeps the test meaningful at B = 0).
The reported state is q~_k, in mechanical equilibrium with the forces at X(q_k) (to
rtol: at the fixed point the coupling-stiffness term vanishes, so the converged state
does not depend on K~).

Acceleration, on the residual r = q~ - q scaled by the particle radius (rotations in rad):
``"anderson"`` (default; Anderson mixing = the IQN-ILS interface quasi-Newton method of
partitioned FSI: q_{k+1} = q~_k - dG gamma, gamma the least-squares fit of r_k by the last
``memory`` residual differences dF, dG the matching output differences; the first step uses
``omega``), ``"aitken"`` (Irons-Tuck / Kuettler-Wall dynamic relaxation, one scalar
omega_k = -omega_{k-1} r_{k-1}.(r_k - r_{k-1}) / |r_k - r_{k-1}|^2 clipped to
[0.05, ``omega_max``]), ``"fixed"`` (constant ``omega``) or ``"none"`` (omega = 1).
Predictor of the first iterate at a new field: ``"secant"`` (default) extrapolates the last
two converged states linearly in B^2 (F ~ B^2 below saturation; the reference state counts
as B = 0), ``"previous"`` starts from the last converged state.  Every update is shortened
so that no surface gap shrinks by more than half in one step, and mechanics Newton steps
are capped at 0.1 R (0.1 rad).

Why a coupling stiffness (measured on examples/compression.toml in 3D)
--------------------------------------------------------------------
With pure dead loads (``coupling_stiffness=None``) the mechanics step is the strip under
fixed compressive particle forces.  Above ~100 mT its tangent K_mech is indefinite: under
*dead* loads the compressed particle chain buckles sideways, and only the magnetic
stiffness (which turns a displaced chain back onto the field line) keeps the coupled state
straight and stable (K_mech - K_mag stays positive definite).  The iteration matrix
K_mech^-1 K_mag then has transverse eigenvalues far outside (-1, 1) (measured -2.1 at
75 mT, +3.3 at 150 mT) next to axial ones in (0, 1): plain and Aitken iterations diverge,
and at 112.5 mT the dead-load Newton itself wanders off along the buckling mode.  COMSOL
faces the same problem (its fully coupled solver differentiates the magnetic forces; a
segregated one needs a stabilisation).  ``coupling_stiffness`` supplies an approximate
K~ = dF/dX, frozen per field value: ``"dipole"`` (finite differences of the point-dipole
model, independent of the multipole code), ``"multipole"`` (exact multipole stiffness) or
a callable (X, B) -> (3N, 3N).  The mechanics step is then well posed (tangent
K_mech - K~), the iteration matrix becomes (K_mech - K~)^-1 (K_mag - K~), and the answer is
still that of the magnetics solver alone (the K~ term vanishes at the fixed point).  With
the dipole K~ and Anderson the compression sweep converges in 3 iterations per field.

Why this is equivalent to meshing the deformed air
--------------------------------------------------
The silicone matrix is non-magnetic (relative permeability 1), so in the deformed
configuration air and matrix are one magnetic medium: the magnetic problem on COMSOL's
deformed mesh (air + deformed solid + particles) only sees where the iron is.  The
particles are rigid spheres of isotropic material, so that is their current centres (a
rotation of a sphere changes nothing).  A magnetostatics solve with air meshed around the
spheres at X(q) is therefore exactly the magnetics of the deformed configuration, and the
magnetic forces (Maxwell stress on each sphere) are the loads COMSOL transfers to the
solid.  ``"moving"`` keeps one mesh topology and moves it (as COMSOL's Moving Mesh does):
the forces are smooth functions of the positions, so the iteration converges cleanly to
tight ``rtol``, and the previous potential warm-starts the nonlinear solve (1-2 Newton
steps).  ``"remesh"`` rebuilds the mesh each iteration: elements stay well shaped however
far the particles move, but the forces jump by up to their discretisation error from one
mesh to the next, which floors the attainable ``rtol`` (with order 2, ~1e-2; a sweep at
rtol 1e-3 did not converge at 37.5 mT in 25 minutes).

Limits
------
* Load control: the iteration follows an equilibrium branch and cannot pass a limit point
  (pull-in / snap-through); its contraction degrades as the fold is approached.  Beyond
  it there is no nearby equilibrium: the field value is reported unconverged (pull-in
  when a gap falls below ``gap_floor``, or ``max_iter``), with the last good state, and
  the sweep stops there.  Use :func:`magflex.coupled.trace` for paths through folds.
* Stability is not checked (no tangent of the coupled problem is formed).
* ``"moving"``: the gaps may close by at most ~half before gap elements degrade (the mesh
  refuses to invert); the force error grows as the gap elements are compressed (measured
  on two spheres at gap 0.5R, order 2, coarse mesh: 3.8% undeformed, 6.8% at 20% closure,
  12% at 40% closure, while remeshing stayed at 2-5%).
* No contact model: surface gaps must stay above ``gap_floor``.  The mechanics model's
  own limits (e.g. the 3D FEM's minimum gap, the matrix stability range, reported as
  ``check`` events) apply.
* Uniform fields only (the load's direction, magnitude B per sweep value).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import MagflexInputError, OverlapError, numerical_breakdowns
from ..geometry import min_gap, nearest_gaps, pair_gaps
from ..fields import UniformField
from ..units import MU0
from ..validate import fail

RELAXATIONS = ("anderson", "aitken", "fixed", "none")
AIR_MESHES = ("remesh", "moving")
COUPLINGS = ("dipole", "multipole")
PREDICTORS = ("secant", "previous")
OMEGA_MIN = 0.05
MAX_NEWTON_STEP = 0.1   # largest mechanics Newton step (units of R for translations, rad)


@dataclass
class StaggeredState:
    """The coupled state at one field value of a staggered sweep (SI units)."""

    B: float                  # T
    q: np.ndarray             # model DOFs (last mechanics response q~)
    positions: np.ndarray     # (N, 3) m, X(q)
    forces: np.ndarray        # (N, 3) N, magnetic forces at the last magnetics positions
    torques: np.ndarray       # (N, 3) N m, sphere torques there
    converged: bool
    iterations: int           # staggered iterations (= magnetic solves at this field)
    change: float             # last relative position change (the convergence measure)
    min_gap: float            # m
    history: list = field(default_factory=list)      # per iteration: (change, omega)
    observables: dict = field(default_factory=dict)  # model.observables(q)
    events: list = field(default_factory=list)       # model.check(q) events
    message: str = ""
    magnetic_info: dict = field(default_factory=dict)  # last magnetic solve: ndof, time, ...


@dataclass
class StaggeredSweep:
    """Result of :func:`staggered`: one :class:`StaggeredState` per attempted field."""

    states: list
    converged: bool           # every requested field converged
    message: str
    B_requested: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def B(self):
        return np.array([s.B for s in self.states])

    @property
    def iterations(self):
        return [s.iterations for s in self.states]

    @property
    def converged_flags(self):
        return [s.converged for s in self.states]

    def table(self):
        rows = []
        for s in self.states:
            row = {"B_T": s.B, "converged": s.converged, "iterations": s.iterations,
                   "change": s.change, "min_gap_m": s.min_gap}
            row.update(s.observables)
            rows.append(row)
        return rows


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------
def _check(model, load, B_values, rtol, atol, max_iter, relaxation, omega, omega_max, predictor,
           gap_floor, mech_max_iter):
    for attr in ("internal", "particle_positions", "particle_jacobian", "generalized_load", "q0", "n"):
        if not hasattr(model, attr):
            fail("model", "a magflex mechanics model (internal, particle_positions, "
                 "particle_jacobian, generalized_load, q0, n)", type(model).__name__)
    for attr in ("particles", "direction", "method", "options", "force_law"):
        if not hasattr(load, attr):
            fail("load", "a magflex.coupled.MagneticLoad", type(load).__name__)
    X0 = np.asarray(model.particle_positions(model.q0), float)
    Xl = np.asarray(load.particles.positions, float)
    if X0.shape != Xl.shape:
        fail("load.particles", f"the model's {X0.shape[0]} particles", f"{Xl.shape[0]} particles")
    R = np.asarray(load.particles.radii, float)
    if not np.allclose(X0, Xl, rtol=0, atol=1e-9 * float(R.max())):
        fail("load.particles", "the model's particles at the reference positions",
             "different centres")
    try:
        B = np.asarray(B_values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        fail("B_values", "a sequence of field magnitudes in T", B_values)
    if B.size == 0 or not np.all(np.isfinite(B)) or np.any(B < 0):
        fail("B_values", "a non-empty sequence of finite field magnitudes >= 0 (T)", B_values)
    if not (isinstance(rtol, (int, float)) and not isinstance(rtol, bool) and 0 < rtol < 1):
        fail("rtol", "a relative tolerance in (0, 1)", rtol)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        fail("max_iter", "a positive integer", max_iter)
    if isinstance(mech_max_iter, bool) or not isinstance(mech_max_iter, (int, np.integer)) \
            or mech_max_iter < 1:
        fail("mech_max_iter", "a positive integer", mech_max_iter)
    if relaxation not in RELAXATIONS:
        fail("relaxation", f"one of {', '.join(repr(r) for r in RELAXATIONS)}", relaxation)
    if predictor not in PREDICTORS:
        fail("predictor", f"one of {', '.join(repr(p) for p in PREDICTORS)}", predictor)
    if not (isinstance(omega, (int, float)) and np.isfinite(omega) and 0 < omega <= 2):
        fail("omega", "a relaxation factor in (0, 2]", omega)
    if not (isinstance(omega_max, (int, float)) and np.isfinite(omega_max) and omega_max >= 1):
        fail("omega_max", "a number >= 1 (upper bound of the Aitken factor)", omega_max)
    from ..design.particles import parse_gap

    Rmin = float(R.min())
    floor = parse_gap(gap_floor, Rmin) if isinstance(gap_floor, str) else float(gap_floor)
    atol_si = parse_gap(atol, Rmin) if isinstance(atol, str) else float(atol)
    if not (np.isfinite(atol_si) and atol_si > 0):
        fail("atol", "a positive length (m, '0.1 um' or '1e-6 R')", atol)
    if not (np.isfinite(floor) and floor >= 0):
        fail("gap_floor", "a non-negative length or 'x R'", gap_floor)
    return B, X0, R, floor, atol_si


# ---------------------------------------------------------------------------------------
# magnetostatics on one air mesh that moves with the particles (COMSOL's Moving Mesh)
# ---------------------------------------------------------------------------------------
class MovingMeshMagnetics:
    """NGSolve magnetostatics of the spheres on one air mesh that follows them (ALE).

    The mesh of :mod:`magflex.magnetics.fem` (``geometry="3d"``: air box, spheres, a force
    shell around each; curved elements of the FE order) is built once at the reference
    centres X0.  For centres X it is *deformed*, not rebuilt: the mesh displacement is
    d(x) = sum_i (X_i - X0_i) h_i(x), where h_i is harmonic in air and shells, 1 in sphere i,
    0 in the other spheres and on the box (Laplace mesh smoothing, as COMSOL's Moving Mesh
    does; the spheres move rigidly).  The field problem (total potential, phi = -H0.x on
    the box, nonlinear B-H by Newton on the co-energy with the exact linearisation, CG +
    BDDC on the condensed system) is then solved on the deformed mesh, warm-started from the
    previous solution (same dofs).  Forces and torques by Maxwell stress in the volume form
    F_i = -int T grad(psi_i) dV with the C2 radial cutoff psi_i of :mod:`magflex.magnetics.fem`
    about the *current* centre, of a fixed width (98% of the reference force-shell width),
    integrated over all of the air and shells: psi_i is 1 on sphere i and 0 on the others,
    which is all the formula needs; on the undeformed mesh this is the force of ``fem.solve``
    with a 2% narrower cutoff.  (A width that followed the current gaps or the moved shell
    vertices is a min() over neighbours or vertices: a kink in the forces at every
    symmetric configuration, measured as second differences 10% of the first ones; an
    interpolated cutoff carried by the mesh is not used either: its gradient does not
    vanish at the sphere surface, where the field error is largest -- measured +21% on the
    end forces.)  A gap that closes to within 5% of the cutoff width is refused.

    Because the topology is fixed, the forces are smooth functions of the positions (no
    remeshing noise), so the staggered iteration can be converged far below the
    discretisation error.  Limits: the deformation must stay small against the element
    sizes between neighbours (gaps closing by more than ~half their width distort the gap
    elements; the class refuses centres that would invert the mesh) and the field is uniform.

    Parameters: ``order``, ``maxh``, ``box``, ``shell``, ``rtol``, ``max_newton``,
    ``linear_rtol`` as for :func:`magflex.magnetics.fem.solve` (3D defaults: order 3, R/4, 20).
    """

    OPTIONS = ("order", "maxh", "box", "shell", "rtol", "max_newton", "linear_rtol")

    def __init__(self, particles, direction=(1.0, 0.0, 0.0), order=3, maxh=None, box=None,
                 shell=0.4, rtol=1e-8, max_newton=30, linear_rtol=1e-10):
        import ngsolve as ngs

        from ..magnetics import fem as mfem
        from ..validate import unit_vector

        field0 = UniformField(B=1.0, direction=direction)
        _, order, maxh, box, shell = mfem._check_inputs(particles, field0, order, maxh, box,
                                                        "stress", rtol, max_newton, "3d",
                                                        shell, linear_rtol)
        self.ngs, self.mfem = ngs, mfem
        self.particles = particles
        self.direction = unit_vector(direction, "direction")
        self.order, self.newton_rtol, self.max_newton = order, float(rtol), int(max_newton)
        self.shell = shell
        self.linear_rtol = float(linear_rtol)
        pos = np.asarray(particles.positions, float)
        Rsi = np.asarray(particles.radii, float)
        self.N = N = pos.shape[0]
        self.ell = ell = float(Rsi.max())
        self.c0 = pos.mean(axis=0)
        self.X0 = pos.copy()
        self.R = Rsi / ell
        P = (pos - self.c0) / ell
        span = float(np.max((pos + Rsi[:, None]).max(axis=0) - (pos - Rsi[:, None]).min(axis=0))) / ell
        box = 20.0 if box is None else box
        L = max(0.5 * box * span, 10.0)
        near, pairs = nearest_gaps(P, self.R)
        self.w = np.minimum(shell * near, 0.5 * self.R)
        hsurf = np.full(N, maxh / ell) if maxh is not None else 0.25 * self.R
        t = time.perf_counter()
        with ngs.TaskManager():
            self.mesh = mesh = ngs.Mesh(mfem._mesh_3d(P, self.R, L, hsurf, self.w, pairs, 0.25))
            mesh.Curve(order)
        self.mesh_time_s = time.perf_counter() - t
        self.P0 = P
        # mesh motion: harmonic h_i (order <= 2: the spheres move rigidly, so their curved
        # surfaces stay exact), deformation field
        Hh = ngs.H1(mesh, order=min(order, 2), dirichlet="outer")
        pdofs = [Hh.GetDofs(mesh.Materials(f"particle{i}_")) for i in range(N)]
        free = ngs.BitArray(Hh.FreeDofs())
        for b in pdofs:
            free &= ~b
        u, v = Hh.TnT()
        a = ngs.BilinearForm(ngs.grad(u) * ngs.grad(v) * ngs.dx)
        self.h = []
        with ngs.TaskManager():
            a.Assemble()
            inv = a.mat.Inverse(free, inverse="sparsecholesky")
            for i in range(N):
                g = ngs.GridFunction(Hh)
                g.Set(1.0, definedon=mesh.Materials(f"particle{i}_"))
                r = g.vec.CreateVector()
                r.data = -a.mat * g.vec
                g.vec.data += inv * r
                self.h.append(g.vec.FV().NumPy().copy())
        self.Vd = ngs.VectorH1(mesh, order=min(order, 2))
        self.deform = ngs.GridFunction(self.Vd)
        # potential
        self.fes = ngs.H1(mesh, order=order, dirichlet="outer")
        self.gfu = ngs.GridFunction(self.fes)
        h0 = self.direction
        self.gfu.Set(-(h0[0] * ngs.x + h0[1] * ngs.y + h0[2] * ngs.z), ngs.BND)
        self._warm = False
        self.solves = 0
        self.volume = float(sum(ngs.Integrate(ngs.CF(1.0), mesh,
                                              definedon=mesh.Materials(f"particle{i}_"))
                                for i in range(N)))
        self.info = {"ndof": int(self.fes.ndof), "n_elements": int(mesh.ne), "order": order,
                     "box_half_size_m": L * ell, "mesh_time_s": self.mesh_time_s,
                     "maxh": float(hsurf.min() * ell)}

    def _move(self, X):
        """Deform the mesh so that the spheres sit at X (m); refuses inverted elements."""
        ngs = self.ngs
        U = (np.asarray(X, float) - self.X0) / self.ell
        self.mesh.UnsetDeformation()
        for c in range(3):
            self.deform.components[c].vec.FV().NumPy()[:] = sum(U[i, c] * self.h[i]
                                                                 for i in range(self.N))
        # volume where the mesh map det(I + grad d) (reference gradient) falls below 0.1
        J = ngs.Det(ngs.Id(3) + ngs.Grad(self.deform))
        bad = float(ngs.Integrate(ngs.IfPos(J - 0.1, 0.0, 1.0), self.mesh, order=2 * self.order))
        if bad > 0:
            raise RuntimeError("the moved air mesh has (nearly) inverted elements: the particles "
                               "moved too far for a mesh of fixed topology (remesh instead)")
        self.mesh.SetDeformation(self.deform)

    def __call__(self, X, B):
        """(forces (N, 3) N, sphere torques (N, 3) N m, converged, message, info) at centres
        X (m) in the uniform field B (T) along the direction."""
        ngs, mfem = self.ngs, self.mfem
        t0 = time.perf_counter()
        N = self.N
        if B == 0.0:
            z = np.zeros((N, 3))
            return z, z.copy(), True, "zero field", dict(self.info, time_s=0.0)
        self._move(X)
        Hs = float(B) / MU0
        mesh, fes, gfu = self.mesh, self.fes, self.gfu
        laws = [mfem._Law(m, Hs) for m in self.particles.materials]
        preg = [mesh.Materials(f"particle{i}_") for i in range(N)]
        air = mesh.Materials("air|shell.*")
        u, v = fes.TnT()
        eps = 1e-10
        gu = ngs.grad(u)
        Hu = ngs.sqrt(ngs.InnerProduct(gu, gu) + eps * eps)
        K = ngs.BilinearForm(fes, condense=True)
        K += gu * ngs.grad(v) * ngs.dx(definedon=air)
        for i, law in enumerate(laws):
            K += (1 + law.chi_s(Hu, Hu)) * gu * ngs.grad(v) * ngs.dx(definedon=preg[i])
        pre = ngs.Preconditioner(K, "bddc")
        res = gfu.vec.CreateVector()
        if not self._warm:   # first call: linear solve with the isolated-sphere secant chi
            chi = {f"particle{i}_": law.secant_guess(1.0) for i, law in enumerate(laws)}
            a = ngs.BilinearForm(fes, condense=True)
            a += (1 + mesh.MaterialCF(chi, default=0.0)) * ngs.grad(u) * ngs.grad(v) * ngs.dx
            pa = ngs.Preconditioner(a, "bddc")
            with ngs.TaskManager():
                a.Assemble()
                a.Apply(gfu.vec, res)
                du = self._linear(a, pa, res)[0]
                gfu.vec.data -= du
        Escale = self.volume   # int_particles |H_applied / Hs|^2 dV (uniform field)

        def energy(gf):
            g = ngs.grad(gf)
            H2 = ngs.InnerProduct(g, g)
            Hr = ngs.sqrt(H2 + eps * eps)
            dens = {"air": 0.5 * H2}
            for i, law in enumerate(laws):
                dens[f"particle{i}_"] = 0.5 * H2 + law.M_integral(Hr)
                dens[f"shell{i}_"] = 0.5 * H2
            return mesh.MaterialCF(dens, default=0.0)

        gfn = ngs.GridFunction(fes)
        e_old, e_new = energy(gfu), energy(gfn)
        conv, msg, hist, _ = self.mfem.coenergy_newton(
            ngs, K, gfu, gfn, e_old, e_new, mesh, Escale, lambda A, r: self._linear(A, pre, r),
            self.max_newton, self.newton_rtol, 2 * self.order + 2)
        self._warm = conv
        # Maxwell stress, volume form, radial C2 cutoff about the current centre of a fixed
        # width per sphere (98% of its reference shell width), integrated over all of the
        # air and shells (the moved shell's outer surface need not contain the support).  A
        # width that followed the current gaps or shell vertices would be a min() over
        # neighbours / vertices: a kink in the forces at every symmetric configuration
        # (measured: second differences 10% of the first ones at order 2).  The support must
        # stay clear of the other spheres.
        H = -ngs.grad(gfu)
        T = ngs.OuterProduct(H, H) - 0.5 * ngs.InnerProduct(H, H) * ngs.Id(3)
        Pc = self.P0 + (np.asarray(X, float) - self.X0) / self.ell
        near, _ = nearest_gaps(Pc, self.R)
        w = 0.98 * self.w
        if np.any(w > 0.95 * near):
            i = int(np.argmax(w / near))
            self.mesh.UnsetDeformation()
            raise RuntimeError(
                f"the gap next to particle {i} closed to {near[i] * self.ell:.3g} m, below the "
                f"force cutoff width {w[i] * self.ell:.3g} m of the moving air mesh (remesh "
                "instead)")
        F = np.zeros((N, 3))
        Tq = np.zeros((N, 3))
        io = 2 * self.order + 2
        with ngs.TaskManager():
            for i in range(N):
                d = ngs.CF((ngs.x - Pc[i, 0], ngs.y - Pc[i, 1], ngs.z - Pc[i, 2]))
                rho = ngs.Norm(d)
                sr = (rho - self.R[i]) / w[i]
                dpsi = ngs.IfPos(1.0 - sr, -30.0 * sr * sr * (1 - sr) * (1 - sr) / w[i], 0.0)
                Tg = T * (d / rho * dpsi)
                F[i] = -np.array(ngs.Integrate(Tg, mesh, definedon=air, order=io))
                tq = ngs.CF((d[1] * Tg[2] - d[2] * Tg[1], d[2] * Tg[0] - d[0] * Tg[2],
                             d[0] * Tg[1] - d[1] * Tg[0]))
                Tq[i] = -np.array(ngs.Integrate(tq, mesh, definedon=air, order=io))
        self.mesh.UnsetDeformation()
        self.solves += 1
        Fs = MU0 * Hs ** 2 * self.ell ** 2
        info = dict(self.info, time_s=time.perf_counter() - t0, newton_history=hist)
        return F * Fs, Tq * Fs * self.ell, conv, msg, info

    def _linear(self, a, pre, rhs):
        """du with a du = rhs (condensed system + harmonic extension), CG + BDDC."""
        return self.mfem.condensed_solve(a, rhs, pre, self.linear_rtol)


# ---------------------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------------------
def staggered(model, load, B_values, rtol=1e-3, atol="1e-6 R", max_iter=40, relaxation="anderson",
              memory=6, omega=1.0, omega_max=10.0, predictor="secant", gap_floor="0.05 R",
              mech_max_iter=20, coupling_stiffness=None, callback=None, monitor=None,
              air_mesh="remesh"):
    """Segregated magneto-elastic sweep over ``B_values`` (T); see the module docstring.

    ``model``: a mechanics model (e.g. :class:`~magflex.mechanics.fem.FEMMechanics`).
    ``load``: a :class:`~magflex.coupled.MagneticLoad` (its ``method``/``options`` are passed
    to :func:`magflex.magnetics.solve` at every iteration, or its ``force_law`` is called).
    ``rtol``/``atol``: convergence test on the particle positions (module docstring).
    ``callback(state)`` is called after every field value, ``monitor(B, k, change, omega)``
    after every iteration.
    ``air_mesh``: for ``load.method == "fem"``, ``"remesh"`` (default: a fresh air mesh at
    every iteration through :func:`magflex.magnetics.solve`; ``load.options`` as for it) or
    ``"moving"`` (one mesh deformed with the particles, :class:`MovingMeshMagnetics`;
    ``load.options`` from its ``OPTIONS``).
    Returns :class:`StaggeredSweep`; a field value that does not converge is reported
    (``converged=False`` with its last good state and the reason) and ends the sweep.
    """
    B_all, X0, R, floor, atol_si = _check(model, load, B_values, rtol, atol, max_iter, relaxation,
                                          omega, omega_max, predictor, gap_floor, mech_max_iter)
    if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 1:
        fail("memory", "a positive integer (Anderson history length)", memory)
    if not (coupling_stiffness is None or callable(coupling_stiffness)
            or coupling_stiffness in COUPLINGS):
        fail("coupling_stiffness", "None, 'dipole', 'multipole' or a callable (X, B) -> (3N, 3N)",
             coupling_stiffness)
    if air_mesh not in AIR_MESHES:
        fail("air_mesh", f"one of {', '.join(repr(a) for a in AIR_MESHES)}", air_mesh)
    if air_mesh == "moving":
        if load.method != "fem" or load.force_law is not None:
            fail("air_mesh", "'remesh' unless load.method is 'fem' (a moving air mesh is a FEM "
                 "option)", air_mesh)
        unknown = set(load.options) - set(MovingMeshMagnetics.OPTIONS)
        if unknown:
            fail("load.options", f"options of the moving-mesh FEM ({', '.join(MovingMeshMagnetics.OPTIONS)})",
                 sorted(unknown))
    t_start = time.perf_counter()
    n = model.n
    Rmin = float(R.min())
    P = np.asarray(model.particle_jacobian(model.q0), float)
    trans = np.any(P != 0, axis=0)            # DOFs that move centres (lengths)
    scale = np.where(trans, Rmin, 1.0)        # scaled DOFs: R for lengths, rad for rotations
    stats = {"magnetic_solves": 0, "magnetic_time_s": 0.0, "mechanics_calls": 0,
             "mechanics_time_s": 0.0, "mechanics_newton": 0, "coupling_stiffness_evaluations": 0,
             "coupling_stiffness_time_s": 0.0}

    moving = None
    if air_mesh == "moving":
        t = time.perf_counter()
        moving = MovingMeshMagnetics(load.particles, load.direction, **load.options)
        stats["magnetic_setup_s"] = time.perf_counter() - t

    def magnetics(X, B):
        """(F, T, ok, message, info) at centres X in B * direction."""
        t = time.perf_counter()
        N = X.shape[0]
        if B == 0.0:
            z = np.zeros((N, 3))
            return z, z.copy(), True, "zero field", {}
        stats["magnetic_solves"] += 1
        try:
            if moving is not None:
                F, T, ok, msg, info = moving(X, B)
                info = {k: info[k] for k in ("ndof", "n_elements", "time_s", "order", "maxh")}
            elif load.force_law is not None:
                F, T, _ = load.force_law(X, B)
                F = np.asarray(F, float).reshape(N, 3)
                T = np.zeros((N, 3)) if T is None else np.asarray(T, float).reshape(N, 3)
                ok, msg, info = True, "force law", {}
            else:
                from ..magnetics import solve

                r = solve(load.particles.moved(X), UniformField(B=B, direction=load.direction),
                          method=load.method, **load.options)
                F, T, ok, msg = r.forces, r.sphere_torques, bool(r.converged), r.message
                info = {k: r.info[k] for k in ("ndof", "n_elements", "time_s", "order", "maxh")
                        if k in r.info}
                info["degree"] = r.degree
        finally:
            stats["magnetic_time_s"] += time.perf_counter() - t
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(T))):
            ok, msg = False, "the magnetic solve returned non-finite forces"
        return F, T, ok, msg, info

    def internal(q):
        t = time.perf_counter()
        try:
            return model.internal(q)
        finally:
            stats["mechanics_calls"] += 1
            stats["mechanics_time_s"] += time.perf_counter() - t

    def shorten(q, dq):
        """Largest fraction (1, 1/2, ...) of dq that keeps every gap above half its value."""
        if X0.shape[0] < 2:
            return dq
        g0 = pair_gaps(model.particle_positions(q), R)[2]
        lam = 1.0
        for _ in range(30):
            if np.all(pair_gaps(model.particle_positions(q + lam * dq), R)[2] > 0.5 * g0):
                return lam * dq
            lam *= 0.5
        return lam * dq

    pull_in = ("pull-in (no equilibrium nearby under load control: the dead-load mechanics "
               "state closes a gap below gap_floor {:.4g} R)")

    def mechanics(q, F, T, Kt=None, Xk=None):
        """Newton on f_int(q) = generalized_load(q, F + Kt (X(q) - Xk), T) from q (without
        ``Kt``: dead loads F, T).  Returns (q~, iterations, ok, message).

        Steps are capped at MAX_NEWTON_STEP (R, rad): under compressive dead loads the
        mechanical tangent can be indefinite (see the module docstring) and a full Newton step
        along a soft transverse mode can leave the neighbourhood of the equilibrium.
        Converged when the scaled step is below 1e-2 rtol of the particle displacement
        (at least 1e-9 R, the FEM's own Newton floor), or, in the quadratic range, when
        the predicted next step (step^3 / prev^2) is: the updated q is then accepted
        without another (expensive) evaluation."""
        prev, step, cut = None, math.inf, 0
        for it in range(1, mech_max_iter + 1):
            f, K = internal(q)
            if Kt is None:
                g = f - model.generalized_load(q, F, T)
            else:
                Fq = F + (Kt @ (model.particle_positions(q) - Xk).ravel()).reshape(F.shape)
                g = f - model.generalized_load(q, Fq, T)
                K = K - P.T @ Kt @ P
            try:
                dq = np.linalg.solve(K, -g)
            except np.linalg.LinAlgError:
                return q, it, False, "singular mechanical tangent"
            if not np.all(np.isfinite(dq)):
                return q, it, False, "non-finite mechanics Newton step"
            big = float(np.max(np.abs(dq / scale))) if n else 0.0
            if big > MAX_NEWTON_STEP:   # trust region: the dead-load problem may be indefinite
                dq = dq * (MAX_NEWTON_STEP / big)
            full = dq
            dq = shorten(q, dq)
            q = q + dq
            stats["mechanics_newton"] += 1
            cut = cut + 1 if np.any(dq != full) else 0
            if min_gap(model.particle_positions(q), R) < floor or cut >= 3:
                return q, it, False, pull_in.format(floor / Rmin)
            step = float(np.max(np.abs(dq / scale))) if n else 0.0
            disp = max(float(np.max(np.linalg.norm(model.particle_positions(q) - X0, axis=1))),
                       atol_si)
            tol = max(1e-2 * rtol * disp / Rmin, 1e-9)
            if step <= tol or (prev is not None and step < 1e-2 * prev
                               and step ** 3 / prev ** 2 <= tol):
                return q, it, True, ""
            prev = step
        return q, mech_max_iter, False, (f"mechanics Newton did not converge in {mech_max_iter} "
                                        f"iterations (last step {step:.3g} R)")

    def coupling(X, B):
        """Approximate magnetic stiffness dF/dX (3N, 3N) at X for the mechanics step."""
        t = time.perf_counter()
        stats["coupling_stiffness_evaluations"] += 1
        try:
            N = X.shape[0]
            if B == 0.0:
                return np.zeros((3 * N, 3 * N))
            if callable(coupling_stiffness):
                return np.asarray(coupling_stiffness(X, B), float).reshape(3 * N, 3 * N)
            from ..magnetics import solve

            f = UniformField(B=B, direction=load.direction)
            cols = np.nonzero(np.any(P != 0, axis=1))[0]
            # the solver's exact stiffness (multipole: of its own solution; dipole: of the model)
            opts = {"rtol": 1e-6} if coupling_stiffness == "multipole" else {}
            return solve(load.particles.moved(X), f, method=coupling_stiffness,
                         stiffness=[int(c) for c in cols], **opts).stiffness
        finally:
            stats["coupling_stiffness_time_s"] += time.perf_counter() - t

    def rel_change(Xa, Xb):
        disp = float(np.max(np.linalg.norm(Xb - X0, axis=1)))
        return float(np.max(np.linalg.norm(Xb - Xa, axis=1))) / max(disp, atol_si)

    breakdowns = numerical_breakdowns()
    done = []          # (B, q) of converged states: predictor data
    states = []
    ok_all, message = True, ""
    q_start = np.asarray(model.q0, float).copy()
    for jB, B in enumerate(B_all):
        B = float(B)
        # predictor ------------------------------------------------------------------
        q = q_start.copy()
        if predictor == "secant":
            hist = [(0.0, np.asarray(model.q0, float))] + done if not done or done[0][0] > 0 else done
            if len(hist) >= 2 and hist[-1][0] != hist[-2][0]:
                (Ba, qa), (Bb, qb) = hist[-2], hist[-1]
                s = (B ** 2 - Bb ** 2) / (Bb ** 2 - Ba ** 2)
                q = q + shorten(q, s * (qb - qa))
        history = []
        last_good = None   # (q~, F, T, change, info) of the last completed iteration
        conv, reason = False, ""
        w0 = float(omega) if relaxation != "none" else 1.0
        r_prev, w = None, w0
        res_h, out_h = [], []     # Anderson: residuals and mechanics outputs (scaled)
        Kt = None                 # coupling stiffness, frozen for this field value
        minfo = {}
        # on a failure at an extrapolated (predictor) or over-relaxed iterate, restart once
        # or twice from a known state: the last mechanics response (or the previous field)
        fallback, retries = q_start.copy(), 0
        extrapolated = predictor == "secant" and np.any(q != q_start)
        for k in range(1, max_iter + 1):
            X = model.particle_positions(q)
            g = min_gap(X, R)
            failure = None
            if g < floor:
                failure = pull_in.format(floor / Rmin)
            else:
                try:
                    F, T, okm, msgm, minfo = magnetics(X, B)
                    if not okm:
                        failure = f"magnetic solve did not converge: {msgm}"
                except OverlapError as exc:
                    failure = f"magnetic solve failed: {exc}"
                except breakdowns as exc:  # meshing / solver breakdown: report
                    failure = f"magnetic solve failed: {type(exc).__name__}: {exc}"
            if failure is None and coupling_stiffness is not None and Kt is None:
                try:
                    Kt = coupling(X, B)
                except breakdowns as exc:
                    failure = f"coupling stiffness failed: {type(exc).__name__}: {exc}"
            if failure is None:
                try:
                    qt, _, okk, msgk = mechanics(q, F, T, Kt, X)
                except (RuntimeError, np.linalg.LinAlgError, OverlapError,
                        MagflexInputError) as exc:
                    okk, msgk, qt = False, f"mechanics failed: {exc}", q
                if not okk:
                    failure = msgk
            if failure is not None:
                moved = np.any(q != fallback)
                if retries < 2 and moved and (extrapolated or relaxation != "none"):
                    retries += 1
                    history.append((math.nan, w))
                    q, r_prev, w, extrapolated = fallback.copy(), None, w0, False
                    res_h, out_h, Kt = [], [], None
                    continue
                reason = failure
                break
            Xt = model.particle_positions(qt)
            change = rel_change(X, Xt)
            last_good = (qt, F, T, change, minfo)
            r = (qt - q) / scale
            step = None
            if relaxation == "aitken" and r_prev is not None:
                dr = r - r_prev
                den = float(dr @ dr)
                if den > 0:
                    w = float(np.clip(-w * float(r_prev @ dr) / den, OMEGA_MIN, omega_max))
            elif relaxation == "anderson":
                res_h.append(r)
                out_h.append(qt / scale)
                del res_h[:-(memory + 1)], out_h[:-(memory + 1)]
                if len(res_h) >= 2:
                    dF = np.diff(np.array(res_h), axis=0).T
                    dG = np.diff(np.array(out_h), axis=0).T
                    gam = np.linalg.lstsq(dF, r, rcond=1e-10)[0]
                    step = (qt / scale - dG @ gam) - q / scale   # q_new = g - dG gamma
                    w = float("nan")
            history.append((change, w))
            if monitor is not None:
                monitor(B, k, change, w)
            if change <= rtol:
                conv = True
                break
            r_prev = r
            fallback = qt.copy()
            q = q + shorten(q, (w * r if step is None else step) * scale)
        else:
            reason = (f"no convergence in max_iter = {max_iter} iterations (last relative "
                      f"position change {last_good[3] if last_good else math.nan:.3g} > rtol "
                      f"{rtol:g})")
        # the state --------------------------------------------------------------------
        if last_good is None:   # nothing completed at this field: the previous state
            qs = q_start
            Xs = model.particle_positions(qs)
            F = T = np.full(X0.shape, np.nan)
            change = math.nan
        else:
            qs, F, T, change, minfo = last_good
            Xs = model.particle_positions(qs)
        obs, events = {}, []
        t_obs = time.perf_counter()
        try:
            obs = dict(model.observables(qs))
            events = [dict(e, B=B) for e in model.check(qs)]
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            events.append({"kind": "observables_failed", "B": B, "message": str(exc)})
        stats["mechanics_time_s"] += time.perf_counter() - t_obs
        msg = (f"converged in {len(history)} iterations (relative position change "
               f"{change:.2e} <= {rtol:g})" + (f", {retries} restart(s)" if retries else "")
               if conv else
               f"not converged at B = {B:.6g} T: {reason}; reported: the last good state")
        st = StaggeredState(B=B, q=np.array(qs, float), positions=np.array(Xs), forces=np.array(F),
                            torques=np.array(T), converged=conv, iterations=len(history),
                            change=float(change), min_gap=min_gap(Xs, R), history=history,
                            observables=obs, events=events, message=msg, magnetic_info=dict(minfo))
        states.append(st)
        if callback is not None:
            callback(st)
        if not conv:
            ok_all = False
            rest = B_all[jB + 1:]
            message = msg + (f"; fields not attempted: {np.array2string(rest, precision=4)} T"
                             if rest.size else "")
            break
        done.append((B, np.array(qs, float)))
        q_start = np.array(qs, float)
    if ok_all:
        message = (f"{len(states)} field values converged in "
                   f"{sum(s.iterations for s in states)} staggered iterations")
    run_info = dict(stats, time_s=time.perf_counter() - t_start, rtol=rtol, atol_m=atol_si,
                    relaxation=relaxation, predictor=predictor, method=load.method,
                    coupling_stiffness=(coupling_stiffness if not callable(coupling_stiffness)
                                        else "callable"),
                    air_mesh=air_mesh if load.method == "fem" else None,
                    options=dict(load.options), gap_floor_m=floor)
    return StaggeredSweep(states=states, converged=ok_all, message=message, B_requested=B_all,
                          info=run_info)


__all__ = ["staggered", "StaggeredSweep", "StaggeredState", "MovingMeshMagnetics", "RELAXATIONS",
           "PREDICTORS", "AIR_MESHES", "COUPLINGS"]
