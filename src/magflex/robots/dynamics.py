"""Equations of motion of a robot's rod network in time: mass points, the field program,
fluid, floor, viscoelasticity (the *system* of :mod:`magflex.robots.integrator`).

Coordinates z = (q, [c_x, c_y, theta]): the network's own coordinates q (the arms' nodes and
the particles' local offsets in the body frame, :class:`~magflex.mechanics.rod.network.RodNetwork`)
and, with ``free=True``, the base's planar rigid motion: a point of the body at X (body
frame) is at x = X_c + c + Rot(theta) (X - X_c) in the world, X_c the base's centroid at
rest.  With ``free=False`` the base is held (the network as in the quasi-static sweeps).

Mass points (SI): every arm node carries the matrix of its Voronoi cell (rho_m w t l_i);
every particle its excess mass over the matrix it displaces, (rho_p - rho_m) V_p, at its
centre (the rod's lumped mass matrix; the spheres' and sections' rotary inertia, ~1e-3 of
the arms', is left out); the free base is two points of half its mass (rho_m x area x
thickness) at +-its radius of gyration about the centroid (same mass, centroid and polar
moment).  Fluid (:class:`~magflex.robots.fluid.FluidModel`): the arms' nodes carry the
resistive-force drag (and, ``quasi-steady``, form drag and added mass) of their cells
(``stokes`` is overdamped: the masses are dropped with the inertia); the
base is a sphere of its volume split over its two points; the particles are inside the
matrix (no drag of their own).

Forces: the network's elastic and contact forces (exact tangent; the elastic one lagged
across Newton matrices while the nodes stay near where it was taken, ``_elastic``); the
magnetic forces and torques of the field program at time t on the particles' world
positions (:mod:`magflex.robots.magnetic_step`), solved **once per time step** at the predicted state and linearised about it with the exact magnetic
stiffness (the corrector moves O(h^3) from the prediction, so the linearisation's error is
O(h^6); the residual is otherwise exact); Kelvin-Voigt viscoelasticity with a relaxation
time tau (a damping tau K on the elastic coordinates); the floor (:mod:`magflex.robots.floor`):
the robot lies in the plane z = 0 on a horizontal floor, gravity along -z presses each point
with its submerged weight (mass less the fluid it displaces; a particle's on the two arm
nodes beside it, :meth:`RobotDynamics._embedded_weight`) and regularised Coulomb friction
(static mu_s, kinetic mu_k) acts in the plane.  Without a floor gravity does not
act in the plane (a planar model: the robot would sink out of it).
"""
from __future__ import annotations

import copy

import numpy as np

from ..coupled import MagneticLoad
from ..validate import fail
from .magnetic_step import MagneticStep, _drot, _rot

G_EARTH = 9.81
# x the rods' element length: how far the nodes may move before the Newton matrix takes a fresh
# elastic tangent (2 swimmer cycles: 0 (always fresh) 10.9 s CPU, 1345 Newton iterations; 0.03
# 9.2 s, 1372; 0.1 9.1 s, 1406; 0.3 9.5 s, 1542; 1 10.2 s, 1633; ten cycles: 0 52.1 s, 0.1 45.9 s)
TANGENT_LAG = 0.1


class RobotDynamics(MagneticStep):
    """The system of a robot network (module docstring).

    Parameters: ``net`` a RodNetwork; ``program`` a FieldProgram; ``fluid`` a FluidModel;
    ``floor`` a FloorFriction or None; ``free`` whether the base moves; ``relaxation_time``
    (s) of the matrix; ``method`` / ``options`` of the magnetic solver; ``gravity``;
    ``magnetic_reuse`` (in units of the smallest particle radius, default 1e-3): in a uniform
    field of unchanged magnitude and body-frame direction, the last magnetic solve (in the
    body frame) is reused while every particle is within this distance of where it was
    solved (the linearisation's force error is then ~ (1e-3)^2 of the forces); 0 solves
    every step.  Between reuses the forces are solved afresh and the stiffness is taken
    from the last stiffness solve nearby (``_stale_stiffness``)."""

    def __init__(self, net, program, fluid, floor=None, free=True, relaxation_time=0.0,
                 method="multipole", options=None, gravity=True, magnetic_reuse=1e-3):
        self.net, self.program, self.fluid, self.floor = net, program, fluid, floor
        self.free = bool(free)
        self.tau = float(relaxation_time)
        if not (np.isfinite(self.tau) and self.tau >= 0):
            fail("relaxation_time", "a time >= 0 (s)", relaxation_time)
        if fluid.model == "stokes" and floor is not None and floor.mu_k < floor.mu_s:
            # without inertia a point leaving stick has only the weak Stokes drag against
            # the friction's fall from mu_s to mu_k: its speed jumps (no smooth solution;
            # Newton fails at the first slip)
            fail("environment.friction_kinetic", f"equal to environment.friction ({floor.mu_s:g}) with "
                 "[fluid] model = 'stokes' (no inertia: static-to-kinetic weakening has no solution "
                 "there; use quasi-steady for it)", floor.mu_k)
        self.nq = net.n
        # the objects move: copies (their centres change), two translation coordinates each
        self.objects = []
        if net.contact is not None and net.contact.objects:
            self.objects = [copy.copy(o) for o in net.contact.objects]
            net.contact.objects = self.objects
        self.o_start = self.nq + (3 if self.free else 0)
        self.n = self.o_start + 2 * len(self.objects)
        self.o_rest = np.array([o.center for o in self.objects]).reshape(-1, 2)
        self.dim = 2
        self._t_field = 0.0
        self.load = MagneticLoad(net.particles, method=method, options=options or {},
                                 field=lambda B: program.at(self._t_field))
        mat = net.mat
        self.rho_m = float(mat.density)
        self.rho_f = float(fluid.density) if fluid.model != "none" else 0.0
        # the arms' nodes: Voronoi lengths, widths, thicknesses
        self._node_slices, ds, w, h, L = [], [], [], [], []
        start = 0
        for a, r in zip(net.arms, net.rods):
            v = np.full(r.ne + 1, r.h)
            v[0] = v[-1] = r.h / 2
            self._node_slices.append(slice(start, start + r.ne + 1))
            start += r.ne + 1
            ds.append(v)
            w.append(np.full(r.ne + 1, a.width))
            h.append(np.full(r.ne + 1, a.thickness))
            L.append(np.full(r.ne + 1, a.length))
        self.n_nodes = start
        self.ds, self.widths, self.thick, self.arm_len = map(np.concatenate, (ds, w, h, L))
        self._arm_drag = fluid.arm_drag(self.ds, self.widths, self.thick, self.arm_len)
        # each node's neighbours along its arm for the tangents (central; one-sided at the ends)
        self._next, self._prev = np.arange(start) + 1, np.arange(start) - 1
        for s in self._node_slices:
            self._prev[s.start], self._next[s.stop - 1] = s.start, s.stop - 1
        self.node_mass = self.rho_m * self.widths * self.thick * self.ds
        self.node_volume = self.widths * self.thick * self.ds
        self._Jn = net.node_jacobians()
        # its non-zeros: (node, column) pairs and the node's 2-vector there
        kk, cc = np.nonzero(np.any(self._Jn != 0, axis=1))
        self._Jn_nz = (kk, cc, self._Jn[kk, :, cc])
        p = net.particles
        V_p = 4.0 / 3.0 * np.pi * p.radii ** 3
        self.particle_mass = np.array([(m.density - self.rho_m) * v for m, v in zip(p.materials, V_p)])
        self.N = len(p)
        # the base: two points at +- its radius of gyration
        if self.free:
            if net.base is None:
                fail("robot.base", "a base for a free-moving robot (the rigid part the arms join)", None)
            t = max(a.thickness for a in net.arms)
            A, Xc, Jp = _polygon_props(net.base)
            self.base_mass = self.rho_m * A * t
            rg = np.sqrt(Jp / A)
            self.Xc = Xc
            self.base_pts = np.array([Xc + [rg, 0.0], Xc - [rg, 0.0]])
            self.base_volume = A * t
        else:
            self.Xc = np.zeros(2)
            self.base_pts = np.zeros((0, 2))
            self.base_mass = self.base_volume = 0.0
        nb, no = len(self.base_pts), len(self.objects)
        self.base_slice = slice(self.n_nodes + self.N, self.n_nodes + self.N + nb)
        self.obj_slice = slice(self.base_slice.stop, self.base_slice.stop + no)
        self.P = self.obj_slice.stop
        self.n_body = self.base_slice.stop          # points of the robot (objects after them)
        self.obj_radius = np.array([o.radius if o.radius is not None else _sphere_radius(o.volume)
                                    for o in self.objects])
        self.masses = np.concatenate([self.node_mass, self.particle_mass, np.full(nb, self.base_mass / 2),
                                      [o.mass for o in self.objects]])
        vol = np.concatenate([self.node_volume, np.zeros(self.N), np.full(nb, self.base_volume / 2),
                              [o.volume for o in self.objects]])
        w = (self.masses - self.rho_f * vol) * (G_EARTH if gravity else 0.0)   # N, submerged
        self.weight = self._embedded_weight(w)
        self._lin = None
        self._lin_key = None
        self._kin_memo = None
        self._slips = []        # (node point, object point, unit tangent) of the last forces()
        self._K_key = None
        self.reuse_tol = float(magnetic_reuse) * float(np.min(net.particles.radii))
        # the elastic tangent is lagged while every rod node is within this of where it
        # was evaluated (see _elastic)
        self.tangent_reuse = TANGENT_LAG * min(float(r.h) for r in net.rods)
        self._K_el = None
        self.stats = {"magnetic_solves": 0, "magnetic_stiffness_solves": 0, "magnetic_reused": 0,
                      "magnetic_time_s": 0.0, "tangents": 0, "tangents_lagged": 0}

    def _embedded_weight(self, w):
        """The floor loads (P,) N: each particle's submerged weight ``w`` moved to its arm's
        centreline, split between the two nodes of the nearest segment by the projection of
        its centre at rest.  An embedded sphere presses on the floor through the matrix under
        it, and its own point (the particle's offset against its arm, the local compliance)
        has no drag: loaded with friction, that coordinate was an algebraic balance
        k u + mu N tanh(u'/v) = F with no solution once |F - k u| > mu N (Stokes flow on the
        floor with the field switched on failed at its first steps; in water the sphere's
        excess mass hid it as a fast local oscillation)."""
        w = np.array(w, float)
        nodes = np.vstack(self.net.arm_nodes(self.net.q0))
        Xp = self.net.particle_positions(self.net.q0)[:, :2]
        for k, ps in enumerate(self.net._p_slices):
            s = self._node_slices[k]
            a, b = nodes[s][:-1], nodes[s][1:]
            d = b - a
            for i in range(ps.start, ps.stop):
                u = np.clip(np.sum((Xp[i] - a) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
                j = int(np.argmin(np.linalg.norm(a + u[:, None] * d - Xp[i], axis=1)))
                p = self.n_nodes + i
                w[s.start + j] += (1.0 - u[j]) * w[p]
                w[s.start + j + 1] += u[j] * w[p]
                w[p] = 0.0
        return w

    def algebraic(self):
        """(n,) bool: the coordinates no point with inertia, drag or floor friction moves and
        no viscoelastic damping acts on (the particles' offsets against their arms in
        ``stokes``): their equations are static balances (an index-1 DAE), which jump with a
        switched field; the integrator leaves them out of its error estimate."""
        _, J = self.kinematics(np.zeros(self.n))
        dyn = np.zeros(self.P, bool)
        if self.fluid.model != "stokes":
            dyn |= self.masses != 0
        if self.fluid.model != "none":
            dyn[:self.n_nodes] = True
            dyn[self.n_body - len(self.base_pts):] = True       # the base and the objects
        if self.floor is not None:
            dyn |= self.weight > 0
        moved = np.any(J[dyn] != 0, axis=(0, 1))
        if self.tau > 0:
            moved[:self.nq] = True
        return ~moved

    # -- kinematics ---------------------------------------------------------------------------
    def split(self, z):
        z = np.asarray(z, float)
        if z.shape != (self.n,):
            fail("z", f"{self.n} coordinates", f"shape {z.shape}")
        return (z[:self.nq], (z[self.nq:self.nq + 2] if self.free else np.zeros(2)),
                (z[self.nq + 2] if self.free else 0.0))

    def objects_world(self, z):
        """The objects' centres (objects, 2) m in the world."""
        return self.o_rest + np.asarray(z[self.o_start:], float).reshape(-1, 2)

    def body_points(self, q):
        """Body-frame points (P_body, 2) and d/dq (P_body, 2, nq)."""
        nodes, Xp, Pj = self.net.body_kinematics(q)
        nn, N = self.n_nodes, self.N
        X = np.empty((self.n_body, 2))
        X[:nn], X[nn:nn + N], X[nn + N:] = nodes, Xp, self.base_pts
        J = np.zeros((self.n_body, 2, self.nq))
        J[:nn], J[nn:nn + N] = self._Jn, Pj
        return X, J

    def kinematics(self, z):
        """(X (P, 2) m, J = dX/dz (P, 2, n)) of the mass points; read-only arrays, the last
        call's kept (one Newton iteration asks for the same z several times)."""
        memo = self._kin_memo
        if memo is not None and np.array_equal(memo[0], z):
            return memo[1], memo[2]
        X, J = self._kinematics(z)
        X.flags.writeable = False
        J.flags.writeable = False
        self._kin_memo = (np.array(z, float), X, J)
        return X, J

    def _kinematics(self, z):
        q, c, th = self.split(z)
        nb, nn, N, nq = self.n_body, self.n_nodes, self.N, self.nq
        if not self.free:
            X = np.zeros((self.P, 2))
            J = np.zeros((self.P, 2, self.n))
            X[:nb], J[:nb, :, :nq] = self.body_points(q)
        else:
            # the body's points turned by the base: X = X_c + c + R (X_b - X_c); the nodes'
            # Jacobian is the constant scatter _Jn turned (only its non-zeros: _Jn_nz)
            nodes, Xp, Pj = self.net.body_kinematics(q)
            Rm, dR = _rot(th), _drot(th)
            X = np.empty((self.P, 2))
            rel = np.empty((nb, 2))
            rel[:nn], rel[nn:nn + N], rel[nn + N:] = nodes, Xp, self.base_pts
            rel -= self.Xc
            X[:nb] = self.Xc + c + rel @ Rm.T
            J = np.zeros((self.P, 2, self.n))
            kk, cc, vals = self._Jn_nz
            J[kk, :, cc] = vals @ Rm.T
            J[nn:nn + N, :, :nq] = np.matmul(Rm, Pj)
            J[:nb, 0, nq] = J[:nb, 1, nq + 1] = 1.0
            J[:nb, :, nq + 2] = rel @ dR.T
        for j in range(len(self.objects)):
            X[nb + j] = self.o_rest[j] + z[self.o_start + 2 * j:self.o_start + 2 * j + 2]
            J[nb + j, :, self.o_start + 2 * j:self.o_start + 2 * j + 2] = np.eye(2)
        return X, J

    def particle_world(self, z):
        """Particle centres (N, 3) in the world, m."""
        X, _ = self.kinematics(z)
        out = np.zeros((self.N, 3))
        out[:, :2] = X[self.n_nodes:self.n_nodes + self.N]
        out[:, 2] = self.net.particles.positions[:, 2]
        return out

    def tangents(self, X):
        """Unit tangents (n_nodes, 2) of the arms' centrelines at their nodes (central
        differences; one-sided at the ends)."""
        t = X[self._next] - X[self._prev]       # (np.gradient's differences, unscaled)
        return t / np.linalg.norm(t, axis=1, keepdims=True)

    def mass_tensors(self, z):
        """(P, 2, 2) kg: the points' masses (and added masses, ``quasi-steady``); zero in
        ``stokes``, which is overdamped (inertia and added mass are dropped: only viscosity
        times rate matters, Re -> 0)."""
        if self.fluid.model == "stokes":
            return np.zeros((self.P, 2, 2))
        X, _ = self.kinematics(z)
        M = self.masses[:, None, None] * np.eye(2)[None]
        if self.fluid.model == "quasi-steady":
            M[:self.n_nodes] += self.fluid.arm_added_mass(self.tangents(X), self.ds, self.widths, self.thick)
            if len(self.base_pts):
                r = _sphere_radius(self.base_volume)
                M[self.base_slice] += 0.5 * self.fluid.sphere_added_mass(np.full(2, r), dim=2)
            if self.objects:
                M[self.obj_slice] += self.fluid.sphere_added_mass(self.obj_radius, dim=2)
        return M

    # -- forces --------------------------------------------------------------------------------
    def point_geometric_stiffness(self, z, G):
        """The integrator's hook: sum_k (dJ_k/dz)^T G_k of the point forces G (P, 2) = M A - f
        for the body's points of a free base (the turn's terms, :meth:`_turn_geometric`;
        the particles' own second derivatives in q are left out: their excess masses and
        drag are small beside the magnetic forces, whose term the rod includes)."""
        if not self.free:
            return np.zeros((self.n, self.n))
        X, J = self.kinematics(z)
        nb = self.n_body
        c = self.split(z)[1]
        return self._turn_geometric(J[:nb], X[:nb] - (self.Xc + c), G[:nb])

    def powers(self, t, z, V, zdot):
        """Power balance terms at an accepted state (W): ``magnetic`` (the field's work rate
        on the body, Q_mag . zdot) and ``dissipated`` (drag, floor and contact friction,
        viscoelasticity: -f . V - Qv . zdot + zdot . C_g zdot, >= 0)."""
        self.begin_step(t, z, stiffness=False)
        Qm, _ = self.magnetic_generalized(z)
        fr = self.forces(t, z, V, zdot)
        diss = -float(np.sum(fr["f"] * V)) - float(fr.get("Qv", np.zeros(self.n)) @ zdot)
        if "Cg" in fr:
            diss += float(zdot @ fr["Cg"] @ zdot)
        return {"magnetic": float(Qm @ zdot), "dissipated": diss}

    def energies(self, z, V):
        """(kinetic J, elastic J): the points' kinetic energy (masses only: no added mass)
        and the arms' strain energy (rods with their local compliance and roots; contact
        energy not included)."""
        q = self.split(z)[0]
        U = sum(float(r.energy(qk)) for r, qk in zip(self.net.rods, self.net.split(q)))
        if self.fluid.model == "stokes":        # overdamped: no inertia (mass_tensors)
            return 0.0, U
        return 0.5 * float(np.sum(self.masses * np.sum(V * V, axis=1))), U

    def _place_objects(self, z):
        """Put the contact model's objects at their body-frame centres (the network's
        contact works in the body frame); returns (R, u = o - X_c - c per object)."""
        q, c, th = self.split(z)
        Rm = _rot(th)
        O = self.objects_world(z)
        u = O - self.Xc - c
        for o, uj in zip(self.objects, u):
            o.center = self.Xc + Rm.T @ uj
        return Rm, u

    partial_jacobian = True     # forces(..., jacobian=False): the integrator reuses its matrix

    def forces(self, t, z, V, zdot, jacobian=True):
        """The integrator's force terms at (t, z, V, zdot): a dict with Q (n,), dQdz (n, n),
        f, dfdV (point forces, their velocity Jacobian), and Qv, dQdzdot (contact friction),
        Cg (viscoelasticity).  ``jacobian=False`` leaves the z-Jacobians of the elastic and
        magnetic terms out (dQdz None, Cg absent): an iteration on a reused Newton matrix
        needs the residual only; ``jacobian=True`` may lag the rods' elastic tangent
        (:meth:`_elastic`), ``jacobian="fresh"`` does not."""
        q, c, th = self.split(z)
        n, nq = self.n, self.nq
        if self.objects:
            Rm_o, u_o = self._place_objects(z)
        f_el, K_el = self._elastic(q, jacobian)
        Q = np.zeros(n)
        dQ = np.zeros((n, n)) if (jacobian or self.objects) else None   # (None: residual only)
        Q[:nq] -= f_el
        if jacobian:
            dQ[:nq, :nq] -= K_el
        extra = self._object_contact(z, Rm_o, u_o, Q, dQ, V) if self.objects else None
        if not jacobian:
            dQ = None
        Qm, dQm = self.magnetic_generalized(z, jacobian=jacobian)
        Q += Qm
        if jacobian:
            dQ += dQm
        # point forces: fluid drag and floor friction
        X, _ = self.kinematics(z)
        f = np.zeros((self.P, 2))
        dfdV = np.zeros((self.P, 2, 2))
        if self.fluid.model != "none":
            fa, da = self._arm_drag(V[:self.n_nodes], self.tangents(X))
            f[:self.n_nodes] += fa
            dfdV[:self.n_nodes] += da
            if len(self.base_pts):
                r = _sphere_radius(self.base_volume)
                fs, dfs = self.fluid.sphere_forces(V[self.base_slice], np.full(2, r))
                f[self.base_slice] += 0.5 * fs
                dfdV[self.base_slice] += 0.5 * dfs
            if self.objects:
                fs, dfs = self.fluid.sphere_forces(V[self.obj_slice], self.obj_radius)
                f[self.obj_slice] += fs
                dfdV[self.obj_slice] += dfs
        if self.floor is not None:
            ff, dff = self.floor.forces(V, self.weight)
            f += ff
            dfdV += dff
        out = {"Q": Q, "dQdz": dQ, "f": f, "dfdV": dfdV}
        if extra is not None:
            out["Qv"], out["dQdzdot"] = extra
        if self.tau > 0:
            if not jacobian:       # the damping force itself: tau K_el zdot
                out["Qv"] = out.get("Qv", 0.0) - np.concatenate([self.tau * (self.net.elastic(q)[1] @ zdot[:nq]),
                                                                 np.zeros(n - nq)])
                return out
            Cg = np.zeros((n, n))
            Cg[:nq, :nq] = self.tau * self.net.elastic(q)[1]
            out["Cg"] = Cg
        return out

    def _elastic(self, q, jacobian):
        """(f_int, K) of the rods and their contacts at q; K None without ``jacobian``.  The
        rods' elastic tangent (a coloured difference of the gradient: ~3x the gradient's
        cost) is that of the last evaluation while every coordinate is within
        ``tangent_reuse`` of it, unless ``jacobian == "fresh"``: it only enters the Newton
        matrix, whose lag slows the contraction a little and changes nothing else (the
        residual is exact; the integrator asks for a fresh matrix when the contraction is
        slow and after a Newton failure, as IDA does).  The contacts' tangent is always
        fresh (it switches on with a contact)."""
        net = self.net
        if not jacobian:
            return net.internal(q, tangent=False)
        if (jacobian != "fresh" and self._K_el is not None
                and float(np.max(np.abs(q - self._K_el[0]))) <= self.tangent_reuse):
            self.stats["tangents_lagged"] += 1
            f, K = net.elastic(q, tangent=False)[0], self._K_el[1]
        else:
            f, K = net.elastic(q, tangent=True)
            self.stats["tangents"] += 1
            self._K_el = (np.array(q, float), K)
        if net.contact is not None:
            fc, Kc = net.contact.forces(q, True)
            f, K = f + fc, K + Kc
        return f, K

    def _object_contact(self, z, Rm, u, Q, dQ, V):
        """The contact's generalized forces on the objects' (and the base's) coordinates, in
        place, and the Coulomb friction at the arm-object contacts: regularised like the
        floor's, on the node's slip along the object's surface, mu (the object's) x the
        normal force.  Returns (Qv (n,), dQv/dzdot (n, n)) of the friction."""
        nq, o0 = self.nq, self.o_start
        q, _, th = self.split(z)
        terms = self.net.contact.object_terms(q)
        _, J = self.kinematics(z)
        Qv = np.zeros(self.n)
        D = np.zeros((self.n, self.n))
        dR = _drot(th)
        self._slips = []
        for j, tj in enumerate(terms):
            so = slice(o0 + 2 * j, o0 + 2 * j + 2)
            g, Hcc, Hqc = tj["g"], tj["Hcc"], tj["Hqc"]
            Hw = Rm @ Hcc @ Rm.T
            Q[so] -= Rm @ g
            dQ[so, so] -= Hw
            dQ[so, :nq] -= Rm @ Hqc.T
            dQ[:nq, so] -= Hqc @ Rm.T
            if self.free:
                sc = slice(nq, nq + 2)
                Q[sc] += Rm @ g
                Q[nq + 2] -= float(g @ (dR.T @ u[j]))
                dQ[so, sc] += Hw
                dQ[sc, so] += Hw
                dQ[sc, sc] -= Hw
                dQ[sc, :nq] += Rm @ Hqc.T
                dQ[:nq, sc] += Hqc @ Rm.T
            mu = self.objects[j].friction
            if mu <= 0:
                continue
            po = self.n_body + j
            for arm, node, N, nrm in tj["contacts"]:
                pn = self._node_slices[arm].start + node
                nw = Rm @ nrm
                tw = np.array([-nw[1], nw[0]])
                slip = float(tw @ (V[pn] - V[po]))
                self._slips.append((pn, po, tw))
                phi, dphi = self.friction_law(slip, N * mu)
                fn = -phi * tw                                  # on the node; -fn on the object
                Jrel = J[pn] - J[po]                            # (2, n)
                Qv += Jrel.T @ fn
                D -= dphi * np.outer(Jrel.T @ tw, tw @ Jrel)
        return Qv, D

    def newton_limit(self, z, V, dV):
        """The integrator's hook: the fraction of a Newton update to take (the floor's
        transition-aware limit, :meth:`FloorFriction.step_limit`)."""
        alpha = 1.0 if self.floor is None else self.floor.step_limit(V, dV, self.weight)
        v = self._v_stick
        for pn, po, tw in self._slips:          # the contacts' slips, alike
            s = float(tw @ (V[pn] - V[po]))
            ds = float(tw @ (dV[pn] - dV[po]))
            if abs(s) > v and s * (s + ds) < 0:
                alpha = min(alpha, -s / ds)
        return alpha

    @property
    def _v_stick(self):
        """The regularisation speed of the contacts' friction: the floor's, else 1 um/s."""
        return self.floor.v_eps if self.floor is not None else 1e-6

    def friction_law(self, slip, cap):
        """(f, df/dslip) of the regularised Coulomb friction at a contact with capacity
        cap = mu N: f = cap tanh(slip / v_stick) (odd in the slip)."""
        v = self._v_stick
        th = np.tanh(slip / v)
        return cap * th, cap * (1.0 - th * th) / v

    def breakpoints(self, t0, t1):
        return self.program.breakpoints(t0, t1)

    def events(self, t, z, V):
        """Contact and floor events of an accepted state (the contacts' own check: the rods'
        stretch checks are not events in time)."""
        q, _, _ = self.split(z)
        ev = [] if self.net.contact is None else list(self.net.contact.check(q))
        if self.floor is not None:
            ev += self.floor.events(V, self.weight)
        return ev

    # -- observables ---------------------------------------------------------------------------
    def centroid(self, z):
        """Mass centroid of the body (2,) m in the world."""
        X, _ = self.kinematics(z)
        m = self.masses[:self.n_body]
        return (m[:, None] * X[:self.n_body]).sum(axis=0) / m.sum()

    def tips(self, z):
        X, _ = self.kinematics(z)
        return np.array([X[s][-1] for s in self._node_slices])

    def opening(self, z):
        tips = self.tips(z)
        return float(np.linalg.norm(tips[1] - tips[0])) if len(tips) >= 2 else float("nan")



def _sphere_radius(volume):
    return (3.0 * volume / (4.0 * np.pi)) ** (1.0 / 3.0)


def _polygon_props(P):
    """(area, centroid (2,), polar second moment about the centroid per unit density and
    thickness, m^4) of a simple polygon (M, 2)."""
    P = np.asarray(P, float)
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    A = 0.5 * cr.sum()
    cx = ((x + xn) * cr).sum() / (6 * A)
    cy = ((y + yn) * cr).sum() / (6 * A)
    Ixx = ((y * y + y * yn + yn * yn) * cr).sum() / 12
    Iyy = ((x * x + x * xn + xn * xn) * cr).sum() / 12
    Jp = Ixx + Iyy - A * (cx * cx + cy * cy)
    s = np.sign(A)
    return abs(A), np.array([cx, cy]), s * Jp
