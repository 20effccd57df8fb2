"""Quasi-static equilibrium of a mechanics model under magnetic forces, traced in the
applied field B with pseudo-arclength continuation.

Equations.  G(q, B) = f_int(q) + f_contact(q) - P^T F(X(q), B) = 0, with tangent
G_q = K_int + K_contact - P^T (dF/dX) P - (geometric term), where dF/dX is the
*magnetic stiffness* (exact for the multipole solver, finite differences otherwise),
and G_B = -P^T dF/dB (= -2 P^T F / B for linear materials, where F ~ B^2).

Continuation.  Unknowns y = (q / l, B / Bs) (l: particle radius, Bs: largest field).
Each step predicts along the unit tangent t (G_q t_q l + G_B t_B Bs = 0) and corrects
with Newton on G = 0 plus t . (y - y_pred) = 0, so the path is followed through limit
points (pull-in / snap-through), where B turns back.  Steps adapt to the Newton count.

Events.  ``limit_point`` where t_B changes sign (B located by quadratic interpolation),
``stability_change`` where the number of negative eigenvalues of G_q changes without a
fold (bifurcation), ``contact`` when a surface gap reaches ``gap_floor`` (a smooth log
barrier then keeps the particles apart: it stands for the matrix layer that cannot be
squeezed out, and it cannot be pushed through; in contact the gap settles somewhat
below the floor, near 0.8 of it), model events (e.g. the matrix leaving its stable stretch range) and
``no_convergence`` (the last good state is kept).

Loading and unloading.  Under load control the system follows stable states: the
loading path takes the traced stable points in order while B keeps increasing and jumps
(snaps) at a fold to the next stable branch; the unloading path does the same from the
end backwards.  Where they differ the response is hysteretic.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import MagflexInputError, OverlapError
from ..fields import UniformField
from ..validate import unit_vector


class MagneticLoad:
    """Magnetic forces (and stiffness) on the particles at centres X in a uniform field
    B * direction.  ``method`` / ``options`` go to :func:`magflex.magnetics.solve`.

    ``force_law`` replaces the solver by a callable ``(X, B) -> (F, T, K)`` (for model
    problems and tests).
    """

    def __init__(self, particles, direction=(1.0, 0.0, 0.0), method="multipole",
                 options=None, force_law=None, fd_step=1e-5):
        self.particles = particles
        self.direction = unit_vector(direction, "direction")
        self.method = method
        self.options = dict(options or {})
        self.force_law = force_law
        self.linear = all(m.linear for m in particles.materials)
        self.fd_step = fd_step * float(np.min(particles.radii))
        self.evaluations = 0
        self._frozen = None     # (degree, smallest gap at which it was chosen)
        self._mu = None         # effective permeabilities of the last solve (warm start)

    def _multipole_options(self, X):
        """Degree and saturation warm start for the next multipole solve.

        Along a path the states change little from one call to the next, so the degree
        the adaptive solver chose (forces changed by < rtol from the previous degree) is
        kept while the smallest surface gap stays within [0.9, 1.5] x the gap it was chosen
        at (the degree needed grows as the gap closes), and re-chosen adaptively otherwise:
        a degree chosen at a Newton iterate that overshot towards contact would otherwise
        be kept at every larger gap (measured: degree 111 chosen at a gap of 0.008 R, kept
        along a contact branch at 0.05 R, which needs ~50: ~10x the cost per solve).
        The saturation fixed point starts from the last effective permeabilities.  Both
        change the work, not the answer (to the solver's rtol).
        """
        opts = dict(self.options)
        if "degree" not in opts and self._frozen is not None and X.shape[0] > 1:
            g = float(np.min(_min_gap_pairs(X, self.particles.radii)[2]))
            if 0.9 * self._frozen[1] <= g <= 1.5 * self._frozen[1]:
                opts["degree"] = self._frozen[0]
        if self._mu is not None and not self.linear:
            opts["mu_guess"] = self._mu
        return opts

    def _remember(self, X, r, opts):
        if not self.linear:
            self._mu = np.asarray(r.info["mu_effective"], float)
        if "degree" not in opts and X.shape[0] > 1 and r.converged:
            self._frozen = (int(r.degree), float(np.min(_min_gap_pairs(X, self.particles.radii)[2])))

    def __call__(self, X, B, need_stiffness=True, columns=None):
        """(F, T, K): forces, sphere torques, stiffness dF/dX (columns ``columns`` of the
        flat 3N vector, or all)."""
        self.evaluations += 1
        if self.force_law is not None:
            return self.force_law(X, B)
        from ..magnetics import solve

        N = X.shape[0]
        if B == 0.0:
            z = np.zeros((N, 3))
            return z, z.copy(), np.zeros((3 * N, 3 * N))
        p = self.particles.moved(X)
        f = UniformField(B=B, direction=self.direction)
        if self.method == "multipole":
            stiff = (True if columns is None else list(columns)) if need_stiffness else False
            opts = self._multipole_options(X)
            r = solve(p, f, method="multipole", stiffness=stiff, **opts)
            self._remember(X, r, opts)
            return r.forces, r.sphere_torques, r.stiffness
        r = solve(p, f, method=self.method, **self.options)
        K = None
        if need_stiffness:
            K = np.zeros((3 * N, 3 * N))
            h = self.fd_step
            for col in (range(3 * N) if columns is None else columns):
                k, c = divmod(int(col), 3)
                e = np.zeros_like(X)
                e[k, c] = h
                Fp = solve(self.particles.moved(X + e), f, method=self.method, **self.options).forces
                Fm = solve(self.particles.moved(X - e), f, method=self.method, **self.options).forces
                K[:, 3 * k + c] = ((Fp - Fm) / (2 * h)).ravel()
        return r.forces, r.sphere_torques, K

    def dF_dB(self, X, B, F):
        if self.linear or self.force_law is not None:
            return 2.0 * F / B if B != 0 else np.zeros_like(F)
        # one-sided difference with the F already computed at B: O(dB) = 1e-4 relative error
        # in a Jacobian column (Newton and the tangent need no more), one solve instead of two
        dB = 1e-4 * max(B, 1e-3)
        Fp = self(X, B + dB, need_stiffness=False)[0]
        return (Fp - F) / dB


@dataclass
class PathPoint:
    """One equilibrium state on the traced path."""

    B: float                 # T
    q: np.ndarray            # model DOFs (SI)
    positions: np.ndarray    # (N, 3) m
    forces: np.ndarray       # (N, 3) magnetic forces, N
    stable: bool
    min_gap: float           # m
    s: float = 0.0           # arclength (scaled)
    tB: float = 0.0          # B component of the unit tangent
    iterations: int = 0
    residual: float = 0.0
    converged: bool = True
    events: list = field(default_factory=list)
    observables: dict = field(default_factory=dict)


@dataclass
class EquilibriumPath:
    """All traced states plus the load-controlled loading and unloading paths."""

    points: list
    loading: list
    unloading: list
    events: list
    converged: bool
    message: str
    hysteresis: tuple | None = None   # (B_low, B_high) in T where loading != unloading
    info: dict = field(default_factory=dict)

    def table(self, which="loading"):
        rows = []
        for p in getattr(self, which):
            row = {"B_T": p.B, "converged": p.converged, "stable": p.stable,
                   "min_gap_m": p.min_gap, "events": [e["kind"] for e in p.events]}
            row.update(p.observables)
            rows.append(row)
        return rows


def _min_gap_pairs(X, R):
    i, j = np.triu_indices(X.shape[0], 1)
    d = np.linalg.norm(X[i] - X[j], axis=1)
    return i, j, d - R[i] - R[j], d


class _System:
    """G(q, B) and its derivatives for a model + magnetic load (+ contact penalty)."""

    def __init__(self, model, load, gap_floor, contact_stiffness):
        self.model, self.load = model, load
        import inspect
        # models whose internal() can skip the tangent (the chord iterations don't need it)
        self._lazy = "tangent" in inspect.signature(model.internal).parameters
        self.R = model.particles.radii
        self.gap_floor = gap_floor
        f0, K0 = model.internal(model.q0)
        kscale = float(np.max(np.abs(np.diag(K0)))) if K0.size else 1.0
        self.kc = contact_stiffness if contact_stiffness is not None else 100.0 * kscale
        self.fscale = kscale * float(np.min(self.R))
        # round-off floor of |G|: positions carry eps * extent, amplified by the stiffest DOF
        extent = float(np.max(np.abs(model.particle_positions(model.q0)))) + float(np.max(self.R))
        self.noise = 100.0 * np.finfo(float).eps * kscale * extent

    def contact(self, X):
        """Contact barrier force dPi_c/dX (3N,) and stiffness (3N, 3N) for gaps below the
        floor: it cannot be pushed through, whatever the magnetic force."""
        N = X.shape[0]
        f = np.zeros(3 * N)
        K = np.zeros((3 * N, 3 * N))
        if N < 2:
            return f, K, False
        i, j, g, d = _min_gap_pairs(X, self.R)
        active = False
        gh = self.gap_floor
        for a, b, gg, dd in zip(i, j, g, d):
            if gg >= gh:
                continue
            active = True
            gg = max(gg, 1e-6 * gh)
            # smooth barrier E = -kc (g - gh)^2 ln(g / gh): C2 at g = gh, infinite at g = 0
            lg = np.log(gg / gh)
            E1 = -self.kc * (2 * (gg - gh) * lg + (gg - gh) ** 2 / gg)
            E2 = -self.kc * (2 * lg + 4 * (gg - gh) / gg - (gg - gh) ** 2 / gg ** 2)
            e = (X[a] - X[b]) / dd
            fa = E1 * e                                     # dPi/dX_a (dg/dX_a = e)
            Kb = E2 * np.outer(e, e) + E1 / dd * (np.eye(3) - np.outer(e, e))
            f[3 * a:3 * a + 3] += fa
            f[3 * b:3 * b + 3] -= fa
            for u, v, sg in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
                K[3 * u:3 * u + 3, 3 * v:3 * v + 3] += sg * Kb
        return f, K, active

    def evaluate(self, q, B, jac=True, frozen=None):
        """Residual G at (q, B) and, with ``jac``, its Jacobian (Gq, GB).

        ``frozen``: an earlier full evaluation whose magnetic stiffness dF/dX (and dF/dB
        for saturating materials) is reused; the mechanical tangent, the contact terms and
        the load geometry are always those at q.  This *modified Newton* keeps the
        quadratic convergence of the (strongly geometrically nonlinear) elastic part and
        spends the expensive magnetic stiffness only where the iteration slows down.
        """
        m = self.model
        X = m.particle_positions(q)
        P = m.particle_jacobian(q)
        cols = np.nonzero(np.any(P != 0, axis=1))[0]
        F, T, KF = self.load(X, B, need_stiffness=jac and frozen is None, columns=cols)
        fi, Ki = m.internal(q, tangent=False) if (self._lazy and not jac) else m.internal(q)
        fc, Kc, active = self.contact(X)
        fm = m.generalized_load(q, F, T)
        G = fi + P.T @ fc - fm
        out = {"G": G, "X": X, "F": F, "contact": active,
               "scale": max(float(np.linalg.norm(fi)), float(np.linalg.norm(fm)))}
        if jac:
            if frozen is not None:
                KF = frozen["KF"]
                dFdB = (self.load.dF_dB(X, B, F) if (self.load.linear or self.load.force_law is not None)
                        else frozen["dFdB"])
            else:
                dFdB = self.load.dF_dB(X, B, F)
            Gq = Ki + P.T @ Kc @ P - P.T @ KF @ P - m.load_geometric_stiffness(q, F)
            GB = -P.T @ dFdB.ravel()
            out.update(Gq=Gq, GB=GB, KF=KF, dFdB=dFdB)
        return out


def trace(model, load: MagneticLoad, B_max, B_targets=None, gap_floor="0.02 R",
          contact_stiffness=None, ds0=None, ds_max=0.2, ds_min=1e-7, max_points=2000,
          newton_rtol=1e-5, max_newton=12, progress=None, callback=None,
          resume=None, max_unstable=None):
    """Trace the equilibrium path from B = 0 to beyond ``B_max`` (T); the unloading path
    is extracted from the same trace back to B = 0.  Returns :class:`EquilibriumPath`.

    ``B_targets``: fields (T) where loading and unloading states are reported (default
    26 points 0..B_max).  ``gap_floor``: contact distance, a length or ``"x R"``.
    ``callback(point, tangent)`` is called for every traced point (incremental output);
    ``resume``: a list of (PathPoint, tangent) already traced (from that output): the
    trace continues from the last one.
    ``newton_rtol``: a state is converged when |G| <= newton_rtol * max(|f_int|, |f_mag|)
    (plus 1e-12 of the elastic force scale); keep it above the magnetic solver's rtol,
    whose force error sets the floor of the residual.
    ``max_unstable``: stop tracing after this many consecutive unstable states (default:
    no limit).  The load-controlled paths do not need the unstable branches (a snap is
    settled into its stable state); tracing them into contact can cost minutes, but gives
    the exact release fold.  Independently, the trace ends after BEYOND_LAW_STATES (3)
    consecutive unstable states whose matrix is outside its law's stable stretch range
    (``stretch_instability``): the fitted law, not the material, collapses there.
    """
    from threadpoolctl import threadpool_limits

    # the dense algebra here is small (n ~ 10..300): BLAS threads only add overhead
    # (measured 2.5x slower with 2 threads on the rod sweeps)
    with threadpool_limits(1, user_api="blas"):
        return _trace(model, load, B_max, B_targets, gap_floor, contact_stiffness, ds0, ds_max,
                      ds_min, max_points, newton_rtol, max_newton, progress, callback, resume,
                      max_unstable)


def _trace(model, load, B_max, B_targets, gap_floor, contact_stiffness, ds0, ds_max, ds_min,
           max_points, newton_rtol, max_newton, progress, callback, resume, max_unstable=None):
    from ..design.particles import parse_gap
    from ..figures.common import progress as _progress

    t_start = time.perf_counter()
    B_max = float(B_max)
    if not B_max > 0:
        raise MagflexInputError(f"Input B_max must be a positive field in T; instead received {B_max!r}")
    Rmin = float(np.min(model.particles.radii))
    floor = parse_gap(gap_floor, Rmin) if isinstance(gap_floor, str) else float(gap_floor)
    sysm = _System(model, load, floor, contact_stiffness)
    if contact_stiffness is None and model.particles.radii.size > 1:
        # barrier strength from the physics, not from the (possibly very stiff) elastic
        # DOFs: kc = 100 F0 / floor with F0 the largest magnetic force at B_max in the
        # reference state.  A contact force 10 F0 then settles the gap near 0.8 floor:
        # deep enough that the barrier force is not in its (floor - g)^2 regime, where
        # Newton converges only linearly (a far stiffer barrier leaves the gap a hair
        # below the floor, right there), and shallow enough that the multipole degree
        # needed stays that of the floor.
        X0 = model.particle_positions(model.q0)
        F0 = float(np.max(np.linalg.norm(load(X0, B_max, need_stiffness=False)[0], axis=1)))
        if F0 > 0:
            sysm.kc = 100.0 * F0 / floor
    # arclength scale of q: RMS displacement in particle radii (so long rods take few steps)
    ell, Bs = Rmin * np.sqrt(max(model.n, 1)), B_max
    if getattr(model, "_scale", None) is not None:
        # models with rotation DOFs (rad) next to displacements (m) give their natural
        # scale per DOF (FEM: R for a displacement, 1 rad for a rotation, which moves the
        # sphere's surface by R): a rotation of 0.1 rad must not count as 0.1 m / R of
        # arclength (measured: the 2D FEM bending sweep crawled at 0.01 mT per step)
        rot = np.asarray(model._scale, float) == 1.0      # FEM: ell for displacements, 1 for rotations
        ell = np.sqrt(max(model.n, 1)) * np.where(rot, 1.0, Rmin)
    targets = np.linspace(0.0, B_max, 26) if B_targets is None else np.asarray(B_targets, float)
    ds0 = ds0 if ds0 is not None else min(ds_max, 1.0 / 25)
    Fs = sysm.fscale

    def scaled_jac(ev, t):
        n = model.n
        J = np.zeros((n + 1, n + 1))
        J[:n, :n] = ev["Gq"] * ell
        J[:n, n] = ev["GB"] * Bs
        J[n, :] = t
        return J

    def tangent(ev, t_prev):
        n = model.n
        J = scaled_jac(ev, t_prev)
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        t = np.linalg.solve(J, rhs)
        t /= np.linalg.norm(t)
        return t if t @ t_prev >= 0 else -t

    def make_point(q, B, ev, s, tB, its, res, conv=True):
        X = ev["X"]
        _, _, g, _ = _min_gap_pairs(X, model.particles.radii) if X.shape[0] > 1 else (0, 0, np.array([np.inf]), 0)
        nneg = _n_negative(ev["Gq"])
        obs = dict(model.observables(q))
        pt = PathPoint(B=B, q=q.copy(), positions=X.copy(), forces=ev["F"].copy(), stable=nneg == 0,
                       min_gap=float(np.min(g)), s=s, tB=tB, iterations=its, residual=res,
                       converged=conv, observables=obs)
        pt._ev = ev
        return pt, nneg

    def correct(y, t, ev0, ds):
        """Predict ds along t from y, correct by modified Newton on G = 0, t.(z - yp) = 0:
        the mechanical tangent at every iterate, the magnetic stiffness of the last full
        evaluation (refreshed at the current iterate when the residual stops falling fast)."""
        n = model.n
        yp = y + ds * t
        z = yp.copy()
        frozen = ev0
        refreshed, prev_res, res = 0, np.inf, np.inf
        for its in range(1, max_newton + 1):
            qz, Bz = z[:n] * ell, z[n] * Bs
            evz = sysm.evaluate(qz, Bz, frozen=frozen)
            r = np.concatenate([evz["G"] / Fs, [t @ (z - yp)]])
            res = float(np.linalg.norm(r))
            if its == 1:
                res_first = res
            elif its >= 4 and res > 0.5 * res_first:
                # no progress in 3 steps (one of them with a fresh magnetic stiffness): the
                # predictor is outside Newton's basin; a shorter step is cheaper than
                # iterating on (measured near the compression fold: each failure took all
                # max_newton iterations, ~20 magnetic solves)
                raise RuntimeError("corrector is not converging")
            if res > 0.25 * prev_res and refreshed < 3 and its > 1:
                evz = sysm.evaluate(qz, Bz)
                frozen = evz
                refreshed += 1
            prev_res = res
            Jc = scaled_jac(evz, t)
            Jc[:n] /= Fs
            dz = np.linalg.solve(Jc, -r)
            # converged: small residual and (as a residual alone can hide an error in the
            # soft modes of a stiff structure) a small next Newton step
            if (_converged(evz, newton_rtol, sysm.noise) and abs(r[-1]) < 1e-9
                    and _small_step(dz, z, newton_rtol)):
                break
            z = z + _limit(model, qz, dz, ell, sysm.R)
        else:
            raise RuntimeError("corrector did not converge")
        if Bz < -1e-12:
            raise RuntimeError("corrector left the physical range B >= 0")
        return qz, Bz, sysm.evaluate(qz, Bz), its, res   # Jacobian there: tangent, stability

    def locate_fold(y0, t0, ev0, ds1, tB1):
        """Secant search in the step length for t_B = 0 between the last two states."""
        a, fa, b, fb = 0.0, t0[model.n], ds1, tB1
        Bf = None
        for _ in range(8):
            if fb == fa:
                break
            c = b - fb * (b - a) / (fb - fa)
            if not (0.0 < c < ds1):
                c = 0.5 * (a + b)
            try:
                qc, Bc, evc, _, _ = correct(y0, t0, ev0, c)
            except (RuntimeError, OverlapError, np.linalg.LinAlgError, ValueError):
                break
            fc = tangent(evc, t0)[model.n]
            # converged when t_B vanishes or B moved by < 1e-5 B_max (2.5 uT at 250 mT:
            # each pass is a full corrector, ~10 magnetic solves near a fold)
            done = abs(fc) < 1e-8 or (Bf is not None and abs(Bc - Bf) < 1e-5 * Bs)
            Bf = Bc
            if done:
                break
            a, fa, b, fb = b, fb, c, fc
        return Bf

    n = model.n
    events = []
    if resume:
        points = [p for p, _ in resume]
        for p, tp in resume:
            p._t = np.asarray(tp, float)
        for p in points:
            events.extend(e for e in p.events if e not in events)
        last, t = resume[-1][0], np.asarray(resume[-1][1], float)
        q, B = last.q.copy(), last.B
        ev = sysm.evaluate(q, B)
        t = tangent(ev, t)
        nneg = _n_negative(ev["Gq"])
        s, ds = last.s, ds0
    else:
        # start: zero field, reference state, tangent straight up in B
        q = model.q0.copy()
        B = 0.0
        ev = sysm.evaluate(q, B)
        t = np.zeros(n + 1)
        t[n] = 1.0
        t = tangent(ev, t)
        pt, nneg = make_point(q, B, ev, 0.0, t[n], 0, 0.0)
        pt._t = t
        points = [pt]
        if callback:
            callback(pt, t)
        s, ds = 0.0, ds0
    message, ok = "", True
    contact_prev = False
    beyond = 0
    bar = _progress(range(max_points), "continuation", enable=progress)
    done_after_stable = False
    for _ in bar:
        y = np.concatenate([q / ell, [B / Bs]])
        success = False
        while ds >= ds_min:
            try:
                qz, Bz, evz, its, res = correct(y, t, ev, ds)
                t_new = tangent(evz, t)
            except (RuntimeError, OverlapError, np.linalg.LinAlgError, ValueError):
                ds *= 0.5
                continue
            # a step may only be taken where the path is resolved: the tangent turns by
            # less than ~25 deg and the chord follows it (else the corrector may have
            # jumped over a fold onto another branch)
            chord = np.concatenate([qz / ell, [Bz / Bs]]) - y
            cos_chord = float(chord @ t) / max(float(np.linalg.norm(chord)), 1e-300)
            # (not where contact starts or is active: the barrier turns the path over a
            # length of the order of its penetration, which no step resolves usefully)
            if ((t_new @ t < 0.9 or cos_chord < 0.9) and ds > 16 * ds_min
                    and not (evz["contact"] or ev["contact"])):
                ds *= 0.5
                continue
            success = True
            break
        if not success:
            ok = False
            message = f"continuation stopped at B = {B:.6g} T: no convergence with step >= {ds_min:g}"
            ev_nc = {"kind": "no_convergence", "B": B}
            events.append(ev_nc)
            points[-1].events.append(ev_nc)
            break
        y_prev, t_prev, ev_prev = y, t, ev
        s += ds
        q, B, ev = qz, Bz, evz
        pt, nneg_new = make_point(q, B, ev, s, t_new[n], its, res)
        pt._t = t_new
        # events
        if np.sign(t_new[n]) != np.sign(t[n]) and points[-1].tB != 0:
            Bf = locate_fold(y_prev, t_prev, ev_prev, ds, t_new[n])
            if Bf is None:
                Bf = _fold_B(points[-2] if len(points) > 1 else points[-1], points[-1], pt)
            e = {"kind": "limit_point", "B": Bf, "direction": "max" if t[n] > 0 else "min"}
            events.append(e)
            pt.events.append(e)
        elif nneg_new != nneg:
            e = {"kind": "stability_change", "B": B, "negative_eigenvalues": nneg_new}
            events.append(e)
            pt.events.append(e)
        if ev["contact"] and not contact_prev:
            e = {"kind": "contact", "B": B, "gap_floor_m": floor}
            events.append(e)
            pt.events.append(e)
        contact_prev = ev["contact"]
        checks = model.check(q)
        # unstable states whose matrix is beyond its law's stable stretch range are not
        # material behaviour (the fitted law collapses there): a few of them in a row end
        # the trace (measured: the rod's compression path otherwise follows the law's
        # collapse back down to B = 0, 22 states that no load path can reach)
        beyond = beyond + 1 if (nneg_new > 0 and any(e["kind"] == "stretch_instability"
                                                     for e in checks)) else 0
        for e in checks:
            if not any(x["kind"] == e["kind"] for x in events):
                e = dict(e, B=B)
                events.append(e)
                pt.events.append(e)
        nneg = nneg_new
        points.append(pt)
        if callback:
            callback(pt, t_new)
        t = t_new
        # chord Newton converges linearly: up to ~6 iterations is a healthy step
        ds = float(np.clip(ds * (2.0 if its <= 4 else 1.4 if its <= 6 else 0.5 if its > 10 else 1.0),
                           ds_min, ds_max))
        if B > B_max * (1 + 1e-9) and pt.stable:
            if done_after_stable:
                break
            done_after_stable = True
        elif B < -1e-12:
            break
        elif beyond >= BEYOND_LAW_STATES:
            message = (f"traced {len(points)} states: stopped after {beyond} unstable states "
                       f"beyond the matrix law's stable stretch range at B = {B:.4g} T")
            break
        elif max_unstable is not None and len(points) > max_unstable and \
                not any(p.stable for p in points[-max_unstable:]):
            message = (f"traced {len(points)} states: stopped after {max_unstable} unstable "
                       f"states in a row (max_unstable) at B = {B:.4g} T")
            break
        elif B < 1e-3 * B_max and any(e["kind"] == "limit_point" for e in events):
            message = (f"traced {len(points)} states: after its limit points the path returned "
                       f"to B = {B:.3g} T (the unloaded state); nothing further to trace")
            break
    else:
        ok = False
        message = f"stopped after max_points = {max_points} points at B = {B:.6g} T"
    loading, unloading = _load_controlled(points, sysm, targets, newton_rtol, max_newton, (ell, Bs))
    # hysteresis only where the load-controlled paths differ (a snap on loading that the
    # unloading path does not retrace)
    hyst = None
    if any(e["kind"] == "snap" for p in loading for e in p.events):
        hyst = _hysteresis(events)
        if hyst is None:
            # the release fold was not traced: from the load-controlled paths, the pull-in
            # fold (or the first snapping field) and the last field of the unloading path
            # before it snapped back (the release lies below it, above the next field)
            up = [e["B"] for e in events if e["kind"] == "limit_point" and e["direction"] == "max"]
            snaps_l = [e["B"] for p in loading for e in p.events if e["kind"] == "snap"]
            snaps_u = [e["from_B"] for p in unloading for e in p.events if e["kind"] == "snap"]
            if snaps_u:
                hyst = (float(max(snaps_u)), float(up[0] if up else snaps_l[0]))
    if not message:
        message = (f"traced {len(points)} states to B = {B:.4g} T; "
                   f"{sum(e['kind'] == 'limit_point' for e in events)} limit point(s)")
    return EquilibriumPath(points, loading, unloading, events, ok, message, hyst,
                           info={"time_s": time.perf_counter() - t_start,
                                 "magnetic_evaluations": load.evaluations,
                                 "gap_floor_m": floor})


def _limit(model, q, dz, ell, R):
    """Damp a (scaled) Newton step so that no surface gap shrinks by more than half."""
    n = model.n
    X0 = model.particle_positions(q)
    if X0.shape[0] < 2:
        return dz
    g0 = _min_gap_pairs(X0, R)[2]
    lam = 1.0
    for _ in range(30):
        g1 = _min_gap_pairs(model.particle_positions(q + lam * dz[:n] * ell), R)[2]
        if np.all(g1 > 0.5 * g0):
            return lam * dz
        lam *= 0.5
    return lam * dz


def _fold_B(p0, p1, p2):
    """Extremum of B(s) through three points (quadratic), clamped to the bracket."""
    s = np.array([p0.s, p1.s, p2.s])
    b = np.array([p0.B, p1.B, p2.B])
    if len({*s}) < 3:
        return float(max(b) if p1.tB > 0 else min(b))
    c = np.polyfit(s, b, 2)
    if c[0] == 0:
        return float(p1.B)
    s_star = -c[1] / (2 * c[0])
    s_star = np.clip(s_star, s.min(), s.max())
    return float(np.polyval(c, s_star))


def _correct_at_B(sysm, q, B, tol, max_newton, frozen):
    """Modified Newton at fixed B from q, with the magnetic stiffness of ``frozen`` (a full
    evaluation at a nearby traced state) until the iteration slows down."""
    model = sysm.model
    ell = float(np.min(sysm.R))
    ev = None
    prev = np.inf
    refreshed = 0
    for its in range(1, 3 * max_newton + 1):
        try:
            ev = sysm.evaluate(q, B, frozen=frozen)
            res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
            if res > 0.25 * prev and refreshed < 3 and its > 1:
                ev = frozen = sysm.evaluate(q, B)
                refreshed += 1
            prev = res
            dq = np.linalg.solve(ev["Gq"], -ev["G"])
            if _converged(ev, tol, sysm.noise) and _small_step(dq / ell, q / ell, tol):
                return q, ev, its, res, True
        except (np.linalg.LinAlgError, OverlapError, RuntimeError):
            break
        dq = _limit(model, q, np.concatenate([dq / ell, [0.0]]), ell, sysm.R)[:-1] * ell
        q = q + dq
    if ev is None:
        try:
            ev = sysm.evaluate(q, B, jac=False)
        except (OverlapError, RuntimeError, np.linalg.LinAlgError):
            X = model.particle_positions(q)
            ev = {"G": np.full(model.n, np.nan), "X": X, "F": np.full_like(X, np.nan),
                  "contact": False, "scale": 0.0}
            return q, ev, its, float("nan"), False
    res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
    return q, ev, its, res, _converged(ev, tol, sysm.noise)


def _small_step(dz, z, rtol):
    """Newton step (scaled units) below rtol of the scaled state (at least of 1)."""
    return float(np.max(np.abs(dz))) <= rtol * max(1.0, float(np.max(np.abs(z))))


def _converged(ev, rtol, noise):
    return float(np.linalg.norm(ev["G"])) <= rtol * ev["scale"] + noise


def _branch_states(points, targets, increasing):
    """Stable points in path order while B is monotone (loading) and, for each target,
    the bracketing pair on one stable segment (or None)."""
    seq = points if increasing else points[::-1]
    kept = []
    cur = -np.inf if increasing else np.inf
    for p in seq:
        if not p.stable:
            continue
        if (increasing and p.B >= cur) or (not increasing and p.B <= cur):
            kept.append(p)
            cur = p.B
    return kept


def _hermite_at_B(a, b, Bt, scales):
    """q where the cubic Hermite curve through traced states a, b (with their unit
    tangents, in the scaled (q / l, B / Bs) space of the trace) reaches B = Bt."""
    ell, Bs = scales
    ya = np.concatenate([a.q / ell, [a.B / Bs]])
    yb = np.concatenate([b.q / ell, [b.B / Bs]])
    D = float(np.linalg.norm(yb - ya))

    def y(u):
        h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
        h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
        return h00 * ya + h10 * D * a._t + h01 * yb + h11 * D * b._t

    lo, hi = 0.0, 1.0
    sign = 1.0 if b.B >= a.B else -1.0
    for _ in range(60):   # bisection: B(u) is monotone on a stable segment between targets
        u = 0.5 * (lo + hi)
        if sign * (y(u)[-1] * Bs - Bt) < 0:
            lo = u
        else:
            hi = u
    u = 0.5 * (lo + hi)
    return y(u)[:-1] * ell, u


BEYOND_LAW_STATES = 3   # unstable states past the law's stable stretch range that end a trace

NO_STABLE = ("no stable equilibrium reached under load control from the previous state "
             "(Newton, then settling by pseudo-transient continuation); e.g. the matrix is "
             "in its law's unstable range")


def _n_negative(Gq):
    H = 0.5 * (Gq + Gq.T)
    return int(np.sum(np.linalg.eigvalsh(H) < -1e-10 * np.abs(H).max()))


def _settle(sysm, q, B, tol, max_newton, max_iter=100):
    """The stable equilibrium at field B that the state q falls into under load control.

    Pseudo-transient continuation (implicit gradient flow): (G_q + sigma D) dq = -G with D
    the diagonal of |G_q| and sigma from switched evolution relaxation (sigma_k+1 =
    sigma_k |G_k| / |G_k-1|, raised until G_q + sigma D is positive definite, so every step
    goes downhill), ending in Newton as sigma -> 0.  Started from a state that is no longer
    an equilibrium (past a fold) it follows the snap; from an unstable equilibrium it is
    first pushed along the most unstable mode (0.02 R, downhill).  Gaps may shrink by at
    most half per step.  Gives up after ``max_iter`` steps, or when the residual has not
    halved in 20 steps.  Returns (q, ev, iterations, converged); ``ev`` has a fresh
    Jacobian.
    """
    model = sysm.model
    ell = float(np.min(sysm.R))
    sigma, res_prev, its = 1.0, None, 0
    for kick in range(4):
        ev = sysm.evaluate(q, B)
        H = 0.5 * (ev["Gq"] + ev["Gq"].T)
        w, V = np.linalg.eigh(H)
        if w[0] < -1e-10 * np.abs(H).max():
            v = V[:, 0] if V[:, 0] @ ev["G"] <= 0 else -V[:, 0]
            dX = np.max(np.abs(model.particle_jacobian(q) @ v))
            q = q + 0.02 * ell * v / (dX if dX > 0 else np.max(np.abs(v)) / ell)
            sigma, res_prev = 1.0, None
        elif kick and _converged(ev, tol, sysm.noise):
            return q, ev, its, True
        frozen = None
        hist = []
        for k in range(max_iter):
            its += 1
            # a fresh magnetic stiffness every 5th step, the frozen one in between (one
            # evaluation per step either way)
            refresh = frozen is None or k % 5 == 0
            ev = sysm.evaluate(q, B, frozen=None if refresh else frozen)
            if refresh:
                frozen = ev
            res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
            if res_prev is not None and res_prev > 0:
                ratio = res / res_prev
                # SER; a residual that falls slowly (a soft mode under a large sigma D)
                # halves sigma as well
                sigma = float(np.clip(sigma * ratio * (0.5 if 0.8 < ratio <= 1.0 else 1.0),
                                      1e-10, 1e6))
            res_prev = res
            hist.append(res)
            if len(hist) > 25 and min(hist[-20:]) > 0.5 * min(hist[:-20]):
                # no progress in 20 iterations (e.g. a collapse that finds no stable state):
                # give up rather than spend minutes (each step may cost a high-degree solve)
                return q, sysm.evaluate(q, B), its, False
            D = np.maximum(np.abs(np.diag(ev["Gq"])), 1e-12 * np.abs(np.diag(ev["Gq"])).max())
            for _ in range(40):
                A = ev["Gq"] + sigma * np.diag(D)
                try:
                    np.linalg.cholesky(0.5 * (A + A.T))
                    break
                except np.linalg.LinAlgError:
                    sigma = max(4 * sigma, 1e-3)
            dq = np.linalg.solve(A, -ev["G"])
            # trust region on the particle motion: a step that moves nothing (a slow escape
            # along a weakly unstable mode, sigma held up by a stalled residual) lowers
            # sigma, a step > 0.1 R is shortened and raises it
            dX = float(np.max(np.abs(model.particle_jacobian(q) @ dq)))
            if dX > 0.1 * ell:
                dq *= 0.1 * ell / dX
                sigma *= 2.0
            elif dX < 1e-3 * ell and not _converged(ev, tol, sysm.noise):
                sigma *= 0.25
            if _converged(ev, tol, sysm.noise) and (
                    _n_negative(ev["Gq"]) == 0 or _small_step(dq / ell, q / ell, tol)):
                break     # near a stable equilibrium (Newton polishes it) or at a saddle
            dq = _limit(model, q, np.concatenate([dq / ell, [0.0]]), ell, sysm.R)[:-1] * ell
            q = q + dq
        else:
            return q, sysm.evaluate(q, B), its, False
        q, ev, n_its, _, conv = _correct_at_B(sysm, q, B, tol, max_newton, ev)
        its += n_its
        if not conv:
            return q, ev, its, False
        ev = sysm.evaluate(q, B)
        if _n_negative(ev["Gq"]) == 0:
            return q, ev, its, True
    return q, ev, its, False


def _load_controlled(points, sysm, targets, tol, max_newton, scales):
    """Loading and unloading under load control at the ``targets``.

    Loading: on the initial stable segment of the traced path (from B = 0 up to where the
    path first loses stability) each target is corrected from the Hermite interpolant of
    the traced states.  Beyond it (after a snap) and on unloading (from the loading state
    at the largest target downwards) each target starts from the previous target's state
    (secant predictor in B); if that does not converge to a stable state, the system snaps
    there: :func:`_settle` finds the stable state it falls into (event ``snap``).  Every
    reported state is checked for stability (``stable``); a target where no stable
    equilibrium is found reports the last good state with ``no_convergence``.
    """
    model = sysm.model
    for p in points:   # states read back from a resumed run carry no Jacobian yet
        if getattr(p, "_ev", None) is None:
            p._ev = sysm.evaluate(p.q, p.B)
    seg = []
    for p in points:
        if not p.stable or (seg and p.B < seg[-1].B):
            break
        seg.append(p)

    def on_segment(Bt):
        for a, b in zip(seg[:-1], seg[1:]):
            if a.B - 1e-15 <= Bt <= b.B + 1e-15:
                if b.B == a.B:
                    return a.q.copy(), a._ev
                q, u = _hermite_at_B(a, b, Bt, scales)
                return q, (a._ev if u < 0.5 else b._ev)
        return None, None

    def state(q, ev, Bt, its, res, conv, events, stable=None):
        X = ev["X"]
        g = _min_gap_pairs(X, sysm.R)[2] if X.shape[0] > 1 else np.array([np.inf])
        obs = None
        given, stable = stable, False
        if conv:
            try:
                events.extend(dict(e, B=float(Bt)) for e in model.check(q))
                obs = dict(model.observables(q))
                stable = (_n_negative(ev["Gq"]) == 0) if given is None else given
            except (RuntimeError, np.linalg.LinAlgError):
                conv = False
        if ev.get("contact"):
            events.append({"kind": "contact", "B": float(Bt)})
        return PathPoint(B=float(Bt), q=q, positions=np.array(X).copy(),
                         forces=np.array(ev["F"]).copy(), stable=stable, min_gap=float(np.min(g)),
                         iterations=its, residual=res, converged=conv, events=events,
                         observables=obs)

    folds = [e for p in points for e in p.events if e["kind"] == "limit_point"]

    def settle(prev, Bt):
        try:
            return _settle(sysm, prev.q.copy(), float(Bt), tol, max_newton)
        except (RuntimeError, OverlapError, np.linalg.LinAlgError, ValueError):
            # e.g. the FEM matrix finds no equilibrium of its own on the way (collapse)
            X = prev.positions
            return prev.q.copy(), {"G": np.full(model.n, np.nan), "X": X, "contact": False,
                                   "F": np.full_like(X, np.nan)}, 0, False

    def step(prev2, prev, Bt):
        """Load-control step to Bt from the previous reported state(s): Newton along the
        branch, or settling where the step crosses a traced fold of the right kind (a
        maximum of B on loading, a minimum on unloading: the branch ends there) or Newton
        finds no stable state nearby."""
        events = []
        lo, hi = sorted((prev.B, float(Bt)))
        kind = "max" if Bt > prev.B else "min"
        if any(lo <= f["B"] <= hi and f["direction"] == kind for f in folds):
            q, ev, its, conv = settle(prev, Bt)
            res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
            if not _no_jump(model, prev.q, q, 0.2 * sysm.R):
                # (a fold of another traced branch, which this one does not reach: no snap)
                events.append({"kind": "snap", "B": float(Bt), "from_B": float(prev.B)})
            return q, ev, its, res, conv, events
        q0 = prev.q.copy()
        if prev2 is not None and prev2.converged and prev.B != prev2.B:
            q0 = prev.q + (prev.q - prev2.q) * (Bt - prev.B) / (prev.B - prev2.B)
        for start in (q0, prev.q.copy()):
            q, ev, its, res, conv = _correct_at_B(sysm, start, float(Bt), tol, max_newton, prev._ev)
            if conv:
                ev = sysm.evaluate(q, float(Bt))
                if _n_negative(ev["Gq"]) == 0 and _no_jump(model, prev.q, q, sysm.R):
                    return q, ev, its, res, True, events
        q, ev, its, conv = settle(prev, Bt)
        res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
        events.append({"kind": "snap", "B": float(Bt), "from_B": float(prev.B)})
        return q, ev, its, res, conv, events

    loading = []
    for Bt in targets:
        q, ev_near = on_segment(Bt)
        if q is not None:
            # on the traced stable segment: Newton from the Hermite interpolant converges in
            # one or two steps; the Jacobian kept is that of the last iterate with the
            # magnetic stiffness of the nearest traced state (stability as traced: a fresh
            # stiffness here cost 3 of the ~5 magnetic solves per target)
            q, ev, its, res, conv = _correct_at_B(sysm, q, float(Bt), tol, max_newton, ev_near)
            pt = state(q, ev, Bt, its, res, conv, [], stable=True)
        elif loading and loading[-1].converged:
            q, ev, its, res, conv, events = step(loading[-2] if len(loading) > 1 else None,
                                                  loading[-1], Bt)
            pt = state(q, ev, Bt, its, res, conv, events)
        else:
            pt = None
        if pt is None or not pt.converged:
            near = next((p for p in loading[::-1] if p.converged), seg[-1])
            pt = _failed_at(near, Bt, [])
        else:
            pt._ev = ev
        loading.append(pt)
    if not any(e["kind"] == "snap" for p in loading for e in p.events):
        return loading, list(loading)   # one stable branch: unloading retraces loading
    # unloading starts from the state at the largest field that converged (fields above it
    # carry the loading path's no_convergence)
    kl = max((k for k, p in enumerate(loading) if p.converged), default=None)
    if kl is None:
        return loading, list(loading)
    unloading = [loading[kl]]
    for Bt in list(targets[:kl])[::-1]:
        prev = unloading[-1]
        if not prev.converged:
            unloading.append(_failed_at(prev, Bt, []))
            continue
        q, ev, its, res, conv, events = step(unloading[-2] if len(unloading) > 1 else None, prev, Bt)
        pt = state(q, ev, Bt, its, res, conv, events)
        if not pt.converged:
            pt = _failed_at(prev, Bt, events)
        else:
            pt._ev = ev
        unloading.append(pt)
    return loading, unloading[::-1] + loading[kl + 1:]


def _failed_at(last, Bt, events):
    """The report for a field Bt where no stable equilibrium was found: the last good
    state ``last``, flagged (``converged=False``, ``no_convergence`` with the reason)."""
    pt = PathPoint(B=float(Bt), q=last.q.copy(), positions=last.positions.copy(),
                   forces=last.forces.copy(), stable=last.stable, min_gap=last.min_gap,
                   converged=False, observables=dict(last.observables),
                   events=list(events) + [{"kind": "no_convergence", "B": float(Bt),
                                           "reported_state_B": last.B, "reason": NO_STABLE}])
    pt._ev = getattr(last, "_ev", None)
    return pt


def _no_jump(model, q0, q1, R):
    """False when a load-control Newton step moved a particle by more than 0.5 R: it then
    converged onto another branch (a snap that must be followed, not jumped over)."""
    dX = model.particle_positions(q1) - model.particle_positions(q0)
    return float(np.max(np.linalg.norm(dX, axis=1))) <= 0.5 * float(np.min(R))


def _hysteresis(events):
    """(release field, pull-in field) of the first fold pair: the loading path snaps at
    the maximum, the unloading path at the following minimum."""
    folds = [e for e in events if e["kind"] == "limit_point"]
    for a, b in zip(folds[:-1], folds[1:]):
        if a["direction"] == "max" and b["direction"] == "min" and b["B"] < a["B"]:
            return (float(b["B"]), float(a["B"]))
    return None
