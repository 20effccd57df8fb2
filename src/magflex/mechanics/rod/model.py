"""Geometrically exact planar rod (extensible elastica) for slender strips with particles.

Inputs: the particles (in the strip's mid-plane z = 0), the strip's length, in-plane width w
and thickness t (m or strings with units), the matrix law (any
:class:`~magflex.design.hyperelastic.HyperelasticLaw`), the support ``bc``, the number of
elements.  Outputs (the :class:`~magflex.mechanics.base.MechanicsModel` interface, SI):
f_int(q) and K(q), particle centres X(q) and their Jacobian, the geometric load stiffness,
observables (``length_change`` m, ``bending_angle`` deg, fibre stretches), events, the
mass matrix, the rigid-body modes, an outline and a VTU file.

Kinematics.  The strip lies along x in [-length/2, length/2] (centred on the origin like
``Particles.row``), its centreline at y = 0; bending is in-plane (about z).  Nodes r_i,
edges e_i = r_(i+1) - r_i of reference length h;
    stretching  E_s = sum h t int_w W(lambda - y kappa_e) dy     (matrix law, 5 Gauss fibres)
    bending     E_b = sum 1/2 EI phi_i^2 / v_i,   phi_i = turning angle at node i,
with v_i the Voronoi length (a clamped end adds a fixed ghost edge and a half cell).  The
discretisation converges to the extensible elastica at O(h^2) and is exact for rotations of
any size.  E = 2 G (1 + nu), EI = E t w^3 / 12.

Material (``axial_law="law"``, the default).  The matrix follows its law's incompressible
uniaxial response W(l), scaled by c = E / 3G so that the small-strain modulus is E,
integrated over the width of each matrix edge (``fibres=True``) less the linear bending the
node energy already carries: the model is the linear one at small strains, and the
compressed side of a bent strip follows the law.  A law whose stress returns to zero in
compression (the paper's Mooney-Rivlin, at l* = -C01/C10) collapses below l*: ``internal``
raises :class:`~magflex.errors.MechanicsConvergenceError` there, as the FEM matrix does.
``axial_law="linear"`` gives E A (l - 1).

Particles.  Each particle p sits at arclength s_p = x of its centre and offset e_p = y
across the strip; its centre X_p = A_p + (e_p + u_n) n(c_p) + u_t t(c_p) moves with the
section: A_p is the attachment point on the centreline, c_p the chord of the particle's
section (the nodes bounding the edges it covers, ~2R long) and u_p = (u_t, u_n) its local
offset (below).  Magnetic forces and particle torques act through these exact kinematics,
with their geometric stiffness.

Sections over a particle (``rigid_particles``).  The iron does not deform, but the section
it sits in does (the matrix beside the sphere shears past it).  With the defaults
(``rigid_particles=True``, ``local_compliance="fem"``) the sections over the particles are
fitted, in one linear 3D FEM solve of the clamped strip, to the end responses to loads on
the particle farthest from the clamp: the EI factor to the end rotation under a torque, the
EA factor to the end's axial motion under an axial force, and, for rows off the axis, a
neutral-axis shift y_c = zeta e_p towards the iron (the stretch-bending coupling of an
eccentric stiff inclusion: such an edge's strain is taken at y_c) fitted with EA to the
axial motion under the torque.  These sections follow the matrix law.  Without the FEM:
rigid (``True``: x 1e3), none (``False``), a factor, or a pair (EA, EI).

Local compliance (``local_compliance=``).  A rod sees only the cross-section's stretching and
bending, not the local deformation of the matrix around each rigid sphere.  Each particle's
offset u_p carries the energy 1/2 u^T M^-1 u (a compliance M, 2N x 2N, in series with the rod):

* ``"fem"`` (default): from the same linear 3D FEM solve, compared with the bare rod on the
  2N - 3 self-equilibrated in-plane load patterns (no net force or moment, so the supports
  drop out): M = S (S^T (C_3D - C_rod) S) S^T + (Stokes mobility on the rigid motions), mirror
  symmetries imposed exactly; exact at small loads for these patterns by construction (a
  difference eigenvalue below 1% of the largest, a 3D mesh too coarse, is raised to it and
  reported).  Cached per geometry (in memory; ``magflex deform`` also keeps it in the output
  folder).  Why: the spheres fill much of the cross-section, so the free surfaces make the
  matrix around them far softer than an unbounded medium.
* ``"stokes"``: analytic, no FEM: linear incompressible elasticity is Stokes flow (displacement
  for velocity, G for viscosity); M is the Rotne-Prager-Yamakawa mobility of the spheres in an
  unbounded medium, M_pp = I / (6 pi G R_p), M_pq = [(1 + s2/3) I + (1 - s2) e e^T] / (8 pi G d),
  s2 = (R_p^2 + R_q^2)/d^2.  Right for spheres deep inside a large matrix.
* ``"none"``: the bare rod.

Sphere rotations stay tied to their section (no rotlet compliance).  The local model is
linear: an offset beyond LOCAL_LIMIT = 0.25 R is reported (``local_compliance_limit``).
The accuracy of the calibrated rod against the 3D FEM is in the README (validation).
"""
from __future__ import annotations

import numpy as np

from ...design.materials import matrix_material
from ...errors import MagflexInputError
from ...geometry import strip_band
from ...units import to_si
from ...validate import fail
from ..base import BOUNDARY_CONDITIONS, MechanicsModel
from .calibration import _RIGID, calibration_key, fem_calibration
from .energy import EnergyMixin
from .kinematics import KinematicsMixin
from .local import perp as _perp, stokes_mobility

BCS = ("clamped", "free", "clamped-both", "sliding", "none")   # see BOUNDARY_CONDITIONS
LOCAL_LIMIT = 0.25  # x R: particle offset from its rod attachment beyond which the linear
#                     (small-strain) local compliance is reported as out of its range


class RodModel(KinematicsMixin, EnergyMixin, MechanicsModel):
    """Planar rod model of a strip with embedded particles.

    ``bc``: one of :data:`~magflex.mechanics.base.BOUNDARY_CONDITIONS` (``clamped``,
    ``clamped-both``, ``sliding``, ``free``: node 0 pinned and the first edge's direction
    held; ``none``: no support, for dynamics).
    """

    def __init__(self, particles, length, width, thickness, material="silicone", bc="clamped",
                 n_elements=80, rigid_particles=True, local_compliance="fem",
                 axial_law="law", fibres=True):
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
        if axial_law == "mooney-rivlin":     # (the name before other laws existed)
            axial_law = "law"
        if axial_law not in ("law", "linear"):
            fail("axial_law", "'law' (the matrix material's own law) or 'linear'", axial_law)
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
        self.calibration_key = None
        if local_compliance == "fem" and (len(R) >= 2 or calibrate):
            self.calibration_key = calibration_key(self, fa, fb, calibrate)
            fa, fb, M, self.calibration = fem_calibration(self, fa, fb, calibrate)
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
        # each particle's frame: the chord of its section (the nodes bounding the edges it
        # covers, ~2R long); a frame on one short edge would swing an offset particle on a
        # lever arm far longer than the edge (a spurious geometric instability once the
        # particles are pressed together)
        self.fa_p, self.fb_p = self.k_p.copy(), self.k_p + 1
        for p in range(len(R)):
            cover = np.nonzero(self._owner == p)[0]
            if cover.size:
                self.fa_p[p], self.fb_p[p] = int(cover.min()), int(cover.max()) + 1
        # DOFs: node coordinates not fixed by the supports
        nodes = np.stack([np.linspace(-self.L / 2, self.L / 2, n + 1), np.zeros(n + 1)], axis=1)
        self.nodes0 = nodes
        fixed = np.zeros((n + 1, 2), bool)
        fixed[0] = bc != "none"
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
                M = stokes_mobility(X[:, :2], R, self.mat.G)
            K = np.linalg.inv(M)
            self.K_loc = 0.5 * (K + K.T)
        self.n = self.nr + self.K_loc.shape[0]
        self.q0 = np.zeros(self.n)
        self.ghost_start = bc in ("clamped", "clamped-both", "sliding")
        self.ghost_end = bc == "clamped-both"
        self._lc, self._lt = self.mat.stable_range()
        self.stretch_floor = self.mat.zero_stress_stretch if axial_law == "law" else None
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
        self._fibre = (self._soft & self._mr) if (fibres and axial_law == "law") else None
        if self._fibre is not None and not np.any(self._fibre):
            self._fibre = None
        if calibrate and self.calibration.get("neutral_axis_shift"):
            self._set_neutral_axis(self.calibration["neutral_axis_shift"])

    # -- inertia and rigid modes ------------------------------------------------------------
    def mass_matrix(self, q):
        """Lumped mass matrix (n, n) at q: the matrix material at the nodes (density x width x
        thickness x Voronoi length), each particle's excess mass over the matrix it displaces,
        (rho_p - rho_m) V_p, at its centre (through the exact particle Jacobian, so the
        offsets carry it too) and its rotary inertia 2/5 m_p R_p^2 on its edge's angle.
        Units kg on displacements (the generalized coordinates are all lengths).  The rotary
        inertia of the matrix cross-sections is neglected (slender strip)."""
        q = np.asarray(q, float)
        v = np.full(self.ne + 1, self.h)
        v[0] = v[-1] = self.h / 2
        m_nodes = self.mat.density * self.w * self.t * v
        M = np.zeros((self.n, self.n))
        idx = np.arange(self.nr)
        M[idx, idx] = m_nodes[self.free // 2]
        P = self.particle_jacobian(q)
        Ja = self._angle_jacobian(q)
        R = self.particles.radii
        for p, mat in enumerate(self.particles.materials):
            V = 4.0 / 3.0 * np.pi * R[p] ** 3
            Pp = P[3 * p:3 * p + 2]
            M += (mat.density - self.mat.density) * V * (Pp.T @ Pp)
            M += 0.4 * mat.density * V * R[p] ** 2 * np.outer(Ja[p], Ja[p])
        return 0.5 * (M + M.T)

    def rigid_modes(self, q):
        """In-plane rigid motions (n, 3): x and y translation and rotation about the origin of
        all nodes (the local offsets, in their edges' frames, do not change); only for
        ``bc="none"`` (the other supports remove them: (n, 0))."""
        if self.bc != "none":
            return np.zeros((self.n, 0))
        r = self.nodes(q)
        Z = np.zeros((self.n, 3))
        full = np.zeros((r.size, 3))
        full[0::2, 0] = 1.0
        full[1::2, 1] = 1.0
        full[0::2, 2] = -r[:, 1]
        full[1::2, 2] = r[:, 0]
        Z[:self.nr] = full[self.free]
        return Z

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

    def band(self, q):
        """(lower, upper) edges (n + 1, 2) m of the deformed strip around its centreline."""
        return strip_band(self.nodes(q), self.w)

    def outline(self, q):
        """Deformed strip outline for pictures: a list with one closed polygon (M, 2), m."""
        bot, top = self.band(q)
        return [np.vstack([bot, top[::-1], bot[:1]])]

    def export_vtu(self, q, path):
        """ParaView file of the deformed strip (quads between the band's edges) with the
        point data ``displacement_m``; returns the path."""
        from ...io.vtk import write_vtu

        bot0, top0 = self.band(self.q0)
        bot, top = self.band(q)
        n = bot.shape[0]
        pts, ref = np.vstack([bot, top]), np.vstack([bot0, top0])
        quads = [(i, i + 1, n + i + 1, n + i) for i in range(n - 1)]
        return write_vtu(path, pts, quads, {"displacement_m": pts - ref})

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
