"""The magnetic forces of a robot's time step (mixed into
:class:`~magflex.robots.dynamics.RobotDynamics`): one magnetic solve per step at the
predicted state, linearised about it with the exact magnetic stiffness, reused while the
particles and the body-frame field stay where they were solved, and mapped to the
generalized coordinates (the rods' and the free base's) with the Newton matrix's
geometric terms.  The mixin reads the host's ``load`` (a MagneticLoad), ``program``,
``net``, ``N``, ``n``, ``nq``, ``n_nodes``, ``free``, ``Xc``, ``reuse_tol``, ``stats``, the caches
``_lin``, ``_lin_key``, ``_K_key`` it initialises, and its kinematics (``split``,
``kinematics``, ``particle_world``)."""
from __future__ import annotations

import time

import numpy as np

# x the reuse tolerance: how far the particles may move before a fresh stiffness (tried 100: 2
# swimmer cycles took 9 stiffness solves instead of 50 and 10% less magnetic time, but ten cycles
# took more rejected steps and Newton iterations, 50.4 s against 45.9 s; 1000: Newton failures)
STALE_STIFFNESS = 20.0


def _rot(th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s], [s, c]])


def _drot(th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[-s, -c], [c, -s]])


class MagneticStep:
    """The step's magnetic linearisation; see the module docstring."""

    def field_at(self, t):
        return self.program.at(t)

    def begin_step(self, t, z_pred, stiffness=True):
        """The magnetic linearisation of the step: one solve at the predicted state, or the
        last solve's when it still holds (see ``magnetic_reuse``).  ``stiffness=False``:
        forces only, the reuse caches untouched (diagnostics at accepted states)."""
        self._t_field = float(t)
        Xw = self.particle_world(z_pred)
        fld = self.program.at(t)
        N3 = 3 * self.N
        if not np.any(fld.B0) and not np.any(fld.G) and not fld.sources:
            self._lin = (Xw, np.zeros((self.N, 3)), np.zeros((self.N, 3)), np.zeros((N3, N3)))
            return
        if not stiffness:
            F, T, _ = self.load(Xw, 1.0, need_stiffness=False)
            self._lin = (Xw, np.asarray(F, float), np.asarray(T, float), np.zeros((N3, N3)))
            return
        key = self._reuse_key(z_pred, fld)
        if key is not None and self._lin_key is not None and self._reusable(key):
            Xb0, Bb0, Fb, Tb, Kb = self._lin_key[1:]
            R3 = self._R3(z_pred)
            # the body-frame solve carried to the predicted state (positions and field
            # unchanged in the body frame up to the reuse tolerance)
            Xw0 = self._to_world(z_pred, Xb0)
            Kw = np.kron(np.eye(self.N), R3) @ Kb @ np.kron(np.eye(self.N), R3.T)
            self._lin = (Xw0, Fb @ R3.T, Tb @ R3.T, Kw)
            self.stats["magnetic_reused"] += 1
            return
        tic = time.perf_counter()
        self._solve_at(z_pred, Xw, key)
        self.stats["magnetic_time_s"] += time.perf_counter() - tic

    def _solve_at(self, z_pred, Xw, key):
        """A fresh magnetic solve at the predicted state (forces; the stiffness too unless a
        nearby one serves, see :meth:`_stale_stiffness`)."""
        R3 = self._R3(z_pred)
        big = np.kron(np.eye(self.N), R3)
        Kb = self._stale_stiffness(key)
        if Kb is not None:       # fresh forces, the stiffness of a nearby state
            F, T, _ = self.load(Xw, 1.0, need_stiffness=False)
            K = big @ Kb @ big.T
        else:
            # the in-plane columns only: the body moves in its plane (the particles' heights
            # are fixed), so the out-of-plane columns never act (and in-plane moves of
            # coplanar spheres leave the odd parity block unsolved)
            F, T, K = self.load(Xw, 1.0, columns=self._in_plane)
            self.stats["magnetic_stiffness_solves"] += 1
            if key is not None:
                self._K_key = (key[0], key[1], big.T @ np.asarray(K, float) @ big)
        self.stats["magnetic_solves"] += 1
        F, T, K = np.asarray(F, float), np.asarray(T, float), np.asarray(K, float)
        self._lin = (Xw, F, T, K)
        if key is not None:
            self._lin_key = (key, key[0], key[1], F @ R3, T @ R3, big.T @ K @ big)

    @property
    def _in_plane(self):
        """The flat indices 3k, 3k + 1 of the particles' in-plane coordinates."""
        return np.stack([3 * np.arange(self.N), 3 * np.arange(self.N) + 1], axis=1).ravel()

    def _stale_stiffness(self, key):
        """The body-frame stiffness of the last stiffness solve, scaled by (B / B_then)^2,
        while the particles are within ``STALE_STIFFNESS`` x the reuse tolerance of it and
        the body-frame field turned by less than 1e-3 rad.  The stiffness only enters the
        Newton matrix and the linearisation about the predicted state, whose correction is
        O(h^3): a stiffness a few per cent off changes the step by that much of O(h^3)."""
        if key is None or self._K_key is None:
            return None
        Xb, Bb = key
        X0, B0, K0 = self._K_key
        b, b0 = np.linalg.norm(Bb), np.linalg.norm(B0)
        if b0 == 0 or b == 0:
            return None
        turn = np.linalg.norm(Bb / b - B0 / b0)
        if turn > 1e-3 or float(np.max(np.abs(Xb - X0))) > STALE_STIFFNESS * self.reuse_tol:
            return None
        return K0 * (b / b0) ** 2

    def reuse_state(self):
        """The reused magnetic solve and stiffness and the lagged elastic tangent as arrays
        (a checkpoint: a resumed run reuses alike)."""
        out = {}
        if self._K_el is not None:
            out.update({"Kel_q": self._K_el[0], "Kel": self._K_el[1]})
        if self._lin_key is not None:
            _, Xb0, Bb0, Fb, Tb, Kb = self._lin_key
            out.update({"X": Xb0, "B": Bb0, "F": Fb, "T": Tb, "K": Kb})
        if self._K_key is not None:
            out.update({"KX": self._K_key[0], "KB": self._K_key[1], "KK": self._K_key[2]})
        return out

    def set_reuse_state(self, d):
        self._lin_key = (None, d["X"], d["B"], d["F"], d["T"], d["K"]) if "X" in d else None
        self._K_key = (d["KX"], d["KB"], d["KK"]) if "KX" in d else None
        self._K_el = (d["Kel_q"], d["Kel"]) if "Kel_q" in d else None

    def _R3(self, z):
        th = self.split(z)[2]
        R3 = np.eye(3)
        R3[:2, :2] = _rot(th)
        return R3

    def _to_world(self, z, Xb):
        q, c, th = self.split(z)
        out = np.array(Xb, float)
        if self.free:
            out[:, :2] = self.Xc + c + (Xb[:, :2] - self.Xc) @ _rot(th).T
        return out

    def _reuse_key(self, z, fld):
        """(body-frame particle centres, body-frame uniform field) when a solve may be
        reused (a uniform field: no gradient, no magnets), else None."""
        if self.reuse_tol <= 0 or not fld.uniform:
            return None
        # the body frame's centres from the points' world positions (the kinematics' memo)
        _, c, th = self.split(z)
        Xb = np.array(self.net.particles.positions, float)
        X, _ = self.kinematics(z)
        Xb[:, :2] = self.Xc + (X[self.n_nodes:self.n_nodes + self.N] - self.Xc - c) @ _rot(th)
        return Xb, self._R3(z).T @ (fld.B0 * fld.scale)

    def _reusable(self, key):
        Xb, Bb = key
        Xb0, Bb0 = self._lin_key[1], self._lin_key[2]
        dB = np.linalg.norm(Bb - Bb0) / max(np.linalg.norm(Bb0), 1e-300)
        return dB <= 1e-6 and float(np.max(np.abs(Xb - Xb0))) <= self.reuse_tol

    def magnetic(self, z):
        """Linearised magnetic (F (N, 3), T (N, 3), K (3N, 3N)) at the particles of z."""
        X0, F0, T0, K0 = self._lin
        dX = (self.particle_world(z) - X0).ravel()
        return (F0.ravel() + K0 @ dX).reshape(self.N, 3), T0, K0

    def magnetic_generalized(self, z, jacobian=True):
        """(Q (n,), dQ/dz (n, n) or None without ``jacobian``): the generalized magnetic
        force of the step's linearised magnetics (:meth:`begin_step`) at z, and its Newton matrix (exact stiffness mapped by
        the Jacobian, the geometric terms of the rod and of the base's turn)."""
        q, c, th = self.split(z)
        n, nq = self.n, self.nq
        Q = np.zeros(n)
        dQ = np.zeros((n, n)) if jacobian else None
        F, T, Km = self.magnetic(z)
        R3 = np.eye(3)
        R3[:2, :2] = _rot(th)
        Fb = F @ R3                                     # body-frame forces
        # the forces' share by the points' world Jacobian (the rods' coordinates and the
        # base's: its translation takes their sum, its turn their moment), the torques' apart
        _, J = self.kinematics(z)
        Jp = J[self.n_nodes:self.n_nodes + self.N]          # (N, 2, n)
        Jpf = Jp.reshape(2 * self.N, n)
        Q += Jpf.T @ F[:, :2].ravel()
        # the torques' load and the rods' geometric terms, every arm in one pass
        Qt, Kg = self.net.stacked.load_terms(q, Fb, T[:, 2], jacobian)
        Q[:nq] += Qt
        if jacobian:
            K2 = Km.reshape(self.N, 3, self.N, 3)[:, :2, :, :2]
            dQ += Jpf.T @ (K2.reshape(2 * self.N, 2 * self.N) @ Jpf)
            dQ[:nq, :nq] += Kg
        if self.free:
            Q[nq + 2] += float(T[:, 2].sum())
            if jacobian:
                rel = self.particle_world(z)[:, :2] - (self.Xc + c)
                # the base turn's geometric terms (the forces held, the map turning): without
                # them the rigid turn carries a spurious stiffness of the internal forces'
                # virial, which no inertia hides in Stokes flow (Newton diverged in the turn)
                dQ += self._turn_geometric(Jp, rel, F[:, :2])
        return Q, dQ

    def _turn_geometric(self, Jw, rel, F):
        """sum_k (dJ_k/dz)^T F_k over points whose world position is X = X_c + c +
        R(th)(X_b(q) - X_c) (Jw their world Jacobians (K, 2, n), rel = X - X_c - c, F (K, 2)
        world forces held fixed): d(R^T F)/dth maps by the world Jacobian as the force turned
        by -90 deg (the q-th and th-q terms), and d(rel x F)/dth = -rel . F."""
        nq = self.nq
        out = np.zeros((self.n, self.n))
        v = np.einsum("pdn,pd->n", Jw[:, :, :nq], np.stack([F[:, 1], -F[:, 0]], axis=1))
        out[:nq, nq + 2] = v
        out[nq + 2, :nq] = v
        out[nq + 2, nq + 2] = -float(np.sum(rel * F))
        return out
