"""Geometrically exact planar rod (extensible elastica) for slender strips.

The strip lies along x (-length/2..length/2, centred on the origin like ``Particles.row``
and the FEM ``Strip``) in the x-y plane, its centreline at y = 0; bending is
in-plane (about z), as when an in-plane field bends a flat strip.  Discretisation: nodes
r_i, edges e_i = r_(i+1) - r_i of reference length h;
    stretching  E_s = sum 1/2 EA h (|e_i|/h - 1)^2
    bending     E_b = sum 1/2 EI phi_i^2 / v_i,   phi_i = turning angle at node i,
with v_i the Voronoi length.  A clamped end adds a fixed ghost edge along x and a
half-length Voronoi cell at the end node.  This converges to the extensible elastica at
O(h^2) (checked against the exact circle under an end moment) and is exact for
rotations of any size.

Material: E = 2 G (1 + nu) from the Mooney-Rivlin initial shear modulus; EI = E t w^3 / 12
(w: in-plane width, t: thickness).  With ``axial_law="mooney-rivlin"`` (the default) the
matrix follows the law's incompressible uniaxial response,
    W(l) = c [C10 (l^2 + 2/l - 3) + C01 (2 l + 1/l^2 - 3)],  W'(l) = P(l) = c 2 (l - l^-2)(C10 + C01/l),
c = E / 3G (so that the small-strain modulus is E), integrated over the width of each matrix
edge at 5 Gauss fibres (``fibres=True``): the edge's energy is h t int W(lambda - y kappa_e) dy
less the linear 1/2 EI kappa_e^2 h that the node bending energy already carries (kappa_e: the
mean curvature of the edge's two turning angles), so that at small strains the model is the
linear one and at large strains the compressed side of a bent strip softens.  With the
paper's C01 < 0 the law softens in compression (secant modulus -21% at l = 0.85) and its
stress returns to zero at l* = -C01/C10 (0.653); below l* the law's energy falls without
bound (collapse, not material behaviour), so ``internal`` raises
:class:`~magflex.mechanics.fem.MechanicsConvergenceError` (a RuntimeError) for a fibre
compressed below l*, as the FEM matrix rejects such states (its ``stretch_floor``).
``"linear"`` gives E A (l - 1) and E I.  Measured against the 3D FEM: the linear law is
8-14% stiffer in compression at 150-170 mT; without the fibres the row along one side
(compressive bending) is 9-11% stiffer at 150 mT, with them 6%.
Particles sit at (s_p, e_p): arclength s_p = x of the centre, offset e_p = y of the
centre across the strip; their centres move with the rod's cross-section.  Magnetic forces
and particle torques act on the nodes through the exact kinematics, including the
geometric stiffness of the offset.

Sections over a particle (``rigid_particles``).  The iron does not deform, but the
section it sits in does: the matrix beside a sphere (0.12 mm on each side of a 0.36 mm
sphere in the 0.6 mm strip) shears past it.  A rigid section is far too stiff (measured:
the cantilever's end rotation under a transverse force on a particle -34% against the 3D
FEM), an unstiffened one too soft (+12%).  With the defaults (``rigid_particles=True``,
``local_compliance="fem"``) the sections over the particles are fitted, in the same linear
3D FEM calibration of the clamped strip, to the end responses to loads on the particle
farthest from the clamp: the EI factor to the end rotation under a torque (which, with no
axial force, depends on EI alone); the EA factor to the end's axial motion under an axial
force; and, for particles off the axis (e_p != 0), a neutral-axis shift y_c = zeta e_p
towards the iron, fitted with EA (least squares) to the end's axial motion under the torque
as well.  The shift couples stretching and bending as an eccentric stiff inclusion does:
such an edge's axial strain is taken at y_c, lambda - 1 - y_c kappa (kappa: the edge's mean
curvature).  Found for the examples: EA x 1.9-2.5, EI x 1.24-1.48, zeta = 0.43 for the
row along one side (compressive bending).  Checked with responses that are not fitted: the
end rotation under a transverse particle force within 3% (``test_rod.py``), under an axial
force on the off-axis row within 1% (without the shift: +35%).  These sections follow the
matrix law (EA scaled).  Without the FEM: rigid (``True``: x 1e3, linear; iron is ~1e7
stiffer, 1e3 keeps the conditioning), none (``False``), a factor, or a pair (EA, EI).

Local compliance.  A rod sees only the cross-section's stretching and bending; it misses
the local deformation of the matrix around each rigid sphere that carries its load into the
strip (for two spheres at gap R pulled together in the paper's strip the bare rod gives a
third of the 3D FEM gap change).  Each particle is therefore tied to its rod attachment
point A_p through its own in-plane offset u_p (two extra DOFs, in the frame of its rod edge)
with the energy 1/2 u^T M^-1 u: the offsets add a local compliance M (2N x 2N, m/N) in series
with the rod.  Two ways to get M (``local_compliance=``):

* ``"fem"`` (the default): condensed from one *linear* 3D FEM solve of the same strip and
  particles (mixed u-p, the default 3D mesh, clamped at x_min; 2-3 s for the examples,
  cached per geometry within a process; ``calibration`` holds the fitted values and the
  3D and rod end responses).  The two models are compared on the self-equilibrated in-plane
  particle loads S (the 2N - 3 load patterns with no net force and moment, orthogonal to the rigid
  motions of the particle centres, so support gauges drop out): M = S (S^T (C_3D - C_rod) S) S^T
  + (Stokes mobility on the rigid-motion subspace), with C the particle compliances of the 3D
  FEM and of the bare rod.  Exact at small loads for these load patterns by construction; a
  difference eigenvalue below 1% of the largest (a 3D mesh too coarse to be softer than the
  rod) is raised to it and reported in ``calibration``.  Why: the spheres fill much of the
  cross-section (diameter 0.36 mm in 0.6 x 0.5 mm), so the free surfaces make the matrix
  around them far softer than in an unbounded medium; the analytic ``"stokes"`` model
  misses this.  Measured against the 3D FEM (``benchmarks/bench_rod_vs_3d.py``): the
  compression example's length change 100-170 mT ``"fem"`` -2 .. -7%, ``"stokes"`` (with
  rigid sections) -20 .. -29%.
* ``"stokes"``: analytic.  Linear incompressible elasticity is Stokes flow with displacement
  for velocity and G for viscosity; M is the Rotne-Prager-Yamakawa mobility of the spheres in
  an unbounded medium: M_pp = I / (6 pi G R_p) (the exact drag of a rigid sphere in a large
  incompressible block, F = 6 pi G R u) and, for p != q at distance d,
  M_pq = [(1 + (R_p^2 + R_q^2)/(3 d^2)) I + (1 - (R_p^2 + R_q^2)/d^2) e e^T] / (8 pi G d).
  Right for spheres deep inside a large matrix; no FEM needed.
* ``"none"``: the bare rod.

Sphere rotations stay tied to their rod edge (no rotlet compliance).  The local model is
linear: an offset beyond LOCAL_LIMIT = 0.25 R is reported (``local_compliance_limit``).
"""
from __future__ import annotations

import numpy as np

from ..design.materials import matrix_material
from ..errors import MagflexInputError
from ..units import to_si
from ..validate import fail
from .base import MechanicsModel
from .fit import stable_range

BCS = ("clamped", "free", "clamped-both", "sliding")
LOCAL_LIMIT = 0.25  # x R: particle offset from its rod attachment beyond which the linear
#                     (small-strain) local compliance is reported as out of its range
_RIGID = 1e3  # stiffness multiplier over particles: iron is ~1e7 stiffer; 1e3 keeps conditioning
#              (the particle segments then add 0.1% compliance)


def _perp(v):
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def _stokes_mobility(X, R, G):
    """In-plane Rotne-Prager-Yamakawa mobility (2N x 2N, m/N) of spheres at X (N, 2) with
    radii R in an unbounded incompressible solid of shear modulus G."""
    N = X.shape[0]
    M = np.zeros((2 * N, 2 * N))
    for p in range(N):
        M[2 * p:2 * p + 2, 2 * p:2 * p + 2] = np.eye(2) / (6 * np.pi * G * R[p])
        for q in range(p + 1, N):
            r = X[q] - X[p]
            d = float(np.linalg.norm(r))
            e = r / d
            s2 = (R[p] ** 2 + R[q] ** 2) / d ** 2
            B = ((1 + s2 / 3) * np.eye(2) + (1 - s2) * np.outer(e, e)) / (8 * np.pi * G * d)
            M[2 * p:2 * p + 2, 2 * q:2 * q + 2] = B
            M[2 * q:2 * q + 2, 2 * p:2 * p + 2] = B
    return M


_FEM_CACHE: dict = {}
# fibres across the width (5-point Gauss-Legendre, y = y_g w/2), in mirror pairs so that a
# straight strip's fibre moment is exactly zero (round-off asymmetry grows along a path)
_YG, _WG = np.polynomial.legendre.leggauss(5)
_YG = np.array([-_YG[4], -_YG[3], 0.0, _YG[3], _YG[4]])
_WG = np.array([_WG[4], _WG[3], _WG[2], _WG[3], _WG[4]])
_EIG_FLOOR = 0.01   # x the largest: floor of the calibrated local compliance's eigenvalues


def _rigid_basis(X):
    """Orthonormal basis (2N, 3) of the in-plane rigid motions of the points X (N, 2)."""
    N = X.shape[0]
    Rm = np.zeros((2 * N, 3))
    Rm[0::2, 0] = 1.0
    Rm[1::2, 1] = 1.0
    c = X - X.mean(axis=0)
    Rm[0::2, 2] = -c[:, 1]
    Rm[1::2, 2] = c[:, 0]
    return np.linalg.qr(Rm)[0]


def _mirror_average(C, X, R):
    """Average the particle compliance C (2N x 2N) over the strip's mirror symmetries
    (x -> -x, y -> -y about its centre) that map the particle set onto itself.  The
    continuum compliance has these symmetries; an unstructured 3D mesh breaks them at the
    discretisation-error level (measured: transverse motions of 2e-7 of the row's extent for
    a row on the axis pulled along it, enough to take the multipole solver off its exact
    collinear path)."""
    N = X.shape[0]
    tol = 1e-9 * max(float(np.max(np.abs(X))), float(np.max(R)))
    for axis in (0, 1):
        Y = X.copy()
        Y[:, axis] *= -1.0
        d = np.linalg.norm(Y[:, None, :] - X[None, :, :], axis=2)
        j = np.argmin(d, axis=1)
        if not (np.all(d[np.arange(N), j] <= tol) and len(set(j.tolist())) == N
                and np.allclose(R[j], R)):
            continue
        T = np.zeros((2 * N, 2 * N))
        sign = np.array([-1.0, 1.0]) if axis == 0 else np.array([1.0, -1.0])
        for i in range(N):
            T[2 * j[i]:2 * j[i] + 2, 2 * i:2 * i + 2] = np.diag(sign)
        C = 0.5 * (C + T @ C @ T.T)
    return C


def _inplane_compliance(model, q0, K=None):
    """Compliance (2N x 2N) of the particle centres' in-plane positions under in-plane forces
    on them (all other generalized forces zero) of a model at q0 (K: its tangent there)."""
    if K is None:
        K = model.internal(q0)[1]
    P = model.particle_jacobian(q0)
    N = P.shape[0] // 3
    ip = np.array([3 * i + c for i in range(N) for c in (0, 1)])
    P = P[ip]
    C = P @ np.linalg.solve(K, P.T)
    return 0.5 * (C + C.T)


def _fem_calibration(rod, fa, fb, calibrate):
    """The rod's FEM calibration (module docstring, ``local_compliance="fem"``): one linear
    3D FEM of the clamped strip gives (1, ``calibrate``) the stiffening factors of EI and EA
    over the particles that make the rod's end rotation under a torque, and its end
    displacement under an axial force, on the particle farthest from the clamp equal the 3D
    FEM's, and (2) the local mobility M of the particles on the self-equilibrated in-plane
    load patterns.  Returns (fa, fb, M or None, info)."""
    import time

    from scipy.optimize import brentq

    from .fem import FEMMechanics, Strip

    p = rod.particles
    N = len(p.radii)
    X = p.positions[:, :2]
    mat = rod.mat
    key = (rod.L, rod.w, rod.t, mat.C10, mat.C01, mat.nu, rod.ne, fa, fb, bool(calibrate),
           tuple(np.round(p.positions.ravel() / rod.L, 12)), tuple(np.round(p.radii / rod.L, 12)))
    if key in _FEM_CACHE:
        return _FEM_CACHE[key]
    t0 = time.perf_counter()
    try:
        fem = FEMMechanics(Strip(rod.L, rod.w, rod.t), p, material=mat, dim=3, bc="clamped")
    except MagflexInputError as exc:
        raise MagflexInputError(
            f"{exc}; local_compliance='fem' calibrates the rod with a 3D mesh of the strip: for "
            "a design that cannot be meshed use local_compliance='stokes'") from None
    _, K = fem.internal(fem.q0)
    info = {"method": "fem", "ndof_3d": int(fem.fes.ndof)}

    def bare(fa_, fb_, bc, zeta=0.0):
        r = RodModel(p, rod.L, rod.w, rod.t, material=mat, bc=bc, n_elements=rod.ne,
                     rigid_particles=(fa_, fb_), local_compliance="none", axial_law="linear")
        if zeta:
            r._set_neutral_axis(zeta)
        return r

    zeta = 0.0
    if calibrate:
        # end responses to a torque T and an axial force Fx on the particle farthest from
        # the clamp: rotation (rad / N m, rad / N) and axial displacement (m / N m, m / N)
        i = int(np.argmax(p.positions[:, 0]))
        loads = {"T": (np.zeros((N, 3)), np.zeros((N, 3))), "Fx": (np.zeros((N, 3)), np.zeros((N, 3)))}
        loads["T"][1][i, 2] = 1.0
        loads["Fx"][0][i, 0] = 1.0

        def fem_response(kind):
            dq = np.linalg.solve(K, fem.generalized_load(fem.q0, *loads[kind]))
            eps = 1e-5 / max(float(np.max(np.abs(dq))) / float(np.min(p.radii)), 1e-300)
            o = fem.observables(eps * dq)
            return np.array([np.radians(o["bending_angle"]), o["length_change"]]) / eps

        def rod_response(kind, fa_, fb_, zeta_=0.0):
            r = bare(fa_, fb_, "clamped", zeta_)
            _, Kr = r.internal(r.q0)
            qr = np.linalg.solve(Kr, r.generalized_load(r.q0, *loads[kind]))
            e = 1e-6 / max(float(np.max(np.abs(qr))) / r.L, 1e-300)
            o = r.observables(e * qr)
            return np.array([np.radians(o["bending_angle"]), o["strip_length_change"]]) / e

        def fit(target, f):
            """Factor in [1, _RIGID] whose rod response f equals target (monotone)."""
            lo, hi = f(1.0), f(_RIGID)
            if target >= lo:
                return 1.0
            if target <= hi:
                return _RIGID
            return float(np.exp(brentq(lambda u: f(np.exp(u)) - target, 0.0, np.log(_RIGID),
                                       xtol=1e-4)))

        T3, F3 = fem_response("T"), fem_response("Fx")
        # at linear order the end rotation under a torque (no axial force) depends on EI
        # about the neutral axis alone
        fb = fit(T3[0], lambda f: rod_response("T", fa, f)[0])
        eccentric = bool(np.any(np.abs(p.positions[:, 1]) > 1e-9 * rod.w))
        if eccentric:
            # EA and the neutral-axis shift from the end's axial motion under the axial
            # force and under the torque (the stretch-bending coupling of an eccentric
            # stiff section), by least squares in (log fa, zeta) within bounds
            from scipy.optimize import least_squares

            def resid(v):
                fa_, z = float(np.exp(v[0])), float(v[1])
                return [rod_response("Fx", fa_, fb, z)[1] / F3[1] - 1.0,
                        rod_response("T", fa_, fb, z)[1] / T3[1] - 1.0]

            sol = least_squares(resid, [np.log(2.0), 0.2], bounds=([0.0, 0.0], [np.log(_RIGID), 1.0]),
                                xtol=1e-6)
            fa, zeta = float(np.exp(sol.x[0])), float(sol.x[1])
        else:
            fa = fit(F3[1], lambda f: rod_response("Fx", f, fb)[1])
        Tr, Fr = rod_response("T", fa, fb, zeta), rod_response("Fx", fa, fb, zeta)
        info.update(EA_factor=fa, EI_factor=fb, neutral_axis_shift=zeta,
                    end_response_3d={"T": T3.tolist(), "Fx": F3.tolist()},
                    end_response_rod={"T": Tr.tolist(), "Fx": Fr.tolist()})
    M = None
    if N >= 2:
        C3 = _inplane_compliance(fem, fem.q0, K)
        rf = bare(fa, fb, "free", zeta)
        Cr = _inplane_compliance(rf, rf.q0)
        Qr = _rigid_basis(X)
        Pi = np.eye(2 * N) - Qr @ Qr.T          # onto the self-equilibrated patterns
        # (a clamp is statically determinate: on these patterns the clamped strip's
        # compliance is the free one's, up to a rigid motion that Pi removes)
        Dfull = _mirror_average(Pi @ (C3 - Cr) @ Pi, X, p.radii)
        S = np.linalg.qr(np.hstack([Qr, np.eye(2 * N)]))[0][:, 3:2 * N]
        w, V = np.linalg.eigh(0.5 * (S.T @ Dfull @ S + (S.T @ Dfull @ S).T))
        floor = _EIG_FLOOR * float(w.max()) if w.max() > 0 else 1.0 / (6 * np.pi * mat.G * p.radii.max())
        clipped = int(np.sum(w < floor))
        w = np.maximum(w, floor)
        M = S @ (V * w) @ V.T @ S.T + Qr @ (Qr.T @ _stokes_mobility(X, p.radii, mat.G) @ Qr) @ Qr.T
        # once more: the basis products leave round-off couplings that a mirror symmetry
        # forbids; exact zeros keep a symmetric path exactly symmetric (round-off seeds of
        # asymmetric motion otherwise grow along the path towards a fold)
        M = _mirror_average(0.5 * (M + M.T), X, p.radii)
        info.update(eigenvalues_m_per_N=w.tolist(), clipped=clipped)
        if clipped:
            import warnings

            warnings.warn(f"rod local compliance: {clipped} of {w.size} calibrated modes were not "
                          "softer in 3D than in the rod (a coarse 3D mesh?); raised to "
                          f"{_EIG_FLOOR:g} x the largest", RuntimeWarning, stacklevel=3)
    info["time_s"] = time.perf_counter() - t0
    _FEM_CACHE[key] = (fa, fb, M, info)
    return fa, fb, M, info


class RodModel(MechanicsModel):
    """Planar rod model of a strip with embedded particles.

    ``bc``: ``clamped`` (x = -length/2 end clamped), ``clamped-both``, ``sliding`` (x = 0 clamped,
    x = length end free to slide along x, y fixed), ``free`` (node 0 pinned and the first
    edge's direction held: removes rigid-body modes; a net magnetic torque is then reacted
    there like a clamp).
    """

    def __init__(self, particles, length, width, thickness, material="silicone", bc="clamped",
                 n_elements=80, rigid_particles=True, local_compliance="fem",
                 axial_law="mooney-rivlin", fibres=True):
        self.particles = particles
        self.L = float(to_si(length, "length", "length"))
        self.w = float(to_si(width, "length", "width"))
        self.t = float(to_si(thickness, "length", "thickness"))
        for nm, v in (("length", self.L), ("width", self.w), ("thickness", self.t)):
            if not v > 0:
                fail(nm, "a positive length", v)
        if bc not in BCS:
            fail("bc", f"one of {', '.join(BCS)}", bc)
        self.bc = bc
        self.mat = matrix_material(material)
        E = 2.0 * self.mat.G * (1.0 + self.mat.nu)
        self.E = E
        if axial_law not in ("mooney-rivlin", "linear"):
            fail("axial_law", "'mooney-rivlin' or 'linear'", axial_law)
        self.axial_law = axial_law
        n = int(n_elements)
        if n < 4:
            fail("n_elements", "an integer >= 4", n_elements)
        self.ne = n
        self.h = self.L / n
        X = particles.positions
        R = particles.radii
        if np.any(np.abs(X[:, 2]) > 1e-12 * self.L):
            fail("particle positions", "in the strip's mid-plane z = 0 for the planar rod model",
                 X[:, 2].tolist())
        for i, (x, y, _) in enumerate(X):
            if not (R[i] - self.L / 2 <= x <= self.L / 2 - R[i]) or abs(y) + R[i] > self.w / 2 * (1 + 1e-12):
                raise MagflexInputError(
                    f"particle {i} at ({x:.4g}, {y:.4g}) m (radius {R[i]:.4g} m) is not inside the strip "
                    f"x in [{-self.L / 2:.4g}, {self.L / 2:.4g}] m, |y| <= {self.w / 2:.4g} m")
        # element stiffnesses, rigid over particles
        s_mid = (np.arange(n) + 0.5) * self.h
        sp = X[:, 0] + self.L / 2          # arclength of each particle centre
        EA = np.full(n, E * self.w * self.t)
        EI_e = np.full(n, E * self.t * self.w ** 3 / 12.0)
        rp = rigid_particles if isinstance(rigid_particles, (tuple, list)) else (rigid_particles,) * 2
        fa, fb = ((_RIGID if v is True else 1.0 if v is False else float(v)) for v in rp)
        if not min(fa, fb) >= 1.0:
            fail("rigid_particles", "True, False, a stiffening factor >= 1 or a pair of them",
                 rigid_particles)
        stiff = np.zeros(n, bool)     # edges over a particle
        self._owner = np.full(n, -1)  # the particle each edge lies over (-1: none)
        for k, (x, r) in enumerate(zip(sp, R)):
            cover = np.abs(s_mid - x) < r
            stiff |= cover
            self._owner[cover] = k
        if local_compliance not in ("fem", "stokes", "none"):
            fail("local_compliance", "'fem', 'stokes' or 'none'", local_compliance)
        self.local_compliance = local_compliance
        self.calibration = {}
        M = None
        calibrate = rigid_particles is True and local_compliance == "fem"
        if local_compliance == "fem" and (len(R) >= 2 or calibrate):
            fa, fb, M, self.calibration = _fem_calibration(self, fa, fb, calibrate)
        if max(fa, fb) == 1.0:
            stiff[:] = False
        EA[stiff] *= fa
        EI_e[stiff] *= fb
        self.EA, self.EI_edge = EA, EI_e
        self._soft = ~stiff if fa > 1.0 else np.ones(n, bool)   # matrix edges
        # edges that follow the Mooney-Rivlin law (EA scaled): all but rigid particle edges
        self._mr = self._soft | (stiff & (fa < _RIGID))
        self._c = E / (3.0 * self.mat.G)
        self.EI0 = E * self.t * self.w ** 3 / 12.0
        # particle attachment: edge index and fraction
        self.k_p = np.clip((sp // self.h).astype(int), 0, n - 1)
        self.xi_p = sp / self.h - self.k_p
        self.e_p = X[:, 1].copy()
        # DOFs: node coordinates not fixed by the supports
        nodes = np.stack([np.linspace(-self.L / 2, self.L / 2, n + 1), np.zeros(n + 1)], axis=1)
        self.nodes0 = nodes
        fixed = np.zeros((n + 1, 2), bool)
        fixed[0] = True
        if bc == "free":
            fixed[1, 1] = True
        if bc == "clamped-both":
            fixed[n] = True
        if bc == "sliding":
            fixed[n, 1] = True
        self.free = np.nonzero(~fixed.ravel())[0]
        self.nr = self.free.size                 # rod DOFs; then 2 offsets per particle
        self.K_loc = np.zeros((0, 0))
        if local_compliance != "none":
            if M is None:
                M = _stokes_mobility(X[:, :2], R, self.mat.G)
            K = np.linalg.inv(M)
            self.K_loc = 0.5 * (K + K.T)
        self.n = self.nr + self.K_loc.shape[0]
        self.q0 = np.zeros(self.n)
        self.ghost_start = bc in ("clamped", "clamped-both", "sliding")
        self.ghost_end = bc == "clamped-both"
        self._lc, self._lt = stable_range(self.mat.C10, self.mat.C01)
        self.stretch_floor = (-self.mat.C01 / self.mat.C10
                              if axial_law == "mooney-rivlin" and self.mat.C01 < 0 < self.mat.C10 else None)
        # real edge k's turning angles: index k + off - 1 and k + off (where they exist)
        off = 1 if self.ghost_start else 0
        n_ang = self.ne - 1 + int(self.ghost_start) + int(self.ghost_end)
        ka, kb = np.arange(n) + off - 1, np.arange(n) + off
        va, vb = (ka >= 0) & (ka < n_ang), (kb >= 0) & (kb < n_ang)
        cnt = np.maximum(va.astype(int) + vb, 1)
        self._ka, self._kb = np.clip(ka, 0, max(n_ang - 1, 0)), np.clip(kb, 0, max(n_ang - 1, 0))
        self._wa, self._wb = va / cnt, vb / cnt
        self._S = np.zeros((n, max(n_ang, 1)))     # kappa_e = (S phi)_e / h
        np.add.at(self._S, (np.arange(n), self._ka), self._wa)
        np.add.at(self._S, (np.arange(n), self._kb), self._wb)
        self._yc = None
        self.neutral_axis_shift = 0.0
        # matrix edges integrate the law over the width (5 Gauss fibres) when it is nonlinear
        # (less the plain-matrix linear bending EI0, which the node bending energy carries)
        self._fibre = (self._soft & self._mr) if (fibres and axial_law == "mooney-rivlin") else None
        if self._fibre is not None and not np.any(self._fibre):
            self._fibre = None
        if calibrate and self.calibration.get("neutral_axis_shift"):
            self._set_neutral_axis(self.calibration["neutral_axis_shift"])

    # -- kinematics -----------------------------------------------------------------------
    def nodes(self, q):
        r = self.nodes0.ravel().copy()
        r[self.free] += np.asarray(q, float)[:self.nr]
        return r.reshape(-1, 2)

    def _offsets(self, q):
        """Local-compliance offsets u_p (N, 2) in the frames of the particles' edges."""
        if self.n == self.nr:
            return np.zeros((len(self.k_p), 2))
        if len(q) != self.n:
            fail("q", f"{self.n} generalized coordinates ({self.nr} rod DOFs and 2 local offsets "
                 "per particle)", f"{len(q)} values")
        return np.asarray(q[self.nr:], float).reshape(-1, 2)

    def _edges(self, r):
        """Edge vectors (..., n [+ ghosts], 2) of node arrays r (..., n + 1, 2)."""
        e = np.diff(r, axis=-2)
        ghost = np.broadcast_to(np.array([self.h, 0.0]), e.shape[:-2] + (1, 2))
        if self.ghost_start:
            e = np.concatenate([ghost, e], axis=-2)
        if self.ghost_end:
            e = np.concatenate([e, ghost], axis=-2)
        return e

    def particle_positions(self, q):
        r = self.nodes(q)
        k, xi = self.k_p, self.xi_p
        e = r[k + 1] - r[k]
        eh = e / np.linalg.norm(e, axis=1)[:, None]
        nh = _perp(eh)
        u = self._offsets(q)
        X2 = r[k] + xi[:, None] * e + (self.e_p[:, None] + u[:, 1:2]) * nh + u[:, 0:1] * eh
        return np.column_stack([X2, np.zeros(len(k))])

    def particle_jacobian(self, q):
        """dX/dq (3N, n): X_p = r_k + xi e + (e_p + u_n) n(e) + u_t t(e), with t = e/|e|,
        n = J t, dt/de = (I - t t^T)/|e|, dn/de = J dt/de."""
        r = self.nodes(q)
        N = len(self.k_p)
        u = self._offsets(q)
        J = np.zeros((3 * N, 2 * r.shape[0]))
        Jl = np.zeros((3 * N, self.n - self.nr))
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        for p, (k, xi, ep) in enumerate(zip(self.k_p, self.xi_p, self.e_p)):
            e = r[k + 1] - r[k]
            le = np.linalg.norm(e)
            eh = e / le
            dt = (np.eye(2) - np.outer(eh, eh)) / le
            dX = (ep + u[p, 1]) * (rot @ dt) + u[p, 0] * dt      # d(offset terms)/de
            J[3 * p:3 * p + 2, 2 * k:2 * k + 2] = (1 - xi) * np.eye(2) - dX
            J[3 * p:3 * p + 2, 2 * k + 2:2 * k + 4] = xi * np.eye(2) + dX
            if Jl.shape[1]:
                Jl[3 * p:3 * p + 2, 2 * p] = eh
                Jl[3 * p:3 * p + 2, 2 * p + 1] = rot @ eh
        return np.hstack([J[:, self.free], Jl])

    def _angle_jacobian(self, q):
        """d theta_k / dq for the edge of each particle (for particle torques)."""
        r = self.nodes(q)
        N = len(self.k_p)
        J = np.zeros((N, 2 * r.shape[0]))
        for p, k in enumerate(self.k_p):
            e = r[k + 1] - r[k]
            g = _perp(e) / (e @ e)
            J[p, 2 * k:2 * k + 2] = -g
            J[p, 2 * k + 2:2 * k + 4] = g
        return np.hstack([J[:, self.free], np.zeros((N, self.n - self.nr))])

    def generalized_load(self, q, F, T):
        return self.particle_jacobian(q).T @ F.ravel() + self._angle_jacobian(q).T @ T[:, 2]

    def load_geometric_stiffness(self, q, F):
        """d(P(q)^T F)/dq at fixed F.  The offset terms of X_p are c . (a t(e) + b n(e))
        with a = u_t, b = e_p + u_n; F . t(e) = F . e/|e| and F . n(e) = w . e/|e|
        (w = J^T F), whose e-Hessians are h(v) = -(v e^T + e v^T)/|e|^3 - (v.e)/|e|^3 I
        + 3 (v.e) e e^T/|e|^5; the mixed (e, u) terms are dt/de^T F and dn/de^T F."""
        r = self.nodes(q)
        u = self._offsets(q)
        nfull = r.size
        Kf = np.zeros((nfull + self.n - self.nr,) * 2)
        Jt = np.array([[0.0, 1.0], [-1.0, 0.0]])  # J^T

        def hess(v, e, le):
            ve = float(v @ e)
            return (-(np.outer(v, e) + np.outer(e, v)) / le ** 3 - ve / le ** 3 * np.eye(2)
                    + 3.0 * ve * np.outer(e, e) / le ** 5)

        for p, (k, ep) in enumerate(zip(self.k_p, self.e_p)):
            a, b = float(u[p, 0]), float(ep + u[p, 1])
            if a == 0.0 and b == 0.0 and self.n == self.nr:
                continue
            e = r[k + 1] - r[k]
            le = float(np.linalg.norm(e))
            Fp = F[p, :2]
            H = a * hess(Fp, e, le) + b * hess(Jt @ Fp, e, le)
            ia, ib = slice(2 * k, 2 * k + 2), slice(2 * k + 2, 2 * k + 4)
            Kf[ia, ia] += H
            Kf[ib, ib] += H
            Kf[ia, ib] -= H
            Kf[ib, ia] -= H
            if self.n > self.nr:
                eh = e / le
                dt = (np.eye(2) - np.outer(eh, eh)) / le
                # d/de of (F.t) and (F.n): columns for u_t, u_n
                g = np.column_stack([dt.T @ Fp, (np.array([[0.0, -1.0], [1.0, 0.0]]) @ dt).T @ Fp])
                iu = slice(nfull + 2 * p, nfull + 2 * p + 2)
                Kf[ib, iu] += g
                Kf[ia, iu] -= g
                Kf[iu, ib] += g.T
                Kf[iu, ia] -= g.T
        keep = np.concatenate([self.free, np.arange(nfull, Kf.shape[0])])
        return Kf[np.ix_(keep, keep)]

    # -- energy ---------------------------------------------------------------------------
    def _set_neutral_axis(self, zeta):
        """Over a particle at offset e_p the stiff section's neutral axis lies at
        y_c = zeta e_p (0 <= zeta <= 1, towards the iron): the edge's axial strain is taken
        there, delta = lambda - 1 - y_c kappa (kappa: the edge's mean curvature), which
        couples stretching and bending as an eccentric stiff inclusion does."""
        yc = np.zeros(self.ne)
        own = self._owner >= 0
        if self.EA.max() > self.E * self.w * self.t:     # (particle edges are stiffened)
            yc[own] = float(zeta) * self.e_p[self._owner[own]]
        self.neutral_axis_shift = float(zeta)
        self._yc = yc if np.any(yc != 0) else None
        if hasattr(self, "_colors"):
            del self._colors

    def _turning_angles(self, r, E=None):
        """Turning angle (..., n_ang) at each interior node (and at clamps, against the
        ghost edge) of node arrays r (..., n + 1, 2): phi = theta_(k+1) - theta_k.
        (``E``: the edges of r, if already at hand.)"""
        E = self._edges(r) if E is None else E
        a, b = E[..., :-1, :], E[..., 1:, :]
        return np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], np.sum(a * b, axis=-1))

    def _kappa_edges(self, phi):
        """Mean curvature of each edge (1/m) from the turning angles at its two ends."""
        return phi @ self._S.T / self.h

    def _stretch_eff(self, lam, phi):
        """Axial stretch at each edge's neutral axis: lambda - y_c kappa (y_c = 0: lambda)."""
        if self._yc is None:
            return lam
        return lam - self._yc * self._kappa_edges(phi)

    def _fibre_stretches(self, lam, phi):
        """(..., nf, 5) stretches lambda - y_g kappa at the Gauss points y_g across the width
        of the matrix edges (``self._fibre``)."""
        f = self._fibre
        return lam[..., f, None] - _YG * (self.w / 2) * self._kappa_edges(phi)[..., f, None]

    def _axial(self, lam, phi):
        """(axial force per edge N = (1/h) dE/dlambda, dE/dphi of the stretch-bending terms
        or None), batched over leading axes.  Matrix edges with the Mooney-Rivlin law
        integrate it over the width (fibres), less the linear bending the nodes already
        carry; calibrated particle edges take their strain at the shifted neutral axis."""
        N = self._axial_force(self._stretch_eff(lam, phi))
        if self._yc is None and self._fibre is None:
            return N, None
        v = np.zeros_like(N)          # (1/h) dE/dkappa per edge
        if self._yc is not None:
            c = self._yc != 0
            v[..., c] -= N[..., c] * self._yc[c]
        if self._fibre is not None:
            f = self._fibre
            lg = self._fibre_stretches(lam, phi)
            P = self._c * 2.0 * (lg - lg ** -2) * (self.mat.C10 + self.mat.C01 / lg)
            half = self.t * self.w / 2
            N[..., f] = half * (_WG[2] * P[..., 2] + _WG[3] * (P[..., 1] + P[..., 3])
                                + _WG[4] * (P[..., 0] + P[..., 4]))
            # the fibres' moment (mirror pairs: exactly 0 for kappa = 0) less the node
            # bending's linear part
            y3, y4 = _YG[3] * self.w / 2, _YG[4] * self.w / 2
            v[..., f] += (half * (_WG[3] * y3 * (P[..., 1] - P[..., 3]) + _WG[4] * y4 * (P[..., 0] - P[..., 4]))
                          - self.EI0 * self._kappa_edges(phi)[..., f])
        return N, v @ self._S      # d kappa_k / d phi_j = S[k, j] / h

    def _gradient_full(self, r):
        """dE/dr (..., n+1, 2) for node coordinates r (..., n+1, 2): batched over leading
        axes (the tangent evaluates all its coloured perturbations in one call)."""
        e = np.diff(r, axis=-2)
        le = np.linalg.norm(e, axis=-1)
        g = np.zeros_like(r)
        E = self._edges(r)
        a, b = E[..., :-1, :], E[..., 1:, :]
        phi = self._turning_angles(r, E)
        N, dphi = self._axial(le / self.h, phi)
        fs = (N / le)[..., None] * e   # dE_s/de
        g[..., :-1, :] -= fs
        g[..., 1:, :] += fs
        m = self._EI_nodes() * phi / self._vor()                # dE_b/dphi
        if dphi is not None:
            m = m + dphi
        # phi = theta_b - theta_a, d theta/de = perp(e)/|e|^2
        gE = np.zeros_like(E)
        gE[..., :-1, :] -= m[..., None] * _perp(a) / np.sum(a * a, axis=-1)[..., None]
        gE[..., 1:, :] += m[..., None] * _perp(b) / np.sum(b * b, axis=-1)[..., None]
        # edges -> nodes (ghost edges are fixed)
        off = 1 if self.ghost_start else 0
        ge = gE[..., off:off + self.ne, :]
        g[..., :-1, :] -= ge
        g[..., 1:, :] += ge
        return g

    def _axial_force(self, lam):
        """Axial force (N) of each edge at (effective) stretch lam: EA (lam - 1), or with the
        Mooney-Rivlin law (EA / E) c P(lam) on the matrix edges and the calibrated (not
        rigid) particle edges; rigid edges over particles stay linear."""
        N = self.EA * (lam - 1.0)
        if self.axial_law == "mooney-rivlin":
            s = self._mr
            l = lam[..., s]
            N[..., s] = (self.EA[s] / self.E) * self._c * 2.0 * (l - l ** -2) * (self.mat.C10 + self.mat.C01 / l)
        return N

    def _axial_energy(self, lam):
        U = 0.5 * self.EA * self.h * (lam - 1.0) ** 2
        if self.axial_law == "mooney-rivlin":
            s = self._mr
            l = lam[s]
            U[s] = (self.EA[s] / self.E) * self.h * self._c * (
                self.mat.C10 * (l ** 2 + 2 / l - 3) + self.mat.C01 * (2 * l + l ** -2 - 3))
        return U

    def _EI_nodes(self):
        """Bending stiffness at each turning-angle node (harmonic mean of its edges)."""
        EIe = self.EI_edge
        if self.ghost_start:
            EIe = np.concatenate([[EIe[0]], EIe])
        if self.ghost_end:
            EIe = np.concatenate([EIe, [EIe[-1]]])
        return 2.0 / (1.0 / EIe[:-1] + 1.0 / EIe[1:])

    def energy(self, q):
        r = self.nodes(q)
        lam = np.linalg.norm(np.diff(r, axis=0), axis=1) / self.h
        phi = self._turning_angles(r)
        U = self._axial_energy(self._stretch_eff(lam, phi))
        if self._fibre is not None:
            f = self._fibre
            lg = self._fibre_stretches(lam, phi)
            W = self._c * (self.mat.C10 * (lg ** 2 + 2 / lg - 3) + self.mat.C01 * (2 * lg + lg ** -2 - 3))
            U[f] = (self.h * self.t * self.w / 2 * (W @ _WG)
                    - 0.5 * self.h * self.EI0 * self._kappa_edges(phi)[f] ** 2)
        Es = float(np.sum(U))
        ul = np.asarray(q, float)[self.nr:]
        return Es + 0.5 * np.sum(self._EI_nodes() * phi ** 2 / self._vor()) + 0.5 * ul @ self.K_loc @ ul

    def _vor(self):
        """Voronoi length of each turning-angle node: h inside, h/2 at a clamp (the ghost
        edge stands for the clamped tangent at the end point itself)."""
        n_ang = self.ne - 1 + int(self.ghost_start) + int(self.ghost_end)
        v = np.full(n_ang, self.h)
        if self.ghost_start:
            v[0] = self.h / 2
        if self.ghost_end:
            v[-1] = self.h / 2
        return v

    def internal(self, q, tangent=True):
        """(f_int, K).  K by central differences of the exact gradient (all perturbations in
        one batched gradient evaluation), with the band
        structure used: node i's gradient depends on nodes i-2..i+2 only (i-3..i+3 with the
        stretch-bending coupling), so DOFs whose nodes are 5 (7) apart are perturbed
        together (10 (14) gradient pairs instead of 2n)."""
        q = np.asarray(q, float)
        r = self.nodes(q)
        if self.stretch_floor is not None:
            phi = self._turning_angles(r)
            lam_e = np.linalg.norm(np.diff(r, axis=0), axis=1) / self.h
            lam = self._stretch_eff(lam_e, phi)[self._mr]
            if self._fibre is not None:
                lam = np.concatenate([lam, self._fibre_stretches(lam_e, phi).ravel()])
            if lam.size and lam.min() < self.stretch_floor:
                from .fem import MechanicsConvergenceError

                raise MechanicsConvergenceError(
                    f"rod: matrix compressed to a stretch of {lam.min():.4f}, below the "
                    f"Mooney-Rivlin law's zero-stress stretch {self.stretch_floor:.4f} (collapse)")
        f = self._gradient_full(r).ravel()[self.free]
        ul = q[self.nr:]
        if self.n > self.nr:
            f = np.concatenate([f, self.K_loc @ ul])
        if not tangent:
            return f, None
        nr = self.nr
        if not hasattr(self, "_colors"):
            node = self.free // 2
            # with the stretch-bending coupling an edge's energy reaches one node further
            band = 2 if (self._yc is None and self._fibre is None) else 3
            near = np.abs(node[:, None] - node[None, :]) <= band   # nodes within the band
            self._colors = []
            period = 2 * band + 1
            for color in range(2 * period):
                sel = np.nonzero((node % period) * 2 + self.free % 2 == color)[0]
                if sel.size:
                    # the column each row belongs to within this colour (at most one)
                    owner = np.full(nr, -1)
                    for c in sel:
                        owner[near[:, c]] = c
                    self._colors.append((sel, np.nonzero(owner >= 0)[0], owner[owner >= 0]))
        K = np.zeros((self.n, self.n))
        h = 1e-7 * self.L
        nc = len(self._colors)
        D = np.zeros((nc, self.n))
        for k, (sel, _, _) in enumerate(self._colors):
            D[k, sel] = h
        R = np.broadcast_to(self.nodes0.ravel(), (2 * nc, self.nodes0.size)).copy()
        R[:, self.free] += np.concatenate([q + D, q - D])[:, :nr]
        G = self._gradient_full(R.reshape(2 * nc, -1, 2)).reshape(2 * nc, -1)[:, self.free]
        for k, (sel, rows, cols) in enumerate(self._colors):
            K[rows, cols] = ((G[k] - G[nc + k]) / (2 * h))[rows]
        K = 0.5 * (K + K.T)
        K[nr:, nr:] = self.K_loc
        return f, K

    # -- outputs --------------------------------------------------------------------------
    def end_angle(self, q):
        """Tangent angle at s = length (deg, ccw +): the last two edge angles (at
        s = L - h/2 and L - 3h/2) extrapolated linearly to the end, O(h^2)."""
        r = self.nodes(q)
        e1, e2 = r[-1] - r[-2], r[-2] - r[-3]
        t1 = np.arctan2(e1[1], e1[0])
        t2 = t1 - np.arctan2(e2[0] * e1[1] - e2[1] * e1[0], e2 @ e1)
        if self.ghost_end:
            return 0.0
        return float(np.degrees(t1 + 0.5 * (t1 - t2)))

    def curvature(self, q):
        return self._turning_angles(self.nodes(q)) / self.h

    def fibre_stretch_range(self, q):
        """(smallest, largest) fibre stretch: on matrix edges the axial stretch times
        (1 -+ |kappa| w/2) at the strip's edges; on calibrated sections over particles
        (which follow the matrix law) the stretch at their neutral axis."""
        r = self.nodes(q)
        lam = np.linalg.norm(np.diff(r, axis=0), axis=1) / self.h
        soft = self._soft
        kap = np.abs(self.curvature(q))
        off = 1 if self.ghost_start else 0
        kap_e = np.maximum(kap[off:off + self.ne], kap[off + 1:off + 1 + self.ne]) \
            if kap.size >= off + 1 + self.ne else np.zeros(self.ne)
        if not np.any(soft):
            return 1.0, 1.0
        lo = lam * (1.0 - kap_e * self.w / 2)
        hi = lam * (1.0 + kap_e * self.w / 2)
        # calibrated (matrix-law) sections over particles: their neutral-axis stretch
        part = self._mr & ~soft
        if np.any(part):
            le = self._stretch_eff(lam, self._turning_angles(r))
            lo[part], hi[part] = le[part], le[part]
            soft = soft | part
        return float(np.min(lo[soft])), float(np.max(hi[soft]))

    def min_stretch(self, q):
        """Smallest fibre stretch: axial stretch times (1 - |kappa| w/2), outside particles."""
        return self.fibre_stretch_range(q)[0]

    def observables(self, q):
        r = self.nodes(q)
        lo, hi = self.fibre_stretch_range(q)
        dl = float(r[-1, 0] - r[0, 0] - self.L)
        strip = dl
        if self.bc == "free" and self.particles.positions.shape[0] >= 2:
            # as the FEM models: with free ends, the x-displacement difference of the end
            # particles (the unloaded strip ends follow the rod, not the local deformation
            # around the particles, which the rod carries in the particles' offsets)
            X0 = self.particles.positions
            i0, i1 = int(np.argmin(X0[:, 0])), int(np.argmax(X0[:, 0]))
            X = self.particle_positions(q)
            dl = float((X[i1, 0] - X0[i1, 0]) - (X[i0, 0] - X0[i0, 0]))
        return {"length_change": dl, "strip_length_change": strip,
                "bending_angle": self.end_angle(q),
                "tip_deflection": float(r[-1, 1]),
                "min_stretch": lo, "max_stretch": hi}

    def check(self, q):
        """``stretch_instability`` when a fibre stretch leaves the law's stable range
        (compression below l_min, or tension above l_max for laws that have one)."""
        lo, hi = self.fibre_stretch_range(q)
        out = []
        if self._lc is not None and lo < self._lc:
            out.append({"kind": "stretch_instability", "min_stretch": lo, "limit": self._lc})
        if self._lt is not None and hi > self._lt:
            out.append({"kind": "stretch_instability", "max_stretch": hi, "limit": self._lt})
        u = np.linalg.norm(self._offsets(q), axis=1) / self.particles.radii
        if u.size and float(u.max()) > LOCAL_LIMIT:
            # the Stokes local compliance is linear elasticity about the reference state
            out.append({"kind": "local_compliance_limit", "max_offset_R": float(u.max()),
                        "limit": LOCAL_LIMIT})
        return out

    def outline(self, q):
        """Deformed strip outline (closed polygon, (M, 2) m) for pictures."""
        r = self.nodes(q)
        e = np.diff(r, axis=0)
        t = np.vstack([e[0], (e[:-1] + e[1:]) / 2, e[-1]])
        nrm = _perp(t / np.linalg.norm(t, axis=1)[:, None])
        top = r + nrm * self.w / 2
        bot = r - nrm * self.w / 2
        return np.vstack([bot, top[::-1], bot[:1]])

    # -- direct static solve (validation) -------------------------------------------------
    def solve(self, load_fn, q=None, tol=1e-9, max_iter=50):
        """Newton for f_int(q) = load_fn(q) (a generalized external force, no stiffness)."""
        q = self.q0.copy() if q is None else q.copy()
        for it in range(max_iter):
            f, K = self.internal(q)
            r = f - load_fn(q)
            h = 1e-7 * self.L
            Kl = np.zeros_like(K)
            for c in range(self.n):
                dq = np.zeros(self.n)
                dq[c] = h
                Kl[:, c] = (load_fn(q + dq) - load_fn(q - dq)) / (2 * h)
            dq = np.linalg.solve(K - Kl, -r)
            q += dq
            if np.linalg.norm(dq) < tol * self.L:
                return q, it + 1
        raise RuntimeError(f"rod Newton did not converge in {max_iter} iterations")

    def end_moment_load(self, M):
        """Generalized load of a moment M (N m, counterclockwise) at the x = length end."""
        def load(q):
            r = self.nodes(q)
            e = r[-1] - r[-2]
            g = _perp(e) / (e @ e)
            full = np.zeros_like(r)
            full[-2] -= M * g
            full[-1] += M * g
            return np.concatenate([full.ravel()[self.free], np.zeros(self.n - self.nr)])
        return load
