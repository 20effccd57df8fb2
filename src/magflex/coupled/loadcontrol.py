"""Load control at the requested fields from a traced path: the loading and unloading
states a quasi-static experiment would see, with snaps settled by pseudo-transient
continuation into the stable state they fall into, and the hysteresis between them."""
from __future__ import annotations

import numpy as np

from ..geometry import pair_gaps
from .path import PathPoint
from .system import (EXPECTED_FAILURES, _converged, _correct_at_B, _limit, _n_negative,
                     _net_load, _no_jump, _small_step)

UNBALANCED = 1e-3   # relative net force or torque on a free body reported as unbalanced_load

NO_STABLE = ("no stable equilibrium reached under load control from the previous state "
             "(Newton, then settling by pseudo-transient continuation); e.g. the matrix is "
             "in its law's unstable range")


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


def _settle(sysm, q, B, tol, max_newton, max_iter=150):
    """The stable equilibrium at field B that the state q falls into under load control.

    Pseudo-transient continuation (implicit gradient flow): (G_q + sigma D) dq = -G with D
    the diagonal of |G_q| and sigma from switched evolution relaxation (sigma_k+1 =
    sigma_k |G_k| / |G_k-1|, raised until G_q + sigma D is positive definite, so every step
    goes downhill), ending in Newton as sigma -> 0.  Started from a state that is no longer
    an equilibrium (past a fold) it follows the snap; from an unstable equilibrium it is
    first pushed along the most unstable mode (0.02 R, downhill).  Gaps may shrink by at
    most half per step.  Gives up after ``max_iter`` steps, or when in 20 steps the residual
    has not halved and no particle has travelled 0.05 R.  Returns (q, ev, iterations, converged); ``ev`` has a fresh
    Jacobian.
    """
    model = sysm.model
    ell = float(np.min(sysm.R))
    sigma, res_prev, its = 1.0, None, 0
    for kick in range(4):
        ev = sysm.evaluate(q, B, field_derivative=False)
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
        hist, track = [], []
        for k in range(max_iter):
            its += 1
            # a fresh magnetic stiffness every 5th step, the frozen one in between (one
            # evaluation per step either way)
            refresh = frozen is None or k % 5 == 0
            ev = sysm.evaluate(q, B, frozen=None if refresh else frozen, field_derivative=False)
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
            track.append(ev["X"].copy())
            if (len(hist) > 25 and min(hist[-20:]) > 0.5 * min(hist[:-20])
                    and float(np.max(np.abs(track[-1] - track[-21]))) < 0.05 * ell):
                # no progress in 20 iterations -- the residual has not halved and the
                # particles have not travelled (a snap into contact travels for many steps
                # at a roughly constant imbalance): no stable state this way (e.g. a collapse)
                return q, sysm.evaluate(q, B, field_derivative=False), its, False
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
            return q, sysm.evaluate(q, B, field_derivative=False), its, False
        q, ev, n_its, _, conv = _correct_at_B(sysm, q, B, tol, max_newton, ev)
        its += n_its
        if not conv:
            return q, ev, its, False
        ev = sysm.evaluate(q, B, field_derivative=False)
        if _n_negative(ev["Gq"]) == 0:
            return q, ev, its, True
    return q, ev, its, False


def _load_controlled(points, sysm, targets, tol, max_newton, scales, journal=None, resume=None):
    """Loading and unloading under load control at the ``targets``.

    Loading: on the initial stable segment of the traced path (from B = 0 up to where the
    path first loses stability) each target is corrected from the Hermite interpolant of
    the traced states.  Beyond it (after a snap) and on unloading (from the loading state
    at the largest target downwards) each target starts from the previous target's state
    (secant predictor in B); if that does not converge to a stable state, the system snaps
    there: :func:`_settle` finds the stable state it falls into (event ``snap``).  Every
    reported state's stability is computed for it (a fresh Jacobian with the magnetic
    stiffness at that state); a target where no stable equilibrium is found reports the
    last good state with ``no_convergence``; a state whose magnetic solve did not converge
    is flagged (``magnetics_not_converged``).  ``journal.step(record)`` receives every
    reported state as it is computed; ``resume`` (those records read back) replays them.
    """
    model, load = sysm.model, sysm.load
    stateful = hasattr(load, "state")
    seg = []
    for p in points:
        if not p.stable or (seg and p.B < seg[-1].B):
            break
        seg.append(p)

    def on_segment(Bt):
        """(Hermite predictor q, nearest traced Jacobian, (a, b, u)) on the stable segment."""
        for a, b in zip(seg[:-1], seg[1:]):
            if a.B - 1e-15 <= Bt <= b.B + 1e-15:
                if b.B == a.B:
                    return a.q.copy(), ensure_ev(a), (a, a, 0.0)
                q, u = _hermite_at_B(a, b, Bt, scales)
                ensure_ev(a), ensure_ev(b)
                return q, (a._ev if u < 0.5 else b._ev), (a, b, u)
        return None, None, None

    def ensure_ev(p):
        """The Jacobian of a state read back from a journal, evaluated as it was."""
        if getattr(p, "_ev", None) is None:
            saved = load.state() if stateful else None
            if stateful:
                load.set_state(p._load_ev)
            p._ev = sysm.evaluate(p.q, p.B, field_derivative=False)
            if stateful:
                load.set_state(saved)
        return p._ev

    def state(q, ev, Bt, its, res, conv, events):
        X = ev["X"]
        g = pair_gaps(X, sysm.R)[2] if X.shape[0] > 1 else np.array([np.inf])
        obs, stable = None, False
        if conv and not ev.get("mag", {}).get("converged", True):
            conv = False
            events.append({"kind": "magnetics_not_converged", "B": float(Bt),
                           "message": ev["mag"].get("message", "")})
        if conv:
            try:
                events.extend(dict(e, B=float(Bt)) for e in model.check(q))
                obs = dict(model.observables(q))
                stable = _n_negative(ev["Gq"]) == 0
            except EXPECTED_FAILURES:
                conv = False
        if ev.get("contact"):
            events.append({"kind": "contact", "B": float(Bt)})
        if conv and getattr(model, "bc", None) == "free" and X.shape[0] > 1:
            fn, tn = _net_load(X, ev["F"], ev.get("T"))
            if max(fn, tn) > UNBALANCED:
                events.append({"kind": "unbalanced_load", "B": float(Bt), "net_force": fn,
                               "net_torque": tn, "message": "a free body has no static "
                               "equilibrium under a net magnetic load: the held point reacts it"})
        pt = PathPoint(B=float(Bt), q=q, positions=np.array(X).copy(),
                       forces=np.array(ev["F"]).copy(), stable=stable, min_gap=float(np.min(g)),
                       iterations=its, residual=res, converged=conv, events=events,
                       observables=obs)
        pt._ev, pt._load_ev = ev, ev.get("load_state")
        return pt

    folds = [e for p in points for e in p.events if e["kind"] == "limit_point"]

    def traced_landing(prev, Bt):
        """The stable states at Bt on the traced stable segments other than prev's own
        branch (a snap lands on one of them), nearest to prev first."""
        found = []
        for a, b in zip(points[:-1], points[1:]):
            if not (a.stable and b.stable) or not (min(a.B, b.B) - 1e-15 <= Bt <= max(a.B, b.B) + 1e-15):
                continue
            q0 = a.q.copy() if a.B == b.B else _hermite_at_B(a, b, Bt, scales)[0]
            if _no_jump(model, prev.q, q0, 0.2 * sysm.R):
                continue                                   # prev's own branch
            try:
                q, ev, its, res, conv = _correct_at_B(sysm, q0, float(Bt), tol, max_newton, ensure_ev(a))
            except EXPECTED_FAILURES:
                continue
            if conv:
                q, ev = _polish(sysm, q, float(Bt))
                if _n_negative(ev["Gq"]) == 0:
                    dist = float(np.max(np.abs(model.particle_positions(q) - prev.positions)))
                    found.append((dist, q, ev, its))
        found.sort(key=lambda f: f[0])
        return found

    def settle(prev, Bt):
        """The stable state the system snaps into at Bt: the stable state at Bt on another
        traced stable branch when there is exactly one; else pseudo-transient continuation
        from prev, and where that does not reach a stable state, the nearest traced one."""
        landing = traced_landing(prev, Bt)
        if len(landing) == 1:
            _, q, ev, its = landing[0]
            return q, ev, its, True
        try:
            q, ev, its, conv = _settle(sysm, prev.q.copy(), float(Bt), tol, max_newton)
        except EXPECTED_FAILURES:
            # e.g. the FEM matrix finds no equilibrium of its own on the way (collapse)
            X = prev.positions
            q, ev, its, conv = prev.q.copy(), {"G": np.full(model.n, np.nan), "X": X, "contact": False,
                                               "F": np.full_like(X, np.nan),
                                               "mag": {"converged": True}}, 0, False
        if conv:
            return q, ev, its, conv
        if landing:
            _, q, ev, its2 = landing[0]
            return q, ev, its + its2, True
        return q, ev, its, conv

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
            q, ev, its, res, conv = _correct_at_B(sysm, start, float(Bt), tol, max_newton,
                                                  ensure_ev(prev))
            if conv:
                q, ev = _polish(sysm, q, float(Bt))
                if _n_negative(ev["Gq"]) == 0 and _no_jump(model, prev.q, q, sysm.R):
                    return q, ev, its, res, True, events
        q, ev, its, conv = settle(prev, Bt)
        res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
        events.append({"kind": "snap", "B": float(Bt), "from_B": float(prev.B)})
        return q, ev, its, res, conv, events

    replay = list(resume or [])

    def record(branch, pt):
        if journal is not None:
            journal.step({"branch": branch, "point": pt.to_dict(), "load_ev": pt._load_ev,
                          "load_end": load.state() if stateful else None})

    def replayed(branch):
        """The next journaled state of ``branch`` (or None: compute it)."""
        if not replay or replay[0]["branch"] != branch:
            return None
        rec = replay.pop(0)
        pt = PathPoint.from_dict(rec["point"])
        pt._ev, pt._load_ev = None, rec["load_ev"]
        if stateful and not replay:
            load.set_state(rec["load_end"])      # where the interrupted run stood
        return pt

    loading = []
    for Bt in targets:
        pt = replayed("loading")
        if pt is None:
            q, ev_near, bracket = on_segment(Bt)
            if q is not None:
                # on the traced stable segment: Newton from the Hermite interpolant converges
                # in one or two steps; then the state's own stability
                q, ev, its, res, conv = _correct_at_B(sysm, q, float(Bt), tol, max_newton, ev_near)
                if conv:
                    q, ev = _on_segment_state(sysm, q, float(Bt), ev, ev_near, *bracket)
                pt = state(q, ev, Bt, its, res, conv, [])
            elif loading and loading[-1].converged:
                q, ev, its, res, conv, events = step(loading[-2] if len(loading) > 1 else None,
                                                      loading[-1], Bt)
                pt = state(q, ev, Bt, its, res, conv, events)
            if pt is None or not pt.converged:
                near = next((p for p in loading[::-1] if p.converged), seg[-1])
                pt = _failed_at(near, Bt, [] if pt is None else
                                [e for e in pt.events if e["kind"] != "contact"])
            record("loading", pt)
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
        pt = replayed("unloading")
        if pt is None:
            if not prev.converged:
                pt = _failed_at(prev, Bt, [])
            else:
                q, ev, its, res, conv, events = step(unloading[-2] if len(unloading) > 1 else None,
                                                      prev, Bt)
                pt = state(q, ev, Bt, its, res, conv, events)
                if not pt.converged:
                    pt = _failed_at(prev, Bt, events)
            record("unloading", pt)
        unloading.append(pt)
    return loading, unloading[::-1] + loading[kl + 1:]


def _polish(sysm, q, B):
    """A converged load-controlled state made independent of the iteration that found it,
    with a stability flag computed for it: the fresh Jacobian (with the magnetic stiffness
    at q), one Newton step with it (quadratic: the error, within the tolerance before,
    becomes its square), and the evaluation at the new state (its mechanical tangent is
    fresh, the magnetic stiffness that of q, a step ~ tolerance away).  Two runs that
    reached the state by different iterations (e.g. a resumed one) then agree to round-off
    instead of to the tolerance."""
    ev = sysm.evaluate(q, B, field_derivative=False)
    try:
        dq = np.linalg.solve(ev["Gq"], -ev["G"])
    except np.linalg.LinAlgError:
        return q, ev
    if not np.all(np.isfinite(dq)) or float(np.max(np.abs(dq))) <= 1e-14 * max(float(np.max(np.abs(q))), 1e-300):
        return q, ev
    try:
        ev2 = sysm.evaluate(q + dq, B, frozen=ev, field_derivative=False)
    except EXPECTED_FAILURES:
        return q, ev
    if np.linalg.norm(ev2["G"]) <= np.linalg.norm(ev["G"]):
        return q + dq, ev2
    return q, ev


def _on_segment_state(sysm, q, B, ev, near, a, b, u):
    """Stability of a converged state between the traced stable states a and b (at the
    fraction u of the segment), without another magnetic stiffness solve where it is not
    needed.  ``ev`` is the corrector's evaluation at q: its mechanical tangent is exact, its
    magnetic stiffness that of a nearby traced state (``near``, or a refreshed one); here it is replaced (algebraically:
    Gq does not need a new evaluation) by the one interpolated between a's and b's.  The
    state is stable when the smallest eigenvalue of that Jacobian's symmetric part is at
    least half the smaller of the two traced states' own (nothing on the segment approaches
    an instability); otherwise the exact magnetic stiffness at the state decides
    (:func:`_polish`).  Returns (q, ev) with the Jacobian used."""
    ea, eb = a._ev, b._ev
    KF = (1 - u) * ea["KF"] + u * eb["KF"]
    P = sysm.model.particle_jacobian(q)
    ev = dict(ev, KF=KF, Gq=ev["Gq"] + P.T @ (ev["KF"] - KF) @ P)

    def lam_min(e):
        return float(np.linalg.eigvalsh(0.5 * (e["Gq"] + e["Gq"].T))[0])

    ends = min(lam_min(ea), lam_min(eb))
    if ends > 0 and lam_min(ev) >= 0.5 * ends:
        return q, ev
    return _polish(sysm, q, B)


def _failed_at(last, Bt, events):
    """The report for a field Bt where no stable equilibrium was found: the last good
    state ``last``, flagged (``converged=False``, ``no_convergence`` with the reason)."""
    pt = PathPoint(B=float(Bt), q=last.q.copy(), positions=last.positions.copy(),
                   forces=last.forces.copy(), stable=last.stable, min_gap=last.min_gap,
                   converged=False, observables=dict(last.observables),
                   events=list(events) + [{"kind": "no_convergence", "B": float(Bt),
                                           "reported_state_B": last.B, "reason": NO_STABLE}])
    pt._ev, pt._load_ev = getattr(last, "_ev", None), getattr(last, "_load_ev", None)
    return pt


def _hysteresis(events):
    """(release field, pull-in field) of the first fold pair: the loading path snaps at
    the maximum, the unloading path at the following minimum."""
    folds = [e for e in events if e["kind"] == "limit_point"]
    for a, b in zip(folds[:-1], folds[1:]):
        if a["direction"] == "max" and b["direction"] == "min" and b["B"] < a["B"]:
            return (float(b["B"]), float(a["B"]))
    return None
