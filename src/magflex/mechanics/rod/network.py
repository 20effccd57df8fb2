"""Rod networks: planar robot bodies made of arms clamped to a rigid base.

Each arm is a :class:`~magflex.mechanics.rod.model.RodModel` of its own strip (length,
in-plane width, thickness, particles), calibrated the same way as a single strip, in its
*arm frame*: arclength s from the root (s = 0) to the tip (s = length) along the arm's axis,
y across it (+y to the left of the axis), z out of the plane.  The arm's root sits at
``root`` (m, body frame) with its axis at ``angle`` (rad, counterclockwise from +x); the
body-frame position of an arm-frame point (s, y) is

    X = root + Rot(angle) (s, y).

The base is held and each arm is joined to it at its root (``bc="clamped"``), so the arms'
elastic energies add and the network's stiffness is block-diagonal over the arms; what
couples them is the magnetic field of all particles and contact (below).  ``joints``:
``"rigid"`` (a clamped root), ``"calibrated"`` (an elastic root whose rotational
compliance makes each arm's rotation under a torque on its outermost particle equal that of
a linear 3D FEM of the whole body clamped on the base's back face: the base is silicone too,
and a jaw turns in it; :mod:`magflex.mechanics.rod.joints`) or one compliance per arm
(rad per N m).

Generalized coordinates: the arms' q in order.  Particles: the arms' particles in order (the
network's ``particles`` are in the body frame).  Everything of the
:class:`~magflex.mechanics.base.MechanicsModel` interface maps through the fixed rotations:
forces and torques into each arm's frame, positions and Jacobians out of it.

Contact (``contact=``, a :class:`~magflex.mechanics.contact.ContactModel`) adds its penalty
energy over the arms' centreline nodes to the elastic energy: ``internal`` then includes the
contact forces, and ``contact_report(q)`` gives the normal forces, gaps and contact points.
"""
from __future__ import annotations

import numpy as np

from ...design.particles import Particles
from ...errors import MagflexInputError
from ...units import to_si, vector_to_si
from ...validate import fail
from ..base import MechanicsModel


def rotation2(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def rotation3(angle):
    Q = np.eye(3)
    Q[:2, :2] = rotation2(angle)
    return Q


class Arm:
    """One arm of a body (module docstring): a strip of ``length`` x ``width`` (in-plane) x
    ``thickness`` with its root at ``root`` (body frame, m) and its axis at ``angle`` (rad or
    "30 deg"), carrying ``particles`` given in the arm frame (s along the arm from the root,
    y across), or placed by :meth:`row`."""

    def __init__(self, length, width, thickness, particles, angle=0.0, root=(0.0, 0.0),
                 n_elements=40, name=None):
        self.length = float(to_si(length, "length", "length"))
        self.width = float(to_si(width, "length", "width"))
        self.thickness = float(to_si(thickness, "length", "thickness"))
        for nm, v in (("length", self.length), ("width", self.width), ("thickness", self.thickness)):
            if not v > 0:
                fail(f"arm {name or ''} {nm}".replace("  ", " "), "a positive length", v)
        self.angle = float(to_si(angle, "dimensionless", "angle"))
        self.root = vector_to_si(root, "length", "root", size=2)
        if not isinstance(particles, Particles):
            fail("particles", "magflex Particles in the arm frame (s from the root, y across)", particles)
        self.particles = particles
        self.n_elements = int(n_elements)
        self.name = name or "arm"
        X = particles.positions
        R = particles.radii
        for i, (s, y, z) in enumerate(X):
            if not (R[i] <= s <= self.length - R[i]) or abs(y) + R[i] > self.width / 2 * (1 + 1e-12):
                raise MagflexInputError(
                    f"Input {self.name}.particles[{i}] at s = {s:.4g} m, y = {y:.4g} m (radius "
                    f"{R[i]:.4g} m) must be inside the arm: s in [R, length - R] = [{R[i]:.4g}, "
                    f"{self.length - R[i]:.4g}] m and |y| + R <= width/2 = {self.width / 2:.4g} m")

    @classmethod
    def with_row(cls, length, width, thickness, count, gap, radius="180 um", material="iron",
                 side="center", at=None, row_angle=0.0, angle=0.0, root=(0.0, 0.0), n_elements=40,
                 name=None):
        """An arm with a row of ``count`` particles (surface ``gap``, a length or "0.5 R").

        ``side``: ``"center"`` (on the axis), ``"left"`` / ``"right"`` (touching the arm's
        left (+y) / right (-y) edge less ``margin`` = 0, i.e. |y| = width/2 - R), or an offset
        y (m or a string).  ``at``: the arclength of the row's centre (default: the middle of
        the arm).  ``row_angle``: the row's angle to the arm's axis (rad or "20 deg")."""
        from ...design.particles import parse_gap

        L = float(to_si(length, "length", "length"))
        w = float(to_si(width, "length", "width"))
        R = float(to_si(radius, "length", "radius"))
        D = parse_gap(gap, R)
        if side in ("center", "centre"):
            y = 0.0
        elif side == "left":
            y = w / 2 - R
        elif side == "right":
            y = -(w / 2 - R)
        else:
            y = float(to_si(side, "length", "side"))
        s0 = L / 2 if at is None else float(to_si(at, "length", "at"))
        a = float(to_si(row_angle, "dimensionless", "row_angle"))
        p = Particles.row(count, D, radius=R, direction=(np.cos(a), np.sin(a), 0.0),
                          center=(s0, y, 0.0), material=material)
        return cls(L, w, thickness, p, angle=angle, root=root, n_elements=n_elements, name=name)

    def to_body(self, pts):
        """Arm-frame points (..., 2) -> body frame."""
        return self.root + np.asarray(pts, float) @ rotation2(self.angle).T

    def outline(self):
        """The arm's rectangle (5, 2) in the body frame (closed)."""
        L, h = self.length, self.width / 2
        return self.to_body(np.array([[0, -h], [L, -h], [L, h], [0, h], [0, -h]], float))


def _mirror_signs(r0, r1):
    """The signs S with E_r1(q) = E_r0(S q) when rod r1 is rod r0 mirrored across its axis
    (:meth:`RodNetwork.twins`), else None."""
    same = (r0.n == r1.n and r0.nr == r1.nr and np.array_equal(r0.free, r1.free)
            and type(r0) is type(r1) and (r0.mat is r1.mat or r0.mat == r1.mat)
            and all(getattr(r0, a) == getattr(r1, a) for a in ("h", "w", "t", "L", "ne", "axial_law",
                                                               "stretch_floor", "ghost_start", "ghost_end"))
            and getattr(r0, "joint_compliance", 0.0) == getattr(r1, "joint_compliance", 0.0)
            and all(np.array_equal(getattr(r0, a), getattr(r1, a))
                    for a in ("EA", "EI_edge", "nodes0", "k_p", "xi_p", "fa_p", "fb_p", "_mr"))
            and np.array_equal(r0.e_p, -r1.e_p)
            and (r0._fibre is None) == (r1._fibre is None)
            and (r0._fibre is None or np.array_equal(r0._fibre, r1._fibre))
            and (r0._yc is None) == (r1._yc is None)
            and (r0._yc is None or np.array_equal(r0._yc, -r1._yc)))
    if not same:
        return None
    S = np.where(r0.free % 2 == 0, 1.0, -1.0)
    if r0.n > r0.nr:
        S = np.concatenate([S, np.tile([1.0, -1.0], (r0.n - r0.nr) // 2)])
    Sl = S[r0.nr:]
    if not np.allclose(r1.K_loc, Sl[:, None] * r0.K_loc * Sl[None, :], rtol=1e-12, atol=0):
        return None
    q = np.random.default_rng(0).standard_normal(r0.n) * 1e-3 * r0.h
    f0, K0 = r0.internal(S * q)
    f1, K1 = r1.internal(q)
    if (np.abs(f1 - S * f0).max() > 1e-9 * np.abs(f1).max()
            or np.abs(K1 - S[:, None] * K0 * S[None, :]).max() > 1e-9 * np.abs(K1).max()):
        return None
    return S


class RodNetwork(MechanicsModel):
    """Arms clamped to a rigid, held base (module docstring).

    ``base``: the base's outline (M, 2) m in the body frame, for pictures, drawings and the
    FEM body (optional).  ``contact``: a :class:`~magflex.mechanics.contact.ContactModel`
    or None.  Remaining keywords go to every arm's :class:`RodModel` (e.g.
    ``local_compliance``).
    """

    bc = "clamped"

    def __init__(self, arms, material="silicone", base=None, contact=None, joints="rigid",
                 **rod_options):
        from .model import RodModel

        if not arms:
            fail("arms", "at least one Arm", arms)
        for k, a in enumerate(arms):
            if not isinstance(a, Arm):
                fail(f"arms[{k}]", "an Arm", a)
        self.arms = list(arms)
        self.material = material
        self.rods = []
        for a in self.arms:
            # the rod's strip is centred on its origin: arclength s is x + length/2
            pl = a.particles.moved(a.particles.positions - np.array([a.length / 2, 0.0, 0.0]))
            self.rods.append(RodModel(pl, a.length, a.width, a.thickness, material, bc="clamped",
                                      n_elements=a.n_elements, **rod_options))
        self.mat = self.rods[0].mat
        sizes = [r.n for r in self.rods]
        self._q_slices = [slice(s, s + n) for s, n in zip(np.cumsum([0] + sizes[:-1]), sizes)]
        counts = [len(a.particles) for a in self.arms]
        self._p_slices = [slice(s, s + n) for s, n in zip(np.cumsum([0] + counts[:-1]), counts)]
        self.n = int(sum(sizes))
        self.q0 = np.zeros(self.n)
        self._Q3 = [rotation3(a.angle) for a in self.arms]
        self._shift = [np.array([a.length / 2, 0.0, 0.0]) for a in self.arms]
        X = np.vstack([self._to_body(k, r.particles.positions) for k, r in enumerate(self.rods)])
        R = np.concatenate([a.particles.radii for a in self.arms])
        mats = [m for a in self.arms for m in a.particles.materials]
        self._check_arms_apart()
        self.particles = Particles(X, radius=R, material=mats)     # (checks overlaps)
        self.base = None if base is None else np.asarray(base, float)
        self.contact = contact
        if contact is not None:
            contact.attach(self)
        self.calibration = {f"{a.name}": r.calibration for a, r in zip(self.arms, self.rods)}
        self.calibration_keys = [r.calibration_key for r in self.rods]
        self.joints_key = None
        if isinstance(joints, str) and joints == "calibrated":
            from .joints import calibrate_joints

            joints, self.joints_key, info = calibrate_joints(self)
            self.calibration["joints"] = info
        elif isinstance(joints, str) and joints != "rigid":
            fail("joints", "'rigid', 'calibrated' or one root compliance (rad per N m) per arm", joints)
        if not isinstance(joints, str):
            c = np.asarray(joints, float).ravel()
            if c.shape != (len(self.arms),) or not np.all(np.isfinite(c)) or np.any(c < 0):
                fail("joints", f"{len(self.arms)} root compliances >= 0 (rad per N m)", joints)
            for r, ck in zip(self.rods, c):
                r.joint_compliance = float(ck)
        self.joint_compliances = [float(getattr(r, "joint_compliance", 0.0)) for r in self.rods]
        self._twins = None      # (found again with the roots' compliances: the joints' calibration ran without)

    def _check_arms_apart(self):
        """Arms may overlap only where they join the base: two arms' bands must be apart at
        every pair of points farther than the two half widths from both roots."""
        nodes = self.arm_nodes(self.q0)
        for a in range(len(self.arms)):
            for b in range(a + 1, len(self.arms)):
                A, B = self.arms[a], self.arms[b]
                reach = A.width / 2 + B.width / 2
                sa = np.linspace(0, A.length, nodes[a].shape[0])
                sb = np.linspace(0, B.length, nodes[b].shape[0])
                D = np.linalg.norm(nodes[a][:, None] - nodes[b][None], axis=2)
                far = (sa[:, None] > reach) & (sb[None, :] > reach)
                bad = (D < reach * (1 - 1e-9)) & far
                if np.any(bad):
                    i, j = np.argwhere(bad)[0]
                    raise MagflexInputError(
                        f"Input arms {A.name!r} and {B.name!r} must not overlap away from the base; "
                        f"instead they overlap at s = {sa[i]:.4g} m of {A.name!r} and s = {sb[j]:.4g} m "
                        f"of {B.name!r} (centrelines {D[i, j]:.4g} m apart, widths need {reach:.4g} m)")

    # -- frames -----------------------------------------------------------------------------
    def _to_body(self, k, Xrod):
        a = self.arms[k]
        pts = (np.asarray(Xrod, float) + self._shift[k]) @ self._Q3[k].T
        pts[:, :2] += a.root
        return pts

    def split(self, q):
        q = np.asarray(q, float)
        if q.shape != (self.n,):
            fail("q", f"{self.n} generalized coordinates", f"shape {q.shape}")
        return [q[s] for s in self._q_slices]

    def arm_nodes(self, q):
        """Centreline nodes (n_k + 1, 2) of every arm in the body frame, m."""
        return [self.arms[k].to_body(r.nodes(qk) + self._shift[k][:2])
                for k, (r, qk) in enumerate(zip(self.rods, self.split(q)))]

    def node_jacobians(self):
        """d(body-frame nodes of every arm)/dq (n_nodes, 2, n), the arms' nodes stacked in
        order: constant (cached)."""
        if getattr(self, "_Jn", None) is None:
            parts = []
            for k, r in enumerate(self.rods):
                Jk = np.zeros((r.nodes0.shape[0], 2, self.n))
                Jk[:, :, self._q_slices[k]] = self.node_jacobian(k).reshape(r.nodes0.shape[0], 2, -1)
                parts.append(Jk)
            self._Jn = np.concatenate(parts, axis=0)
        return self._Jn

    @property
    def stacked(self):
        """Every arm's particle sections on the stacked nodes (:class:`.stacked.StackedArms`,
        built once): the one-pass kinematics and load terms of the time integrator."""
        if getattr(self, "_stack", None) is None:
            from .stacked import StackedArms

            self._stack = StackedArms(self)
        return self._stack

    def body_kinematics(self, q):
        """(nodes (n_nodes, 2), particle centres (N, 2), their Jacobian (N, 2, n)) of every
        arm in the body frame, in one pass: the same as :meth:`arm_nodes`,
        :meth:`particle_positions` and :meth:`particle_jacobian`."""
        return self.stacked.kinematics(q)

    def node_gradient_to_q(self, k, g_body):
        """dE/dq_k from dE/d(arm k's body-frame nodes) (n_k + 1, 2)."""
        g_arm = np.asarray(g_body, float) @ rotation2(self.arms[k].angle)   # Rot^T g, row-wise
        r = self.rods[k]
        out = np.zeros(r.n)
        out[:r.nr] = g_arm.ravel()[r.free]
        return out

    def node_jacobian(self, k):
        """d(body-frame nodes of arm k, flattened)/dq_k: a constant matrix (2(n+1), n_k)."""
        r = self.rods[k]
        J = np.zeros((r.nodes0.size, r.n))
        J[r.free, np.arange(r.nr)] = 1.0
        Q = np.kron(np.eye(r.nodes0.shape[0]), rotation2(self.arms[k].angle))
        return Q @ J

    # -- the MechanicsModel interface -----------------------------------------------------
    def elastic(self, q, tangent=True):
        """The arms' elastic (f_int, K), without contact.  Mirror-image twin arms (see
        :meth:`twins`) are evaluated together, the second mirrored onto the first: one
        batched evaluation instead of two (the same numbers to round-off)."""
        f = np.zeros(self.n)
        K = np.zeros((self.n, self.n)) if tangent else None
        qs = self.split(q)
        pairs = self.twins()
        done = set()
        for k0, k1, S in pairs:
            fb, Kb = self.rods[k0].internal(np.stack([qs[k0], S * qs[k1]]), tangent=tangent)
            s0, s1 = self._q_slices[k0], self._q_slices[k1]
            f[s0], f[s1] = fb[0], S * fb[1]
            if tangent:
                K[s0, s0], K[s1, s1] = Kb[0], S[:, None] * Kb[1] * S[None, :]
            done |= {k0, k1}
        for k, (r, s, qk) in enumerate(zip(self.rods, self._q_slices, qs)):
            if k in done:
                continue
            fk, Kk = r.internal(qk, tangent=tangent)
            f[s] = fk
            if tangent:
                K[s, s] = Kk
        return f, K

    def twins(self):
        """[(k0, k1, S)]: arm k1's rod is arm k0's mirrored across its axis (the same strip,
        law, discretisation, root compliance and calibration, particles at -y), so that
        E_k1(q) = E_k0(S q) with S the signs (+1 along, -1 across the axis; local offsets
        (+1, -1)).  Found once: the parameters compared, then the gradient and tangent at a
        bent state checked against the mirrored ones (to 1e-9)."""
        if getattr(self, "_twins", None) is None:
            self._twins, used = [], set()
            for k1, r1 in enumerate(self.rods):
                for k0 in range(k1):
                    if k0 in used or k1 in used:
                        continue
                    S = _mirror_signs(self.rods[k0], r1)
                    if S is not None:
                        self._twins.append((k0, k1, S))
                        used |= {k0, k1}
        return self._twins

    def internal(self, q, tangent=True):
        f, K = self.elastic(q, tangent)
        if self.contact is not None:
            fc, Kc = self.contact.forces(q, tangent)
            f = f + fc
            if tangent:
                K = K + Kc
        return f, K

    def particle_positions(self, q):
        return np.vstack([self._to_body(k, r.particle_positions(qk))
                          for k, (r, qk) in enumerate(zip(self.rods, self.split(q)))])

    def particle_jacobian(self, q):
        N = len(self.particles)
        P = np.zeros((3 * N, self.n))
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            ps, s = self._p_slices[k], self._q_slices[k]
            Pk = r.particle_jacobian(qk).reshape(-1, 3, r.n)
            P[3 * ps.start:3 * ps.stop, s] = np.einsum("ij,pjn->pin", self._Q3[k], Pk).reshape(-1, r.n)
        return P

    def _local(self, k, V):
        """Body-frame vectors of arm k's particles -> arm frame (rows)."""
        return np.asarray(V, float)[self._p_slices[k]] @ self._Q3[k]

    def generalized_load(self, q, F, T):
        N = len(self.particles)
        F = np.asarray(F, float).reshape(N, 3)
        T = np.zeros((N, 3)) if T is None else np.asarray(T, float).reshape(N, 3)
        out = np.zeros(self.n)
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            out[self._q_slices[k]] = r.generalized_load(qk, self._local(k, F), self._local(k, T))
        return out

    def torque_load(self, q, Tz):
        """The generalized load (n,) of in-plane torques Tz (N,) N m on the particles alone
        (each turns with its section's chord; :meth:`generalized_load` less P^T F)."""
        Tz = np.asarray(Tz, float)
        out = np.zeros(self.n)
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            out[self._q_slices[k]] = r._angle_jacobian(qk).T @ Tz[self._p_slices[k]]
        return out

    def load_geometric_stiffness(self, q, F):
        N = len(self.particles)
        F = np.asarray(F, float).reshape(N, 3)
        K = np.zeros((self.n, self.n))
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            s = self._q_slices[k]
            K[s, s] = r.load_geometric_stiffness(qk, self._local(k, F))
        return K

    def torque_load_stiffness(self, q, T):
        """d(torque load)/dq: none for in-plane torques (the rod's torques act on angles)."""
        return np.zeros((self.n, self.n))

    def mass_matrix(self, q):
        M = np.zeros((self.n, self.n))
        for r, s, qk in zip(self.rods, self._q_slices, self.split(q)):
            M[s, s] = r.mass_matrix(qk)
        return M

    def tips(self, q):
        """Tip centre (arms, 2) of every arm in the body frame, m."""
        return np.array([nodes[-1] for nodes in self.arm_nodes(q)])

    def observables(self, q):
        tips = self.tips(q)
        tips0 = self.tips(self.q0)
        out = {}
        for k, (a, r, qk) in enumerate(zip(self.arms, self.rods, self.split(q))):
            o = r.observables(qk)
            out[f"{a.name}.bending_angle"] = o["bending_angle"]
            out[f"{a.name}.tip_x"], out[f"{a.name}.tip_y"] = map(float, tips[k])
            out[f"{a.name}.min_stretch"] = o["min_stretch"]
        if len(self.arms) >= 2:
            out["opening"] = float(np.linalg.norm(tips[1] - tips[0]))
            out["opening_change"] = out["opening"] - float(np.linalg.norm(tips0[1] - tips0[0]))
        out["min_stretch"] = min(out[f"{a.name}.min_stretch"] for a in self.arms)
        # the quantities every path picture shows: the first arm's bending and tip motion
        out["bending_angle"] = out[f"{self.arms[0].name}.bending_angle"]
        out["length_change"] = float(np.linalg.norm(tips[0] - tips0[0]))
        if self.contact is not None:
            rep = self.contact.report(q)
            out["contact_force"] = rep["total_normal_force"]
            out["grip_force"] = rep["object_normal_force"]
            out["contact_count"] = float(rep["n_active"])     # (a float: observables are numbers)
        return out

    def check(self, q):
        events = []
        for a, r, qk in zip(self.arms, self.rods, self.split(q)):
            events += [{**e, "arm": a.name} for e in r.check(qk)]
        if self.contact is not None:
            events += self.contact.check(q)
        return events

    def outline(self, q):
        """Deformed outlines for pictures: each arm's strip (closed polygons, m), then the
        base's outline."""
        out = []
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            out.append(self.arms[k].to_body(r.outline(qk)[0] + self._shift[k][:2]))
        if self.base is not None:
            out.append(np.vstack([self.base, self.base[:1]]))
        return out

    def band_mesh(self, q):
        """The arms' bands as quads: (points (M, 2) body frame m, their rest positions (M, 2),
        quads (K, 4) point indices); each arm's bottom edge then its top edge."""
        pts, ref, quads = [], [], []
        base = 0
        for k, (r, qk) in enumerate(zip(self.rods, self.split(q))):
            bot, top = r.band(qk)
            bot0, top0 = r.band(r.q0)
            n = bot.shape[0]
            sh = self._shift[k][:2]
            pts.append(self.arms[k].to_body(np.vstack([bot, top]) + sh))
            ref.append(self.arms[k].to_body(np.vstack([bot0, top0]) + sh))
            quads += [(base + i, base + i + 1, base + n + i + 1, base + n + i) for i in range(n - 1)]
            base += 2 * n
        return np.vstack(pts), np.vstack(ref), np.array(quads, dtype=np.int64)

    def export_vtu(self, q, path):
        """ParaView file of the deformed arms (quads between each arm's band edges) with
        ``displacement_m``; returns the path."""
        from ...io.vtk import write_vtu

        pts, ref, quads = self.band_mesh(q)
        return write_vtu(path, pts, quads, {"displacement_m": pts - ref})
