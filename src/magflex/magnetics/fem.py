"""Finite-element magnetostatics (NGSolve) for permeable spheres: validation and nonlinear B-H.

Formulation
-----------
*Total* scalar potential phi, H = -grad phi, in a large air box around the particle
cloud; the unknown satisfies div(mu(H) grad phi) = 0 with the Dirichlet condition
phi = phi_applied on the outer boundary.  For a uniform field phi_applied = -H0.(x - c);
for a non-uniform field the applied potential is its degree-2 expansion about the cloud
centre c, phi_applied = -H(c).(x - c) - 1/2 (x - c).G (x - c) with G = grad H(c)
(symmetric, traceless), which is exact for uniform and uniform-gradient fields and
neglects the source curvature over the cloud otherwise (as the multipole solver does
over one particle).  The total potential needs no source term and, unlike a reduced
potential, does not lose digits inside high-permeability spheres (H is small there, but
phi is not the difference of two large numbers).

Everything is solved in units of the largest radius ``l`` and the field scale ``Hs``
(the largest applied |H| at a centre) so that Netgen's absolute tolerances are sane;
results are converted back to SI.

Geometry and mesh
-----------------
* ``geometry="3d"``: a cube of side ``box`` x (cloud extent) centred on the cloud
  (extent = largest side of the bounding box of the spheres), spheres and a thin
  conforming "stress shell" sphere of radius R_i + w_i around each particle, glued with
  ``netgen.occ`` and meshed with local mesh size ``maxh`` on the sphere surfaces (default
  R/4), 2 maxh inside the spheres, and ``min(maxh, gap/4)`` along the centre line of every
  pair closer than 2R (``RestrictHLine``).  Curved elements of the FE order
  (``mesh.Curve(order)``).  Linear systems: static condensation + CG with a BDDC
  preconditioner (robust to the mu jump because it is aligned with the element faces).
* ``geometry="axisymmetric"``: when every centre lies on one line parallel to a uniform
  field the problem is axisymmetric; it is solved on the half plane (z, r >= 0) of a
  cylinder of radius and half-length ``box`` x extent / 2 with weight 2 pi r.  The natural
  (Neumann) condition on the axis is the symmetry condition.  Mesh size ``maxh`` on the
  sphere arcs (default R/10), ``min(maxh, gap/10)`` in the gaps, sparse Cholesky.
* ``geometry="auto"`` (default) picks axisymmetric when it applies, else 3d.

Box truncation: the error falls like the dipole image, ~ (R / half-size)^3; defaults box 20
in 3D, box 80 in the axisymmetric model (cheap there).  Accuracy against the multipole
solver: README (validation) and ``benchmarks/bench_fem_vs_multipole.py``.

Materials
---------
* linear (``material.linear`` True, e.g. :class:`LinearMaterial`): mu_r = mu_r_initial,
  one linear solve.
* :class:`FrohlichKennelly`: closed form in CoefficientFunctions,
  M_integral = Ms a (t - log(1 + t)), t = H/a, a = Ms/chi0 (a series for t < 1e-3).
* :class:`BHTable`: M(H) from the table's monotone PCHIP curve sampled on a refined grid
  and interpolated piecewise linearly (ramp functions), constant beyond the last point;
  M_integral is then piecewise quadratic.  The sampling error is reported in
  ``info["bh_sampling_error"]`` (max |M_pchip - M_linear| / max M at the mid-points).
* Anything else raises :class:`MagflexInputError`.

Nonlinear materials: Newton's method on the convex energy (co-energy functional)
Pi(phi) = int mu0 (|H|^2/2 + M_integral(|H|)) dV (particle term inside spheres only)
(|H| regularized as sqrt(|H|^2 + 1e-20 Hs^2)).  The residual is the form
int (1 + M(H)/H) grad phi . grad v, written in the trial function so that NGSolve's
``AssembleLinearization`` gives its exact derivative, mu0[(1 + M/H) I + (dM/dH - M/H) h h^T],
on the same quadrature (quadratic convergence); an Armijo line search on Pi while far from
the solution; the stopping test ``residual = sqrt(lambda^2 / E) < rtol`` where lambda^2
is the Newton decrement (energy-norm size of the Newton step) and E the applied-field
energy in the particles.  The initial guess is the linear solve with each sphere's
secant permeability at its isolated-sphere interior field (H_in + M(H_in)/3 = H0).
Non-convergence is reported (``converged=False``), never raised.  ``residual`` is the
last Newton decrement (nonlinear), the CG relative residual (3D linear) or 0 (direct
solve); ``iterations`` counts Newton steps (nonlinear) or CG iterations (3D linear).

Outputs
-------
* Forces: Maxwell stress in the "volume" (eggshell) form F_k = -int_shell T_kl d_l psi dV
  with T = mu0 (H H - |H|^2 I / 2) in air and psi(rho) = 1 - (10 s^3 - 15 s^4 + 6 s^5),
  s = (rho - R)/w, a C2 cutoff that is 1 on the sphere and 0 at rho = R + w.  The shell
  is a mesh region of its own (so the integrand is smooth on every element) with
  w_i = ``shell`` x (gap to the nearest neighbour), default 0.4, at most R/2; the shells of
  neighbours never touch.  Sphere torques about the centre: T_k = -int eps_kij r_i T_jl
  d_l psi dV (zero by symmetry in the axisymmetric model).
* Moments: m_i = int_sphere M dV, M = (M(|H|)/|H|) H.
* Co-energy relative to the field without particles, at fixed boundary potential:
  W' = int_box [w'(H) - w'(H_applied)] dV, w' = mu0 (|H|^2/2 + M_integral(|H|)); for linear
  materials this equals (mu0/2) int_particles M.H_applied dV exactly at the discrete level
  (that is what is computed then).  The force is +dW'/dx_i at fixed applied field.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..design.materials import BHTable, FrohlichKennelly, MagneticMaterial
from ..errors import MagflexInputError, MissingDependencyError
from ..fields import AppliedField, as_field
from ..geometry import collinear_axis, nearest_gaps
from ..units import MU0, to_si
from ..validate import fail
from .result import MagneticResult, assembly_torque

SHELL_H = 1.5
GEOMETRIES = ("auto", "3d", "axisymmetric")
FORCE_METHODS = ("stress",)


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------
def _check_inputs(particles, field, order, maxh, box, force, newton_rtol, max_newton, geometry,
                  shell, linear_rtol):
    for attr in ("positions", "radii", "materials"):
        if not hasattr(particles, attr):
            fail("particles", "a magflex Particles object", type(particles).__name__)
    field = as_field(field)
    if not isinstance(field, AppliedField):
        fail("field", "an AppliedField", field)
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
        fail("order", "an integer polynomial order from 1 to 8", order)
    if maxh is not None:
        maxh = float(to_si(maxh, "length", "maxh"))
        if not maxh > 0:
            fail("maxh", "a positive length (mesh size on the sphere surfaces)", maxh)
    if box is not None:
        try:
            box = float(box)
        except (TypeError, ValueError):
            fail("box", "a number: box side as a multiple of the particle-cloud extent", box)
        if not (np.isfinite(box) and box >= 3.0):
            fail("box", "a number >= 3 (box side / cloud extent; >= 15 recommended)", box)
    if force not in FORCE_METHODS:
        fail("force", f"one of {', '.join(FORCE_METHODS)}", force)
    if geometry not in GEOMETRIES:
        fail("geometry", f"one of {', '.join(repr(g) for g in GEOMETRIES)}", geometry)
    for name, val in (("rtol", newton_rtol), ("linear_rtol", linear_rtol)):
        if not (isinstance(val, (int, float)) and np.isfinite(val) and 0 < val < 1):
            fail(name, "a relative tolerance in (0, 1)", val)
    if isinstance(max_newton, bool) or not isinstance(max_newton, (int, np.integer)) or max_newton < 1:
        fail("max_newton", "a positive integer", max_newton)
    if not (isinstance(shell, (int, float)) and 0.05 <= shell <= 0.45):
        fail("shell", "a fraction of the nearest gap in [0.05, 0.45] (stress-shell width)", shell)
    for i, m in enumerate(particles.materials):
        if not isinstance(m, MagneticMaterial):
            fail(f"material[{i}]", "a MagneticMaterial", m)
        if not (m.linear or isinstance(m, (FrohlichKennelly, BHTable))):
            raise MagflexInputError(
                f"Input material[{i}] ({type(m).__name__}) is not supported by method='fem': "
                "it supports linear materials, FrohlichKennelly and BHTable (the B-H law must "
                "be written as NGSolve coefficient functions)")
    return field, int(order), maxh, box, float(shell)


# ---------------------------------------------------------------------------------------
# material laws as CoefficientFunctions (non-dimensional: H, M in units of Hs)
# ---------------------------------------------------------------------------------------
class _Law:
    """M(H), M/H, dM/dH and int_0^H M as CoefficientFunctions of the field magnitude."""

    def __init__(self, mat: MagneticMaterial, Hs: float):
        self.mat, self.Hs = mat, Hs
        self.linear = bool(mat.linear)
        self.sampling_error = 0.0
        if self.linear:
            self.chi = float(mat.mu_r_initial) - 1.0
        elif isinstance(mat, FrohlichKennelly):
            self.chi0, self.Ms = float(mat.chi0), float(mat.Ms) / Hs
            self.a = self.Ms / self.chi0
        else:  # BHTable
            self._tabulate(mat, Hs)

    def _tabulate(self, mat: BHTable, Hs):
        Ht = np.asarray(mat.H_table, float)
        pts = [Ht[0]]
        for h0, h1 in zip(Ht[:-1], Ht[1:]):  # refine each table interval
            k = max(1, min(16, int(np.ceil(96 / (len(Ht) - 1)))))
            pts.extend(np.linspace(h0, h1, k + 1)[1:])
        h = np.array(pts)
        M = np.asarray(mat.M(h), float)
        slopes = np.diff(M) / np.diff(h)
        c = np.empty(len(h))
        c[0] = slopes[0]
        c[1:-1] = np.diff(slopes)
        c[-1] = -slopes[-1]  # constant (saturated) beyond the last point
        mid = 0.5 * (h[:-1] + h[1:])
        Mlin = 0.5 * (M[:-1] + M[1:])
        self.sampling_error = float(np.max(np.abs(np.asarray(mat.M(mid)) - Mlin)) /
                                    max(float(np.max(M)), 1e-300))
        keep = np.abs(c) > 1e-14 * np.max(np.abs(c))
        keep[0] = True
        self.knots, self.coef = h[keep] / Hs, c[keep]

    # magnitudes --------------------------------------------------------------------
    def M(self, H):
        from ngsolve import IfPos
        if self.linear:
            return self.chi * H
        if hasattr(self, "chi0"):
            return self.chi0 * self.Ms * H / (self.Ms + self.chi0 * H)
        out = self.coef[0] * H
        for hk, ck in zip(self.knots[1:], self.coef[1:]):
            out = out + ck * IfPos(H - hk, H - hk, 0.0)
        return out

    def chi_s(self, H, Hr):
        """Secant susceptibility M/H (finite at H = 0)."""
        from ngsolve import IfPos
        if self.linear:
            return self.chi + 0 * H
        if hasattr(self, "chi0"):
            return self.chi0 * self.Ms / (self.Ms + self.chi0 * H)
        out = self.coef[0] + 0 * H
        for hk, ck in zip(self.knots[1:], self.coef[1:]):
            out = out + ck * IfPos(H - hk, (H - hk) / Hr, 0.0)
        return out

    def chi_d(self, H):
        from ngsolve import IfPos
        if self.linear:
            return self.chi + 0 * H
        if hasattr(self, "chi0"):
            return self.chi0 * self.Ms ** 2 / (self.Ms + self.chi0 * H) ** 2
        out = self.coef[0] + 0 * H
        for hk, ck in zip(self.knots[1:], self.coef[1:]):
            out = out + ck * IfPos(H - hk, 1.0, 0.0)
        return out

    def M_integral(self, H):
        from ngsolve import IfPos, log
        if self.linear:
            return 0.5 * self.chi * H * H
        if hasattr(self, "chi0"):
            t = H / self.a
            series = t * t * (0.5 - t * (1 / 3 - t * (0.25 - t * 0.2)))
            exact = t - log(1 + t)
            return self.Ms * self.a * IfPos(t - 1e-3, exact, series)
        out = 0.5 * self.coef[0] * H * H
        for hk, ck in zip(self.knots[1:], self.coef[1:]):
            out = out + 0.5 * ck * IfPos(H - hk, (H - hk) * (H - hk), 0.0)
        return out

    # numpy versions for the initial guess ----------------------------------------------
    def secant_guess(self, H0: float) -> float:
        """chi = M/H at the isolated-sphere interior field (H + M(H)/3 = H0), H0 in Hs."""
        if self.linear:
            return self.chi
        Hd = H0 * self.Hs
        lo, hi = 0.0, Hd
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if mid + float(self.mat.M(np.array(mid))) / 3.0 > Hd:
                hi = mid
            else:
                lo = mid
        h = max(0.5 * (lo + hi), 1e-300)
        return float(self.mat.M(np.array(h))) / h if Hd > 0 else float(self.mat.mu_r_initial) - 1


# ---------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------
def _mesh_3d(pos, R, L, hsurf, w, pairs, hgap_fac, grading=0.3):
    from netgen.meshing import MeshingParameters, Pnt as MPnt
    from netgen.occ import Box, Glue, OCCGeometry, Pnt, Sphere

    box = Box(Pnt(-L, -L, -L), Pnt(L, L, L))
    box.faces.name = "outer"
    spheres, shells = [], []
    for i, (c, r) in enumerate(zip(pos, R)):
        s = Sphere(Pnt(*c), r)
        s.faces.name = f"sphere{i}_"
        s.faces.maxh = hsurf[i]
        s.solids.name = f"particle{i}_"
        s.solids.maxh = min(2.0 * hsurf[i], r)
        sh = Sphere(Pnt(*c), r + w[i])
        sh.faces.maxh = SHELL_H * hsurf[i]
        spheres.append(s)
        shells.append(sh)
    air, rings = _air_and_shells(box, spheres, shells, "solids")
    geo = OCCGeometry(Glue([air] + rings + spheres))
    mp = MeshingParameters(maxh=L / 3.0, grading=grading)
    for i, j, g in pairs:
        u = (pos[j] - pos[i]) / np.linalg.norm(pos[j] - pos[i])
        a, b = pos[i] + R[i] * u, pos[j] - R[j] * u
        h = min(hsurf[i], hsurf[j], hgap_fac * g)
        mp.RestrictHLine(MPnt(*a), MPnt(*b), h)
    return geo.GenerateMesh(mp=mp)


def _air_and_shells(domain, cores, shells, kind):
    """Named force-shell regions (shell minus particle) and the air (domain minus all
    shells); ``kind`` is "solids" (3D) or "faces" (axisymmetric)."""
    rings = []
    for i, (sh, core) in enumerate(zip(shells, cores)):
        ring = sh - core
        getattr(ring, kind).name = f"shell{i}_"
        rings.append(ring)
    allsh = shells[0]
    for sh in shells[1:]:
        allsh = allsh + sh
    air = domain - allsh
    getattr(air, kind).name = "air"
    return air, rings


def _mesh_axi(z, R, L, hsurf, w, pairs, hgap_fac, grading=0.25):
    from netgen.meshing import MeshingParameters, Pnt as MPnt
    from netgen.occ import Glue, OCCGeometry, WorkPlane, X, Y

    rect = WorkPlane().MoveTo(-L, 0).Rectangle(2 * L, L).Face()
    rect.edges.name = "outer"
    rect.edges.Min(Y).name = "axis"
    disks, shells = [], []
    for i, (zi, r) in enumerate(zip(z, R)):
        d = WorkPlane().MoveTo(zi, 0).Circle(r).Face() * rect
        d.faces.name = f"particle{i}_"
        d.faces.maxh = min(2.0 * hsurf[i], r)
        d.edges.Max(Y).name = f"sphere{i}_"
        d.edges.maxh = hsurf[i]
        s = WorkPlane().MoveTo(zi, 0).Circle(r + w[i]).Face() * rect
        s.edges.maxh = 1.5 * hsurf[i]
        disks.append(d)
        shells.append(s)
    air, rings = _air_and_shells(rect, disks, shells, "faces")
    geo = OCCGeometry(Glue([air] + rings + disks), dim=2)
    mp = MeshingParameters(maxh=L / 4.0, grading=grading)
    for i, j, g in pairs:
        lo, hi = (i, j) if z[i] < z[j] else (j, i)
        a, b = z[lo] + R[lo], z[hi] - R[hi]
        h = min(hsurf[i], hsurf[j], hgap_fac * g)
        mp.RestrictHLine(MPnt(a, 0, 0), MPnt(b, 0, 0), h)
    return geo.GenerateMesh(mp=mp)


# ---------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------
def condensed_solve(a, rhs, pre=None, tol=1e-10, direct_freedofs=None):
    """du with a du = rhs for a statically condensed bilinear form ``a`` (``rhs``: the full
    residual vector): the coupling dofs by CG with the preconditioner ``pre`` (or sparse
    Cholesky on ``direct_freedofs``), then the harmonic extension and the inner solve.
    Returns (du, iterations, ok, relative residual)."""
    r = rhs.CreateVector()
    r.data = rhs
    r.data += a.harmonic_extension_trans * r
    du = rhs.CreateVector()
    if direct_freedofs is not None:
        inv = a.mat.Inverse(direct_freedofs, inverse="sparsecholesky")
        du.data = inv * r
        its, ok, res = 1, True, 0.0
    else:
        from ngsolve.krylovspace import CGSolver

        inv = CGSolver(a.mat, pre.mat, tol=tol, maxiter=2000)
        du.data = inv * r
        its = inv.iterations
        rs = inv.residuals
        res = float(rs[-1] / rs[0]) if len(rs) and rs[0] else 0.0
        ok = bool(res <= 10 * tol)
    du.data += a.harmonic_extension * du
    du.data += a.inner_solve * rhs
    return du, its, ok, res


def coenergy_newton(ngs, K, gfu, gfn, e_old, e_new, mesh, Escale, solve, max_newton, newton_rtol,
                    intorder, weight=1.0):
    """Newton on the (convex) magnetic co-energy for the potential ``gfu`` (updated in place).

    ``K``: the nonlinear form (Apply = residual, AssembleLinearization = its exact
    derivative); ``e_old``/``e_new``: energy densities of ``gfu``/``gfn`` (``gfn`` is scratch);
    ``solve(K, res)`` -> (du, its, ok, relative residual).  Armijo line search on the energy
    (a pointwise difference: no cancellation); close to the solution (residual < 1e-4, the
    quadratic range) full steps are taken, since the energy decrease is then below the
    quadrature round-off.  Converged when sqrt(du . res / Escale) < newton_rtol.
    Returns (converged, message, history [(step, residual, alpha, linear its)], linear its)."""
    res = gfu.vec.CreateVector()
    hist, lin, resid = [], 0, float("nan")
    for k in range(1, max_newton + 1):
        with ngs.TaskManager():
            K.AssembleLinearization(gfu.vec)
            K.Apply(gfu.vec, res)
            du, its, ok, lres = solve(K, res)
        lin += its
        lam2 = float(ngs.InnerProduct(du, res))
        if not np.isfinite(lam2):
            return False, f"Newton step {k} produced a non-finite update", hist, lin
        resid = math.sqrt(max(lam2, 0.0) / Escale)
        alpha = 1.0
        for _ in range(30 if resid > 1e-4 else 0):
            gfn.vec.data = gfu.vec - alpha * du
            dE = float(ngs.Integrate((e_new - e_old) * weight, mesh, order=intorder))
            if dE <= -1e-4 * alpha * lam2:
                break
            alpha *= 0.5
        gfn.vec.data = gfu.vec - alpha * du
        gfu.vec.data = gfn.vec
        hist.append((k, resid, alpha, its))
        if not ok:
            return (False, f"the linear solve in Newton step {k} did not converge (residual {lres:.2e})",
                    hist, lin)
        if resid < newton_rtol:
            return True, f"Newton converged in {k} steps: residual {resid:.2e} < {newton_rtol:g}", hist, lin
    return (False, f"Newton did not converge in {max_newton} steps: residual {resid:.2e} > "
            f"newton_rtol {newton_rtol:g}", hist, lin)


def solve(particles, field, order: int = 3, maxh=None, box: float | None = None, force: str = "stress",
          rtol: float = 1e-8, max_newton: int = 30, geometry: str = "auto",
          shell: float = 0.4, linear_rtol: float = 1e-10):
    """NGSolve magnetostatics of the spheres in ``field``; see the module docstring.

    Parameters
    ----------
    order : polynomial order of the H1 space and of the curved geometry (default 3).
    maxh : mesh size on the sphere surfaces (m or "20 um"); default R/4 in 3D, R/10
        in the axisymmetric model.  Gaps get min(maxh, gap/4) (3D) or min(maxh, gap/10).
    box : side of the air box as a multiple of the cloud extent; default (None) 20 in 3D
        and 80 in the axisymmetric model (where a large box costs almost nothing).
    force : "stress" (Maxwell stress, volume form over a shell around each sphere).
    rtol, max_newton : stopping test (relative energy-norm residual) and iteration limit of the nonlinear solve.
    geometry : "auto" (axisymmetric when the centres lie on a line parallel to a
        uniform field, else 3d), "3d" or "axisymmetric".
    shell : stress-shell width as a fraction of the nearest surface gap (<= R/2).
    linear_rtol : relative residual of the CG solves (3D).
    """
    t0 = time.perf_counter()
    field, order, maxh, box, shell = _check_inputs(particles, field, order, maxh, box, force,
                                                   rtol, max_newton, geometry, shell,
                                                   linear_rtol)
    pos = np.asarray(particles.positions, float)
    Rsi = np.asarray(particles.radii, float)
    N = pos.shape[0]
    c = pos.mean(axis=0)
    Hc = field.H(pos)
    Hs = float(np.max(np.linalg.norm(Hc, axis=1)))
    Gc = field.grad_H(c[None, :])[0]
    Hcc = field.H(c[None, :])[0]
    ell = float(Rsi.max())
    if Hs == 0.0:
        Hs = float(np.max(np.abs(Gc)) * ell) if np.any(Gc) else 0.0

    # which model ----------------------------------------------------------------------
    uniform = bool(getattr(field, "uniform", False)) or (not np.any(Gc) and
                                                        np.allclose(Hc, Hc[0], rtol=1e-12, atol=0))
    if N == 1:
        axis = Hcc / np.linalg.norm(Hcc) if np.linalg.norm(Hcc) > 0 else None
    else:
        axis = collinear_axis(pos, rtol=1e-9)
    axi_ok = uniform and axis is not None and np.linalg.norm(Hcc) > 0 and \
        np.linalg.norm(np.cross(axis, Hcc / np.linalg.norm(Hcc))) <= 1e-9
    if geometry == "axisymmetric" and not axi_ok and Hs > 0:
        raise MagflexInputError(
            "Input geometry='axisymmetric' needs a uniform field parallel to the line through "
            "all particle centres; instead the " +
            ("field is not uniform" if not uniform else
             "centres are not collinear" if axis is None else
             f"field direction {np.round(Hcc / np.linalg.norm(Hcc), 6).tolist()} is not along "
             f"the line {np.round(axis, 6).tolist()}") + "; use geometry='3d'")
    use_axi = axi_ok if geometry == "auto" else geometry == "axisymmetric"

    if Hs == 0.0:  # no field: nothing is magnetized
        z3 = np.zeros((N, 3))
        return MagneticResult("fem", z3, z3.copy(), z3.copy(), np.zeros(3), c, 0.0, True,
                              "zero applied field", degree=None, iterations=0,
                              info={"ndof": 0, "maxh": maxh, "order": order, "time_s": 0.0,
                                    "geometry": "axisymmetric" if use_axi else "3d"})

    try:
        import ngsolve as ngs
        from netgen.libngpy._meshing import NgException
    except ImportError:  # optional dependency
        raise MissingDependencyError("NGSolve", "fem", "method='fem'") from None

    laws = [_Law(m, Hs) for m in particles.materials]
    linear = all(law.linear for law in laws)

    # non-dimensional geometry -----------------------------------------------------------
    R = Rsi / ell
    P = (pos - c) / ell
    span = float(np.max((pos + Rsi[:, None]).max(axis=0) - (pos - Rsi[:, None]).min(axis=0))) / ell
    if box is None:
        box = 80.0 if use_axi else 20.0
    L = max(0.5 * box * span, 10.0)  # half-size of the box (>= 10 radii)
    near, pairs = nearest_gaps(P, R)
    w = np.minimum(shell * near, 0.5 * R)
    if use_axi:
        default_h, hgap_fac = 0.1, 0.1
    else:
        default_h, hgap_fac = 0.25, 0.25
    hsurf = (np.full(N, maxh / ell) if maxh is not None else default_h * R)

    tm = time.perf_counter()
    with ngs.TaskManager():
        if use_axi:
            u_ax = axis * np.sign(np.dot(axis, Hcc))  # field along +u
            zc = P @ u_ax
            ngmesh = _mesh_axi(zc, R, L, hsurf, w, pairs, hgap_fac)
        else:
            ngmesh = _mesh_3d(P, R, L, hsurf, w, pairs, hgap_fac)
        mesh = ngs.Mesh(ngmesh)
        mesh.Curve(order)
    t_mesh = time.perf_counter() - tm

    X = ngs.x, ngs.y, ngs.z
    if use_axi:
        weight = 2 * math.pi * ngs.y
        Ha = ngs.CF((1.0, 0.0))  # H_applied / Hs in (z, r)
        phi_a = -ngs.x
        dim = 2
    else:
        weight = ngs.CF(1.0)
        h0 = Hcc / Hs
        Gn = 0.5 * (Gc + Gc.T) * ell / Hs
        phi_a = -(h0[0] * X[0] + h0[1] * X[1] + h0[2] * X[2])
        Ha_c = []
        for a in range(3):
            Ha_c.append(h0[a] + Gn[a, 0] * X[0] + Gn[a, 1] * X[1] + Gn[a, 2] * X[2])
        if np.any(Gn):
            phi_a = phi_a - 0.5 * sum(Gn[a, b] * X[a] * X[b] for a in range(3) for b in range(3))
        Ha = ngs.CF(tuple(Ha_c))
        dim = 3

    fes = ngs.H1(mesh, order=order, dirichlet="outer")
    u, v = fes.TnT()
    gfu = ngs.GridFunction(fes)
    gfu.Set(phi_a, ngs.BND)
    pregions = [mesh.Materials(f"particle{i}_") for i in range(N)]
    air_region = mesh.Materials("air|shell.*")
    intorder = 2 * order + 2

    def Hcf(gf):
        return -ngs.grad(gf)

    state = {"its": 0, "res": 0.0, "ok": True, "msg": ""}

    def linear_solve(a, rhs, pre=None):
        return condensed_solve(a, rhs, pre, linear_rtol, fes.FreeDofs(True) if use_axi else None)

    # 1) linear solve (exact for linear materials, initial guess otherwise) -------------
    chi_lin = {}
    for i, law in enumerate(laws):
        chi_lin[f"particle{i}_"] = law.chi if law.linear else law.secant_guess(
            float(np.linalg.norm(Hc[i])) / Hs)
    ts = time.perf_counter()
    with ngs.TaskManager():
        chi_cf = mesh.MaterialCF(chi_lin, default=0.0)
        a = ngs.BilinearForm(fes, condense=True)
        a += (1 + chi_cf) * ngs.grad(u) * ngs.grad(v) * weight * ngs.dx
        pre = None if use_axi else ngs.Preconditioner(a, "bddc")
        a.Assemble()
        # full residual of the boundary lift (Apply uses the uncondensed element operator
        # on the same quadrature as the matrix; the condensed a.mat acts on coupling dofs)
        rvec = gfu.vec.CreateVector()
        a.Apply(gfu.vec, rvec)
        rvec *= -1.0
        du, its, ok, res = linear_solve(a, rvec, pre)
        gfu.vec.data += du
    state.update(its=its, res=res, ok=ok)
    newton_hist = []

    # 2) Newton for saturating materials --------------------------------------------------
    if not linear:
        eps = 1e-10
        gfn = ngs.GridFunction(fes)

        def parts(gf):
            g = ngs.grad(gf)
            H2 = ngs.InnerProduct(g, g)
            Hr = ngs.sqrt(H2 + eps * eps)
            return g, H2, Hr

        # nonlinear form in the trial function: Apply = residual, AssembleLinearization =
        # its exact (automatic) derivative on the same quadrature rule
        gu = ngs.grad(u)
        Hu = ngs.sqrt(ngs.InnerProduct(gu, gu) + eps * eps)
        K = ngs.BilinearForm(fes, condense=True)
        K += gu * ngs.grad(v) * weight * ngs.dx(definedon=air_region)
        for i, law in enumerate(laws):
            K += (1 + law.chi_s(Hu, Hu)) * gu * ngs.grad(v) * weight * ngs.dx(definedon=pregions[i])
        Kpre = None if use_axi else ngs.Preconditioner(K, "bddc")

        def energy_density(gf):
            gg, gH2, gHr = parts(gf)
            dens = {"air": 0.5 * gH2}
            for i, law in enumerate(laws):
                dens[f"particle{i}_"] = 0.5 * gH2 + law.M_integral(gHr)
            for i in range(N):
                dens[f"shell{i}_"] = 0.5 * gH2
            return mesh.MaterialCF(dens, default=0.0)

        e_old, e_new = energy_density(gfu), energy_density(gfn)
        Escale = sum(float(ngs.Integrate(ngs.InnerProduct(Ha, Ha) * weight, mesh,
                                         definedon=pregions[i])) for i in range(N))
        total_lin = its
        try:
            converged_nl, msg, newton_hist, lin = coenergy_newton(
                ngs, K, gfu, gfn, e_old, e_new, mesh, Escale,
                lambda A, r: linear_solve(A, r, Kpre), max_newton, rtol, intorder, weight)
            total_lin += lin
            if newton_hist:
                state.update(res=newton_hist[-1][1])
        except (NgException, ArithmeticError, np.linalg.LinAlgError) as exc:
            # numerical breakdown (NGSolve's own error, a singular or overflowing step):
            # reported as not converged, not raised
            converged_nl, msg = False, f"Newton iteration failed: {exc}"
        state.update(its=len(newton_hist), ok=converged_nl, msg=msg, lin_its=total_lin)
    t_solve = time.perf_counter() - ts

    # 3) observables ------------------------------------------------------------------------
    H = Hcf(gfu)
    Hmag = ngs.sqrt(ngs.InnerProduct(H, H) + 1e-20)
    T = ngs.OuterProduct(H, H) - 0.5 * ngs.InnerProduct(H, H) * ngs.Id(dim)
    F = np.zeros((N, 3))
    Tq = np.zeros((N, 3))
    m = np.zeros((N, 3))
    with ngs.TaskManager():
        for i in range(N):
            if use_axi:
                d = ngs.CF((ngs.x - zc[i], ngs.y))
            else:
                d = ngs.CF((ngs.x - P[i, 0], ngs.y - P[i, 1], ngs.z - P[i, 2]))
            rho = ngs.Norm(d)
            s = (rho - R[i]) / w[i]
            dpsi = -30.0 * s * s * (1 - s) * (1 - s) / w[i]
            gpsi = d / rho * dpsi
            shell_r = mesh.Materials(f"shell{i}_")
            Tg = T * gpsi
            f = -np.array(ngs.Integrate(Tg * weight, mesh, definedon=shell_r, order=intorder))
            law = laws[i]
            Mvec = law.chi_s(Hmag, Hmag) * H
            mi = np.array(ngs.Integrate(Mvec * weight, mesh, definedon=pregions[i], order=intorder))
            if use_axi:
                F[i] = f[0] * u_ax
                m[i] = mi[0] * u_ax
            else:
                F[i] = f
                m[i] = mi
                tq = ngs.CF((d[1] * Tg[2] - d[2] * Tg[1], d[2] * Tg[0] - d[0] * Tg[2],
                             d[0] * Tg[1] - d[1] * Tg[0]))
                Tq[i] = -np.array(ngs.Integrate(tq, mesh, definedon=shell_r, order=intorder))
        if linear:
            W = 0.5 * float(sum(ngs.Integrate(chi_lin[f"particle{i}_"] * ngs.InnerProduct(H, Ha)
                                              * weight, mesh, definedon=pregions[i],
                                              order=intorder) for i in range(N)))
        else:
            W = float(ngs.Integrate((energy_density(gfu) - 0.5 * ngs.InnerProduct(Ha, Ha)) * weight,
                                    mesh, order=intorder))

    Fs = MU0 * Hs ** 2 * ell ** 2
    forces = F * Fs
    sphere_T = Tq * Fs * ell
    moments = m * Hs * ell ** 3
    W *= MU0 * Hs ** 2 * ell ** 3
    torque, center = assembly_torque(pos, forces, sphere_T)

    if linear:
        converged = bool(state["ok"])
        message = ("linear solve: " + ("direct sparse Cholesky" if use_axi else
                                       f"CG+BDDC converged in {state['its']} iterations")
                   if converged else f"linear CG solve did not converge (residual {state['res']:.2e})")
    else:
        converged, message = bool(state["ok"]), state["msg"]
    fmax = float(np.max(np.linalg.norm(forces, axis=1)))
    info = {"ndof": int(fes.ndof), "maxh": float(hsurf.min() * ell), "order": order,
            "time_s": time.perf_counter() - t0, "geometry": "axisymmetric" if use_axi else "3d",
            "n_elements": int(mesh.ne), "box_half_size_m": L * ell,
            "shell_width_m": (w * ell).tolist(), "mesh_time_s": t_mesh, "solve_time_s": t_solve,
            "force_balance": float(np.linalg.norm(forces.sum(axis=0)) / fmax) if fmax > 0 else 0.0,
            "linear_solver": "sparsecholesky" if use_axi else "cg+bddc"}
    if not linear:
        info["newton_history"] = newton_hist
        info["linear_iterations"] = state.get("lin_its", 0)
        info["initial_susceptibility_guess"] = list(chi_lin.values())
        info["bh_sampling_error"] = max(law.sampling_error for law in laws)
    return MagneticResult("fem", moments, forces, sphere_T, torque, center, W, converged, message,
                          degree=None, residual=float(state["res"]), error_estimate=None,
                          iterations=int(state["its"]), info=info)


__all__ = ["solve", "GEOMETRIES"]
