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

import numpy as np

from ..errors import MagflexInputError, OverlapError
from ..geometry import pair_gaps
from .load import MagneticLoad
from .loadcontrol import _hysteresis, _load_controlled
from .path import EquilibriumPath, PathPoint
from .system import DEFAULT_GAP_FLOOR, _System, _converged, _limit, _n_negative, _small_step

BEYOND_LAW_STATES = 3   # unstable states past the law's stable stretch range that end a trace


def trace(model, load: MagneticLoad, B_max, B_targets=None, gap_floor=DEFAULT_GAP_FLOOR,
          contact_stiffness=None, ds0=None, ds_max=0.2, ds_min=1e-7, max_points=2000,
          newton_rtol=1e-5, max_newton=12, progress=None, callback=None,
          resume=None, max_unstable=None):
    """Trace the equilibrium path from B = 0 to beyond ``B_max`` (T); the unloading path
    is extracted from the same trace back to B = 0.  Returns :class:`EquilibriumPath`.

    ``B_max``: the largest field, T or a string with units (``"250 mT"``).
    ``B_targets``: fields where loading and unloading states are reported: an array (T), a
    sweep string ``"0:250 mT:26"`` (default 26 points 0..B_max).  ``gap_floor``: contact
    distance, a length or ``"x R"`` (default ``DEFAULT_GAP_FLOOR`` = 0.05 R).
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

    from ..units import parse_sweep, to_si

    B_max = to_si(B_max, "magnetic_flux_density", "B_max")
    if isinstance(B_targets, str):
        B_targets = parse_sweep(B_targets, name="B_targets")
    # the dense algebra here is small (n ~ 10..300): BLAS threads only add overhead
    # (measured 2.5x slower with 2 threads on the rod sweeps)
    with threadpool_limits(1, user_api="blas"):
        return _trace(model, load, B_max, B_targets, gap_floor, contact_stiffness, ds0, ds_max,
                      ds_min, max_points, newton_rtol, max_newton, progress, callback, resume,
                      max_unstable)


def _trace(model, load, B_max, B_targets, gap_floor, contact_stiffness, ds0, ds_max, ds_min,
           max_points, newton_rtol, max_newton, progress, callback, resume, max_unstable=None):
    from ..design.particles import parse_gap
    from ..io.progress import progress as _progress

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
        _, _, g, _ = pair_gaps(X, model.particles.radii) if X.shape[0] > 1 else (0, 0, np.array([np.inf]), 0)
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
