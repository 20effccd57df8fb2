"""Quasi-static equilibrium of a mechanics model under magnetic forces, traced in the
applied field B with pseudo-arclength continuation; entry point :func:`trace`.

Equations.  G(q, B) = f_int(q) + f_contact(q) - P^T F(X(q), B) = 0, with tangent
G_q = K_int + K_contact - P^T (dF/dX) P - (geometric term), where dF/dX is the
*magnetic stiffness* (exact for the multipole solver, finite differences otherwise),
and G_B = -P^T dF/dB (= -2 P^T F / B for linear materials, where F ~ B^2).

Continuation.  Unknowns y = (q / l, B / Bs) (l: particle radius per displacement, 1 per
rotation; Bs: the largest field).  Each step predicts along the unit tangent t
(G_q t_q l + G_B t_B Bs = 0) and corrects with a modified Newton on G = 0 plus
t . (y - y_pred) = 0 (mechanical tangent at every iterate, the magnetic stiffness refreshed
when the residual stops falling 4x per iteration), so the path is followed through limit
points (pull-in, snap-through), where B turns back.  A step is accepted only if the
tangent turns by less than ~25 degrees and the chord follows it; steps adapt to the Newton
count.

Events.  ``limit_point`` where t_B changes sign (B located by a secant search),
``stability_change`` where the number of negative eigenvalues of G_q changes without a
fold (bifurcation), ``contact`` when a surface gap reaches ``gap_floor`` (a smooth log
barrier keeps the surfaces apart: the matrix layer that cannot be squeezed out),
``magnetics_not_converged`` when a state's magnetic solve missed its tolerance, model
events (``stretch_instability``: the matrix leaves its law's stable stretch range) and
``no_convergence`` (the last good state is kept).

Loading and unloading.  :mod:`magflex.coupled.loadcontrol` builds, from the traced path,
the states a quasi-static experiment under load control would see at the requested fields.

Resumption.  ``journal`` receives every traced state with the full continuation state
(tangent, arclength, step, counters, the magnetic load's state before the state's final
evaluation and at the end of the step), the end of the trace, and every load-controlled
state; ``resume`` (the same records read back) continues an interrupted run so that it
repeats the uninterrupted one exactly (same operations on the same numbers).
"""
from __future__ import annotations

import time

import numpy as np

from ..design.particles import parse_gap
from ..errors import ConvergenceError, MagflexInputError
from ..geometry import pair_gaps
from ..io.progress import progress as _progress
from ..units import parse_sweep, to_si
from .load import MagneticLoad
from .loadcontrol import _hysteresis, _load_controlled
from .path import EquilibriumPath, PathPoint, unconverged_summary
from .system import (DEFAULT_GAP_FLOOR, EXPECTED_FAILURES, _converged, _limit, _n_negative,
                     _small_step, _System)

BEYOND_LAW_STATES = 3   # unstable states past the law's stable stretch range that end a trace
BEYOND_FIELD = 1.1      # an unstable branch traced past this x B_max ends the trace (nothing to report there)
TURN_COS = 0.9          # a step's tangent and chord must stay within ~25 deg of the last tangent


def trace(model, load: MagneticLoad, B_max, B_targets=None, gap_floor=DEFAULT_GAP_FLOOR,
          contact_stiffness=None, ds0=None, ds_max=0.2, ds_min=1e-7, max_points=2000,
          newton_rtol=1e-5, max_newton=12, progress=None, callback=None, journal=None,
          resume=None, max_unstable=None) -> EquilibriumPath:
    """Trace the equilibrium path of ``model`` under ``load`` from B = 0 to beyond ``B_max``
    and report the load-controlled loading and unloading states at ``B_targets``.

    Parameters
    ----------
    model : a :class:`~magflex.mechanics.base.MechanicsModel` with a support.
    load : :class:`MagneticLoad` (the field direction and the magnetic method).
    B_max : the largest field, T or a string with units (``"250 mT"``).
    B_targets : fields where states are reported: an array (T) or a sweep string
        ``"0:250 mT:26"`` (default 26 points 0..B_max).
    gap_floor : contact distance, a length or ``"x R"`` (default 0.05 R).
    newton_rtol : a state is converged when |G| <= newton_rtol * max(|f_int|, |f_mag|)
        (plus the round-off floor) and the next Newton step is below newton_rtol; keep it
        above the magnetic solver's rtol, whose force error sets the floor of the residual.
    max_unstable : stop tracing after this many consecutive unstable states (default: no
        limit).  The load-controlled paths do not need the unstable branches (a snap is
        settled into its stable state); tracing them into contact can cost minutes.
        Independently, the trace ends after ``BEYOND_LAW_STATES`` consecutive unstable
        states beyond the matrix law's stable stretch range (the fitted law collapses).
    callback : ``callback(point, tangent)`` for every traced state.
    journal, resume : incremental records and their read-back (module docstring; see
        :class:`magflex.deform.RunStore`).

    Returns
    -------
    :class:`EquilibriumPath`: ``converged`` only if every reported state converged.
    """
    from threadpoolctl import threadpool_limits

    B_max = float(to_si(B_max, "magnetic_flux_density", "B_max"))
    if not B_max > 0:
        raise MagflexInputError(f"Input B_max must be a positive field; instead received {B_max!r} T")
    if isinstance(B_targets, str):
        B_targets = parse_sweep(B_targets, name="B_targets")
    targets = (np.linspace(0.0, B_max, 26) if B_targets is None
               else np.asarray(to_si(B_targets, "magnetic_flux_density", "B_targets"), float).ravel())
    # the dense algebra here is small (n ~ 10..300): BLAS threads only add overhead (and
    # make the reductions, hence a resumed run, irreproducible)
    with threadpool_limits(1, user_api="blas"):
        tr = _Tracer(model, load, B_max, targets, gap_floor, contact_stiffness, ds0, ds_max,
                     ds_min, max_points, newton_rtol, max_newton, max_unstable, callback, journal)
        return tr.run(resume, progress)


class _Tracer:
    """The continuation with its state; see :func:`trace`."""

    def __init__(self, model, load, B_max, targets, gap_floor, contact_stiffness, ds0, ds_max,
                 ds_min, max_points, newton_rtol, max_newton, max_unstable, callback, journal):
        self.t_start = time.perf_counter()
        self.model, self.load, self.B_max, self.targets = model, load, B_max, targets
        Rmin = float(np.min(model.particles.radii))
        self.floor = parse_gap(gap_floor, Rmin) if isinstance(gap_floor, str) else \
            float(to_si(gap_floor, "length", "gap_floor"))
        self.sysm = sysm = _System(model, load, self.floor, contact_stiffness)
        if contact_stiffness is None and model.particles.radii.size > 1:
            # barrier strength from the physics, not from the (possibly very stiff) elastic
            # DOFs: kc = 100 F0 / floor with F0 the largest magnetic force at B_max in the
            # reference state.  A contact force 10 F0 then settles the gap below the floor:
            # deep enough that the barrier force is not in its (floor - g)^2 regime, where
            # Newton converges only linearly, and shallow enough that the multipole degree
            # needed stays that of the floor.
            X0 = model.particle_positions(model.q0)
            F0 = float(np.max(np.linalg.norm(load(X0, B_max, need_stiffness=False)[0], axis=1)))
            if F0 > 0:
                sysm.kc = 100.0 * F0 / self.floor
        # arclength scale of q: RMS displacement in particle radii (so long rods take few
        # steps); models with rotation DOFs (FEM) give 1 rad per rotation (a rotation of
        # 0.1 rad moves the sphere's surface by 0.1 R, not 0.1 m)
        self.ell = Rmin * np.sqrt(max(model.n, 1))
        if getattr(model, "_scale", None) is not None:
            rot = np.asarray(model._scale, float) == 1.0
            self.ell = np.sqrt(max(model.n, 1)) * np.where(rot, 1.0, Rmin)
        self.Bs = B_max
        self.ds0 = ds0 if ds0 is not None else min(ds_max, 1.0 / 25)
        self.ds_max, self.ds_min, self.max_points = ds_max, ds_min, max_points
        self.newton_rtol, self.max_newton, self.max_unstable = newton_rtol, max_newton, max_unstable
        self.callback, self.journal = callback, journal

    # -- linear algebra of the extended system ---------------------------------------------
    def scaled_jac(self, ev, t):
        n = self.model.n
        J = np.zeros((n + 1, n + 1))
        J[:n, :n] = ev["Gq"] * self.ell
        J[:n, n] = ev["GB"] * self.Bs
        J[n, :] = t
        return J

    def tangent(self, ev, t_prev):
        n = self.model.n
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        t = np.linalg.solve(self.scaled_jac(ev, t_prev), rhs)
        t /= np.linalg.norm(t)
        return t if t @ t_prev >= 0 else -t

    def make_point(self, q, B, ev, s, tB, its, res):
        X = ev["X"]
        g = pair_gaps(X, self.model.particles.radii)[2] if X.shape[0] > 1 else np.array([np.inf])
        nneg = _n_negative(ev["Gq"])
        pt = PathPoint(B=B, q=q.copy(), positions=X.copy(), forces=ev["F"].copy(), stable=nneg == 0,
                       min_gap=float(np.min(g)), s=s, tB=tB, iterations=its, residual=res,
                       converged=True, observables=dict(self.model.observables(q)))
        if not ev["mag"].get("converged", True):
            pt.converged = False
            pt.events.append({"kind": "magnetics_not_converged", "B": float(B),
                              "message": ev["mag"].get("message", "")})
        pt._ev, pt._load_ev = ev, ev["load_state"]
        return pt, nneg

    def correct(self, y, t, ev0, ds):
        """Predict ds along t from y, correct by modified Newton on G = 0, t.(z - yp) = 0:
        the mechanical tangent at every iterate, the magnetic stiffness of the last full
        evaluation (refreshed at the current iterate when the residual stops falling fast).
        Raises :class:`ConvergenceError` when the corrector does not converge."""
        sysm, n, ell, Bs = self.sysm, self.model.n, self.ell, self.Bs
        yp = y + ds * t
        z = yp.copy()
        frozen = ev0
        refreshed, prev_res, res = 0, np.inf, np.inf
        for its in range(1, self.max_newton + 1):
            qz, Bz = z[:n] * ell, z[n] * Bs
            evz = sysm.evaluate(qz, Bz, frozen=frozen)
            r = np.concatenate([evz["G"] / sysm.fscale, [t @ (z - yp)]])
            res = float(np.linalg.norm(r))
            if its == 1:
                res_first = res
            elif its >= 4 and res > 0.5 * res_first:
                # no progress in 3 steps (one of them with a fresh magnetic stiffness): the
                # predictor is outside Newton's basin; a shorter step is cheaper
                raise ConvergenceError("corrector is not converging")
            if res > 0.25 * prev_res and refreshed < 3 and its > 1:
                evz = sysm.evaluate(qz, Bz)
                frozen = evz
                refreshed += 1
            prev_res = res
            Jc = self.scaled_jac(evz, t)
            Jc[:n] /= sysm.fscale
            dz = np.linalg.solve(Jc, -r)
            # converged: small residual and (as a residual alone can hide an error in the
            # soft modes of a stiff structure) a small next Newton step
            if (_converged(evz, self.newton_rtol, sysm.noise) and abs(r[-1]) < 1e-9
                    and _small_step(dz, z, self.newton_rtol)):
                break
            z = z + _limit(self.model, qz, dz, ell, sysm.R)
        else:
            raise ConvergenceError("corrector did not converge")
        if Bz < -1e-12:
            raise ConvergenceError("corrector left the physical range B >= 0")
        return qz, Bz, sysm.evaluate(qz, Bz), its, res   # Jacobian there: tangent, stability

    def locate_fold(self, y0, t0, ev0, ds1, tB1):
        """Secant search in the step length for t_B = 0 between the last two states."""
        n = self.model.n
        a, fa, b, fb = 0.0, t0[n], ds1, tB1
        Bf = None
        for _ in range(8):
            if fb == fa:
                break
            c = b - fb * (b - a) / (fb - fa)
            if not (0.0 < c < ds1):
                c = 0.5 * (a + b)
            try:
                qc, Bc, evc, _, _ = self.correct(y0, t0, ev0, c)
            except EXPECTED_FAILURES:
                break
            fc = self.tangent(evc, t0)[n]
            # converged when t_B vanishes or B moved by < 1e-5 B_max (each pass is a full
            # corrector, ~10 magnetic solves near a fold)
            done = abs(fc) < 1e-8 or (Bf is not None and abs(Bc - Bf) < 1e-5 * self.Bs)
            Bf = Bc
            if done:
                break
            a, fa, b, fb = b, fb, c, fc
        return Bf

    # -- journal ----------------------------------------------------------------------------
    def _record(self, pt, t, done):
        """The journal record of an accepted state, written after the step is complete."""
        return {"point": pt.to_dict(), "t": t.tolist(), "load_ev": pt._load_ev,
                "load_end": self.load.state() if hasattr(self.load, "state") else None,
                "cont": {"s": self.s, "ds": self.ds, "nneg": int(self.nneg),
                         "contact_prev": bool(self.contact_prev), "beyond": int(self.beyond),
                         "done_after_stable": bool(self.done_after_stable), "done": bool(done)}}

    def _emit(self, pt, t, done):
        if self.callback:
            self.callback(pt, t)
        if self.journal is not None:
            self.journal.trace_point(self._record(pt, t, done))

    def _restore_ev(self, pt, load_ev):
        """Re-evaluate a journaled state as it was evaluated (same load state)."""
        if hasattr(self.load, "set_state"):
            self.load.set_state(load_ev)
        pt._ev = self.sysm.evaluate(pt.q, pt.B)
        pt._load_ev = load_ev

    # -- the loop ---------------------------------------------------------------------------
    def run(self, resume, progress):
        model, sysm = self.model, self.sysm
        n = model.n
        resume = resume or {}
        records = resume.get("points") or []
        end = resume.get("trace_end")
        self.events = []
        self.ok, self.message = True, ""
        if records:
            self.points = []
            for rec in records:
                p = PathPoint.from_dict(rec["point"])
                p._t, p._load_ev, p._ev = np.asarray(rec["t"], float), rec["load_ev"], None
                self.points.append(p)
                self.events.extend(e for e in p.events if e not in self.events)
            last, rec = self.points[-1], records[-1]
            c = rec["cont"]
            self.s, self.ds, self.nneg = c["s"], c["ds"], c["nneg"]
            self.contact_prev, self.beyond = c["contact_prev"], c["beyond"]
            self.done_after_stable = c["done_after_stable"]
            finished = end is not None or c.get("done", False)
            if not finished:
                self._restore_ev(last, rec["load_ev"])
                if hasattr(self.load, "set_state"):
                    self.load.set_state(rec["load_end"])
            self.q, self.B, self.t, self.ev = last.q.copy(), last.B, last._t.copy(), last._ev
        else:
            finished = False
            # start: zero field, reference state, tangent straight up in B
            self.q, self.B = model.q0.copy(), 0.0
            self.ev = sysm.evaluate(self.q, self.B)
            t = np.zeros(n + 1)
            t[n] = 1.0
            self.t = self.tangent(self.ev, t)
            pt, self.nneg = self.make_point(self.q, self.B, self.ev, 0.0, self.t[n], 0, 0.0)
            pt._t = self.t
            self.points = [pt]
            self.s, self.ds = 0.0, self.ds0
            self.contact_prev, self.beyond, self.done_after_stable = False, 0, False
            self._emit(pt, self.t, False)
        if end is not None:
            self.ok, self.message = bool(end["ok"]), end["message"]
            self.events = list(end.get("events", self.events))
        elif not finished:
            self._loop(progress)
        elif records:
            # the last record says the loop ended but the end record was not written (a kill
            # in between): the end is what the loop would have concluded (the message is
            # recomputed from the state, as written below)
            self._end_message()
        if self.journal is not None and end is None:
            self.journal.trace_end({"ok": self.ok, "message": self.message, "events": self.events,
                                    "load_end": self.load.state() if hasattr(self.load, "state") else None})
        if end is not None and hasattr(self.load, "set_state"):
            self.load.set_state(end.get("load_end"))
        return self._finish(resume)

    def _end_message(self):
        B, pts = self.B, self.points
        if self.beyond >= BEYOND_LAW_STATES:
            self.message = (f"traced {len(pts)} states: stopped after {self.beyond} unstable states "
                            f"beyond the matrix law's stable stretch range at B = {B:.4g} T")
        elif self.max_unstable is not None and len(pts) > self.max_unstable and \
                not any(p.stable for p in pts[-self.max_unstable:]):
            self.message = (f"traced {len(pts)} states: stopped after {self.max_unstable} unstable "
                            f"states in a row (max_unstable) at B = {B:.4g} T")
        elif self._closed_loop():
            self.message = (f"traced {len(pts)} states: the path returned to a state it had "
                            f"traced (B = {B:.4g} T, a closed loop of branches); nothing further to trace")
        elif B > BEYOND_FIELD * self.B_max:
            self.message = (f"traced {len(pts)} states: stopped at B = {B:.4g} T, beyond "
                            f"{BEYOND_FIELD:g} x the largest requested field on an unstable branch")
        elif B < 1e-3 * self.B_max and any(e["kind"] == "limit_point" for e in self.events):
            self.message = (f"traced {len(pts)} states: after its limit points the path returned "
                            f"to B = {B:.3g} T (the unloaded state); nothing further to trace")

    def _loop(self, progress):
        model, sysm, n, ell, Bs = self.model, self.sysm, self.model.n, self.ell, self.Bs
        bar = _progress(range(len(self.points) - 1, self.max_points), "continuation", enable=progress)
        for _ in bar:
            y = np.concatenate([self.q / ell, [self.B / Bs]])
            t, ev = self.t, self.ev
            success = False
            ds = self.ds
            while ds >= self.ds_min:
                try:
                    qz, Bz, evz, its, res = self.correct(y, t, ev, ds)
                    t_new = self.tangent(evz, t)
                except EXPECTED_FAILURES:
                    ds *= 0.5
                    continue
                # a step may only be taken where the path is resolved: the tangent turns by
                # less than ~25 deg and the chord follows it (else the corrector may have
                # jumped over a fold onto another branch); not where contact starts or is
                # active: the barrier turns the path over a length of the order of its
                # penetration, which no step resolves usefully
                chord = np.concatenate([qz / ell, [Bz / Bs]]) - y
                cos_chord = float(chord @ t) / max(float(np.linalg.norm(chord)), 1e-300)
                if ((t_new @ t < TURN_COS or cos_chord < TURN_COS) and ds > 16 * self.ds_min
                        and not (evz["contact"] or ev["contact"])):
                    ds *= 0.5
                    continue
                # a step into contact that changes the stability without turning B: it has
                # jumped over the fold at the contact corner (the path would then go on in
                # the wrong direction along the contact branch): shorter steps resolve it
                if (evz["contact"] != ev["contact"] and ds > 16 * self.ds_min
                        and np.sign(t_new[n]) == np.sign(t[n])
                        and _n_negative(evz["Gq"]) != self.nneg):
                    ds *= 0.5
                    continue
                success = True
                break
            self.ds = ds
            if not success:
                self.ok = False
                self.message = (f"continuation stopped at B = {self.B:.6g} T: no convergence with "
                                f"step >= {self.ds_min:g}")
                ev_nc = {"kind": "no_convergence", "B": self.B, "reason": self.message}
                self.events.append(ev_nc)
                self.points[-1].events.append(ev_nc)
                return
            y_prev, t_prev, ev_prev = y, t, ev
            self.s += ds
            self.q, self.B, self.ev = qz, Bz, evz
            pt, nneg_new = self.make_point(qz, Bz, evz, self.s, t_new[n], its, res)
            pt._t = t_new
            self._events(pt, t, t_new, nneg_new, y_prev, t_prev, ev_prev, ds)
            self.nneg = nneg_new
            self.points.append(pt)
            self.t = t_new
            # chord Newton converges linearly: up to ~6 iterations is a healthy step
            self.ds = float(np.clip(ds * (2.0 if its <= 4 else 1.4 if its <= 6 else 0.5 if its > 10 else 1.0),
                                    self.ds_min, self.ds_max))
            done = self._done(pt)
            self._emit(pt, t_new, done)
            if done:
                return
        self.ok = False
        self.message = f"stopped after max_points = {self.max_points} points at B = {self.B:.6g} T"

    def _events(self, pt, t, t_new, nneg_new, y_prev, t_prev, ev_prev, ds):
        n, B = self.model.n, pt.B
        if np.sign(t_new[n]) != np.sign(t[n]) and self.points[-1].tB != 0:
            Bf = self.locate_fold(y_prev, t_prev, ev_prev, ds, t_new[n])
            if Bf is None:
                Bf = _fold_B(self.points[-2] if len(self.points) > 1 else self.points[-1],
                             self.points[-1], pt)
            e = {"kind": "limit_point", "B": Bf, "direction": "max" if t[n] > 0 else "min"}
            self.events.append(e)
            pt.events.append(e)
        elif nneg_new != self.nneg:
            e = {"kind": "stability_change", "B": B, "negative_eigenvalues": nneg_new}
            self.events.append(e)
            pt.events.append(e)
        if pt._ev["contact"] and not self.contact_prev:
            e = {"kind": "contact", "B": B, "gap_floor_m": self.floor}
            self.events.append(e)
            pt.events.append(e)
        self.contact_prev = pt._ev["contact"]
        if any(e["kind"] == "magnetics_not_converged" for e in pt.events):
            self.events.append(pt.events[0])
        checks = self.model.check(pt.q)
        # unstable states whose matrix is beyond its law's stable stretch range are not
        # material behaviour (the fitted law collapses there): a few of them in a row end
        # the trace (the path otherwise follows the law's collapse back down to B = 0)
        self.beyond = self.beyond + 1 if (nneg_new > 0 and any(e["kind"] == "stretch_instability"
                                                               for e in checks)) else 0
        for e in checks:
            if not any(x["kind"] == e["kind"] for x in self.events):
                e = dict(e, B=B)
                self.events.append(e)
                pt.events.append(e)

    def _closed_loop(self):
        """Whether the newest state repeats an earlier traced state (not one of the last
        few) in the same direction: the branches form a loop, which the path would go round
        again."""
        pts = self.points
        if len(pts) < 8:
            return False
        n = self.model.n
        y = lambda p: np.concatenate([p.q / self.ell, [p.B / self.Bs]])
        last = pts[-1]
        yl = y(last)
        for p in pts[:-5]:
            if (np.linalg.norm(y(p) - yl) < 1e-3 * max(1.0, np.linalg.norm(yl))
                    and float(np.asarray(p._t) @ np.asarray(last._t)) > 0.9):
                return True
        return False

    def _done(self, pt):
        """Whether the trace ends after the state ``pt`` (sets the message)."""
        B = pt.B
        if B > self.B_max * (1 + 1e-9) and pt.stable:
            if self.done_after_stable:
                return True
            self.done_after_stable = True
            return False
        if B < -1e-12:
            return True
        before = self.message
        self._end_message()
        return self.message != before

    def _finish(self, resume):
        model, sysm, points = self.model, self.sysm, self.points
        # the traced states' Jacobians (load control starts from them): re-evaluated in path
        # order for states read back (each warm-starts the FEM from the previous one), as
        # they were evaluated, and the load's state at the end of the trace restored
        end_state = self.load.state() if hasattr(self.load, "state") else None
        for p in points:
            if getattr(p, "_ev", None) is None:
                self._restore_ev(p, p._load_ev)
        if hasattr(self.load, "set_state"):
            self.load.set_state(end_state)
        loading, unloading = _load_controlled(points, sysm, self.targets, self.newton_rtol,
                                              self.max_newton, (self.ell, self.Bs),
                                              journal=self.journal,
                                              resume=(resume or {}).get("steps"))
        events = self.events
        # hysteresis only where the load-controlled paths differ (a snap on loading that the
        # unloading path does not retrace)
        hyst = None
        if any(e["kind"] == "snap" for p in loading for e in p.events):
            hyst = _hysteresis(events)
            if hyst is None:
                # the release fold was not traced: from the load-controlled paths, the
                # pull-in fold (or the first snapping field) and the last field of the
                # unloading path before it snapped back
                up = [e["B"] for e in events if e["kind"] == "limit_point" and e["direction"] == "max"]
                snaps_l = [e["B"] for p in loading for e in p.events if e["kind"] == "snap"]
                snaps_u = [e["from_B"] for p in unloading for e in p.events if e["kind"] == "snap"]
                if snaps_u:
                    hyst = (float(max(snaps_u)), float(up[0] if up else snaps_l[0]))
        trace_message = self.message or (
            f"traced {len(points)} states to B = {self.B:.4g} T; "
            f"{sum(e['kind'] == 'limit_point' for e in events)} limit point(s)")
        reported = loading + unloading
        converged = all(p.converged for p in reported)
        message = ("all requested states converged" if converged
                   else unconverged_summary(sorted({id(p): p for p in reported}.values(),
                                                   key=lambda p: p.B)))
        return EquilibriumPath(points, loading, unloading, events, converged,
                               f"{message}; {trace_message}", hyst,
                               info={"time_s": time.perf_counter() - self.t_start,
                                     "magnetic_evaluations": getattr(self.load, "evaluations", 0),
                                     "degree_checks": getattr(self.load, "checks", 0),
                                     "gap_floor_m": self.floor},
                               trace_complete=self.ok, trace_message=trace_message)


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
