"""Matrix equilibrium of the FEM model at prescribed particle motions (mixed into
:class:`~magflex.mechanics.fem.model.FEMMechanics`).

For given generalized coordinates q: Dirichlet data of the rigid particle motions, Newton
on the free dofs (chord steps with the last factorised tangent, fresh tangents with
backtracking, substeps and restarts from the nearest solved state on failure), the
condensed force and stiffness on q by virtual work and the Schur complement, and a cache
of solved states whose extension fields give the predictor of the next solve.  Failures
raise :class:`~magflex.errors.MechanicsConvergenceError`.
"""
from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from ...errors import MechanicsConvergenceError
from ...validate import fail
from .common import MIN_SUBSTEP, THREAD_MIN_DOFS
from .rigid import rot2, rotation_derivatives


class SolverMixin:
    """Newton solves, condensation and the solved-state cache; see the module docstring."""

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
                Q = rot2(rot)
                S = np.array([[0.0, -1.0], [1.0, 0.0]])
                dQ = np.array([Q @ S])
                d2Q = np.array([[-Q]])
            else:
                Q, dQ, d2Q = rotation_derivatives(np.asarray(rot, float))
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
        backtracking).  Converged when the max-norm of the step is < newton_rtol, or when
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
                if np.isfinite(rn_new) and (rn_new < rn or step * alpha < 10 * self.newton_rtol):
                    break
                if not fresh:
                    break
                alpha *= 0.5
                if alpha < 1.0 / 256:
                    raise MechanicsConvergenceError(
                        f"Newton step {it}: no decrease of the residual along the step "
                        f"(|du| = {step:.3g} R, residual {rn:.3g})")
            if not fresh and not (np.isfinite(rn_new) and
                                  (rn_new < rn or step < 10 * self.newton_rtol)):
                need, prev = True, None   # stale tangent: refresh it here and redo the step
                continue
            u[:] = trial
            if not fresh:
                self.stats["chord_steps"] += 1
            if alpha == 1.0 and step < self.newton_rtol:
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
            if alpha == 1.0 and prev is not None and rho < 0.1 and rho * step < self.newton_rtol:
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
