"""Staggered (segregated) magneto-elastic solve: a COMSOL-like fully coupled FEM reference.

What it is
----------
For each field value of a sweep (load control, in the order given) the coupled problem is
solved by a *segregated* fixed-point iteration, as COMSOL's segregated solver does with a
"Solid Mechanics" + "Magnetic Fields, No Currents" model:

1. particle positions X_k = X(q_k) (the current, deformed configuration);
2. magnetostatics at X_k: :func:`magflex.magnetics.solve` with the load's ``method`` and
   ``options`` (``method="fem"``: NGSolve, total scalar potential in an air box that is
   meshed afresh around the spheres at X_k, nonlinear B-H by Newton, forces and torques
   by Maxwell stress; any other method or a ``force_law`` works the same way);
3. mechanics with these forces and torques held fixed (dead loads): Newton on
   f_int(q) = generalized_load(q, F, T), warm-started at q_k (each step one
   ``model.internal`` call: for :class:`~magflex.mechanics.fem.FEMMechanics` a finite-strain
   hyperelastic FEM solve condensed on the rigid particles) -> q~_k;
4. convergence test on the change of the particle positions (below); otherwise relax,
   q_{k+1} = q_k + omega_k (q~_k - q_k), and repeat.

Convergence test (relative, on positions): with X0 the reference centres,

    change_k = max_i |X_i(q~_k) - X_i(q_k)| / max(max_i |X_i(q~_k) - X0_i|, atol)

and the field value is converged when change_k <= ``rtol``: the positions the magnetics
saw and the positions the mechanics returned differ by less than ``rtol`` of the largest
particle displacement (``atol``, default 1e-6 R, keeps the test meaningful at B = 0).
The reported state is q~_k, in mechanical equilibrium with the forces at X(q_k).

Relaxation: ``"aitken"`` (default; Irons-Tuck / Kuettler-Wall dynamic relaxation,
omega_k = -omega_{k-1} r_{k-1}.(r_k - r_{k-1}) / |r_k - r_{k-1}|^2 on the residual
r = q~ - q scaled by the particle radius (rotations in rad), first omega = ``omega``,
clipped to [0.05, ``omega_max``]), ``"fixed"`` (constant ``omega``) or ``"none"`` (omega = 1).
Predictor of the first iterate at a new field: ``"secant"`` (default) extrapolates the last
two converged states linearly in B^2 (F ~ B^2 below saturation; the reference state counts
as B = 0), ``"previous"`` starts from the last converged state.  Every update is shortened
so that no surface gap shrinks by more than half in one step.

Why this is equivalent to meshing the deformed air
--------------------------------------------------
The silicone matrix is non-magnetic (relative permeability 1), so in the deformed
configuration air and matrix are one magnetic medium: the magnetic problem on COMSOL's
deformed mesh (air + deformed solid + particles) only sees where the iron is.  The
particles are rigid spheres of isotropic material, so that is their current centres (a
rotation of a sphere changes nothing).  A magnetostatics solve with air meshed around the
spheres at X(q) is therefore exactly the magnetics of the deformed configuration, and
the magnetic forces (Maxwell stress on each sphere) are the loads that COMSOL transfers
to the solid.  Here the air is remeshed at every iteration instead of being moved with
the solid (COMSOL's Moving Mesh / ALE): both discretise the same problem; remeshing keeps
the elements near the spheres well shaped however far they move, but makes the force a
slightly noisy function of the positions (the noise is of the size of the FEM force error).

Limits
------
* Load control: the iteration follows a stable equilibrium and cannot pass a limit point
  (pull-in / snap-through).  Its linear contraction rate is the spectral radius of
  K_mech^-1 K_mag (magnetic over mechanical stiffness), which tends to 1 at a fold;
  Aitken relaxation restores convergence close to it, but beyond the fold there is no
  nearby equilibrium: the field value is reported unconverged (gaps below ``gap_floor``
  or ``max_iter`` reached) and the sweep stops there (the states of the fields already
  solved and the last good state are returned).  Use :func:`magflex.coupled.trace`
  (pseudo-arclength continuation) for paths through folds.
* The magnetic forces enter each mechanics solve as dead loads (no magnetic stiffness):
  many more magnetic solves than a monolithic Newton; that is the price of a segregated
  reference, not an error.  With a remeshing FEM the attainable ``rtol`` is limited by the
  mesh noise of the forces (about their discretisation error times the ratio of
  displacement to gap).
* No contact model: surface gaps must stay above ``gap_floor``.  The mechanics model's
  own limits (e.g. the 3D FEM's minimum gap, the matrix stability range, reported as
  ``check`` events) apply.
* Uniform fields only (the load's direction, magnitude B per sweep value).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import MagflexInputError, OverlapError
from ..fields import UniformField
from ..validate import fail

RELAXATIONS = ("aitken", "fixed", "none")
PREDICTORS = ("secant", "previous")
OMEGA_MIN = 0.05


@dataclass
class StaggeredState:
    """The coupled state at one field value of a staggered sweep (SI units)."""

    B: float                  # T
    q: np.ndarray             # model DOFs (last mechanics response q~)
    positions: np.ndarray     # (N, 3) m, X(q)
    forces: np.ndarray        # (N, 3) N, magnetic forces at the last magnetics positions
    torques: np.ndarray       # (N, 3) N m, sphere torques there
    converged: bool
    iterations: int           # staggered iterations (= magnetic solves at this field)
    change: float             # last relative position change (the convergence measure)
    min_gap: float            # m
    history: list = field(default_factory=list)      # per iteration: (change, omega)
    observables: dict = field(default_factory=dict)  # model.observables(q)
    events: list = field(default_factory=list)       # model.check(q) events
    message: str = ""
    magnetic_info: dict = field(default_factory=dict)  # last magnetic solve: ndof, time, ...


@dataclass
class StaggeredSweep:
    """Result of :func:`staggered`: one :class:`StaggeredState` per attempted field."""

    states: list
    converged: bool           # every requested field converged
    message: str
    B_requested: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def B(self):
        return np.array([s.B for s in self.states])

    @property
    def iterations(self):
        return [s.iterations for s in self.states]

    @property
    def converged_flags(self):
        return [s.converged for s in self.states]

    def table(self):
        rows = []
        for s in self.states:
            row = {"B_T": s.B, "converged": s.converged, "iterations": s.iterations,
                   "change": s.change, "min_gap_m": s.min_gap}
            row.update(s.observables)
            rows.append(row)
        return rows


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------
def _check(model, load, B_values, rtol, atol, max_iter, relaxation, omega, omega_max, predictor,
           gap_floor, mech_max_iter):
    for attr in ("internal", "particle_positions", "particle_jacobian", "generalized_load", "q0", "n"):
        if not hasattr(model, attr):
            fail("model", "a magflex mechanics model (internal, particle_positions, "
                 "particle_jacobian, generalized_load, q0, n)", type(model).__name__)
    for attr in ("particles", "direction", "method", "options", "force_law"):
        if not hasattr(load, attr):
            fail("load", "a magflex.coupled.MagneticLoad", type(load).__name__)
    X0 = np.asarray(model.particle_positions(model.q0), float)
    Xl = np.asarray(load.particles.positions, float)
    if X0.shape != Xl.shape:
        fail("load.particles", f"the model's {X0.shape[0]} particles", f"{Xl.shape[0]} particles")
    R = np.asarray(load.particles.radii, float)
    if not np.allclose(X0, Xl, rtol=0, atol=1e-9 * float(R.max())):
        fail("load.particles", "the model's particles at the reference positions",
             "different centres")
    try:
        B = np.asarray(B_values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        fail("B_values", "a sequence of field magnitudes in T", B_values)
    if B.size == 0 or not np.all(np.isfinite(B)) or np.any(B < 0):
        fail("B_values", "a non-empty sequence of finite field magnitudes >= 0 (T)", B_values)
    if not (isinstance(rtol, (int, float)) and not isinstance(rtol, bool) and 0 < rtol < 1):
        fail("rtol", "a relative tolerance in (0, 1)", rtol)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        fail("max_iter", "a positive integer", max_iter)
    if isinstance(mech_max_iter, bool) or not isinstance(mech_max_iter, (int, np.integer)) \
            or mech_max_iter < 1:
        fail("mech_max_iter", "a positive integer", mech_max_iter)
    if relaxation not in RELAXATIONS:
        fail("relaxation", f"one of {', '.join(repr(r) for r in RELAXATIONS)}", relaxation)
    if predictor not in PREDICTORS:
        fail("predictor", f"one of {', '.join(repr(p) for p in PREDICTORS)}", predictor)
    if not (isinstance(omega, (int, float)) and np.isfinite(omega) and 0 < omega <= 2):
        fail("omega", "a relaxation factor in (0, 2]", omega)
    if not (isinstance(omega_max, (int, float)) and np.isfinite(omega_max) and omega_max >= 1):
        fail("omega_max", "a number >= 1 (upper bound of the Aitken factor)", omega_max)
    from ..design.particles import parse_gap

    Rmin = float(R.min())
    floor = parse_gap(gap_floor, Rmin) if isinstance(gap_floor, str) else float(gap_floor)
    atol_si = parse_gap(atol, Rmin) if isinstance(atol, str) else float(atol)
    if not (np.isfinite(atol_si) and atol_si > 0):
        fail("atol", "a positive length (m, '0.1 um' or '1e-6 R')", atol)
    if not (np.isfinite(floor) and floor >= 0):
        fail("gap_floor", "a non-negative length or 'x R'", gap_floor)
    return B, X0, R, floor, atol_si


def _min_gap(X, R):
    if X.shape[0] < 2:
        return math.inf
    i, j = np.triu_indices(X.shape[0], 1)
    return float(np.min(np.linalg.norm(X[i] - X[j], axis=1) - R[i] - R[j]))


def _gaps(X, R):
    i, j = np.triu_indices(X.shape[0], 1)
    return np.linalg.norm(X[i] - X[j], axis=1) - R[i] - R[j]


# ---------------------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------------------
def staggered(model, load, B_values, rtol=1e-3, atol="1e-6 R", max_iter=40, relaxation="aitken",
              omega=1.0, omega_max=10.0, predictor="secant", gap_floor="0.05 R",
              mech_max_iter=20, callback=None):
    """Segregated magneto-elastic sweep over ``B_values`` (T); see the module docstring.

    ``model``: a mechanics model (e.g. :class:`~magflex.mechanics.fem.FEMMechanics`).
    ``load``: a :class:`~magflex.coupled.MagneticLoad` (its ``method``/``options`` are passed
    to :func:`magflex.magnetics.solve` at every iteration, or its ``force_law`` is called).
    ``rtol``/``atol``: convergence test on the particle positions (module docstring).
    ``callback(state)`` is called after every field value.
    Returns :class:`StaggeredSweep`; a field value that does not converge is reported
    (``converged=False`` with its last good state and the reason) and ends the sweep.
    """
    B_all, X0, R, floor, atol_si = _check(model, load, B_values, rtol, atol, max_iter, relaxation,
                                          omega, omega_max, predictor, gap_floor, mech_max_iter)
    t_start = time.perf_counter()
    n = model.n
    Rmin = float(R.min())
    P = np.asarray(model.particle_jacobian(model.q0), float)
    trans = np.any(P != 0, axis=0)            # DOFs that move centres (lengths)
    scale = np.where(trans, Rmin, 1.0)        # scaled DOFs: R for lengths, rad for rotations
    stats = {"magnetic_solves": 0, "magnetic_time_s": 0.0, "mechanics_calls": 0,
             "mechanics_time_s": 0.0, "mechanics_newton": 0}

    def magnetics(X, B):
        """(F, T, ok, message, info) at centres X in B * direction."""
        t = time.perf_counter()
        N = X.shape[0]
        if B == 0.0:
            z = np.zeros((N, 3))
            return z, z.copy(), True, "zero field", {}
        stats["magnetic_solves"] += 1
        try:
            if load.force_law is not None:
                F, T, _ = load.force_law(X, B)
                F = np.asarray(F, float).reshape(N, 3)
                T = np.zeros((N, 3)) if T is None else np.asarray(T, float).reshape(N, 3)
                ok, msg, info = True, "force law", {}
            else:
                from ..magnetics import solve

                r = solve(load.particles.moved(X), UniformField(B=B, direction=load.direction),
                          method=load.method, **load.options)
                F, T, ok, msg = r.forces, r.sphere_torques, bool(r.converged), r.message
                info = {k: r.info[k] for k in ("ndof", "n_elements", "time_s", "order", "maxh")
                        if k in r.info}
                info["degree"] = r.degree
        finally:
            stats["magnetic_time_s"] += time.perf_counter() - t
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(T))):
            ok, msg = False, "the magnetic solve returned non-finite forces"
        return F, T, ok, msg, info

    def internal(q):
        t = time.perf_counter()
        try:
            return model.internal(q)
        finally:
            stats["mechanics_calls"] += 1
            stats["mechanics_time_s"] += time.perf_counter() - t

    def shorten(q, dq):
        """Largest fraction (1, 1/2, ...) of dq that keeps every gap above half its value."""
        if X0.shape[0] < 2:
            return dq
        g0 = _gaps(model.particle_positions(q), R)
        lam = 1.0
        for _ in range(30):
            if np.all(_gaps(model.particle_positions(q + lam * dq), R) > 0.5 * g0):
                return lam * dq
            lam *= 0.5
        return lam * dq

    pull_in = ("pull-in (no equilibrium nearby under load control: the dead-load mechanics "
               "state closes a gap below gap_floor {:.4g} R)")

    def mechanics(q, F, T):
        """Newton on f_int(q) = generalized_load(q, F, T) from q.  (q~, iterations, ok, msg).

        Converged when the scaled step is below 1e-2 rtol of the particle displacement
        (at least 1e-9 R, the FEM's own Newton floor), or, in the quadratic range, when
        the predicted next step (step^3 / prev^2) is: the updated q is then accepted
        without another (expensive) evaluation."""
        prev, step, cut = None, math.inf, 0
        for it in range(1, mech_max_iter + 1):
            f, K = internal(q)
            g = f - model.generalized_load(q, F, T)
            try:
                dq = np.linalg.solve(K, -g)
            except np.linalg.LinAlgError:
                return q, it, False, "singular mechanical tangent"
            if not np.all(np.isfinite(dq)):
                return q, it, False, "non-finite mechanics Newton step"
            full = dq
            dq = shorten(q, dq)
            q = q + dq
            stats["mechanics_newton"] += 1
            cut = cut + 1 if np.any(dq != full) else 0
            if _min_gap(model.particle_positions(q), R) < floor or cut >= 3:
                return q, it, False, pull_in.format(floor / Rmin)
            step = float(np.max(np.abs(dq / scale))) if n else 0.0
            disp = max(float(np.max(np.linalg.norm(model.particle_positions(q) - X0, axis=1))),
                       atol_si)
            tol = max(1e-2 * rtol * disp / Rmin, 1e-9)
            if step <= tol or (prev is not None and step < 1e-2 * prev
                               and step ** 3 / prev ** 2 <= tol):
                return q, it, True, ""
            prev = step
        return q, mech_max_iter, False, (f"mechanics Newton did not converge in {mech_max_iter} "
                                        f"iterations (last step {step:.3g} R)")

    def rel_change(Xa, Xb):
        disp = float(np.max(np.linalg.norm(Xb - X0, axis=1)))
        return float(np.max(np.linalg.norm(Xb - Xa, axis=1))) / max(disp, atol_si)

    done = []          # (B, q) of converged states: predictor data
    states = []
    ok_all, message = True, ""
    q_start = np.asarray(model.q0, float).copy()
    for jB, B in enumerate(B_all):
        B = float(B)
        # predictor ------------------------------------------------------------------
        q = q_start.copy()
        if predictor == "secant":
            hist = [(0.0, np.asarray(model.q0, float))] + done if not done or done[0][0] > 0 else done
            if len(hist) >= 2 and hist[-1][0] != hist[-2][0]:
                (Ba, qa), (Bb, qb) = hist[-2], hist[-1]
                s = (B ** 2 - Bb ** 2) / (Bb ** 2 - Ba ** 2)
                q = q + shorten(q, s * (qb - qa))
        history = []
        last_good = None   # (q~, F, T, change, info) of the last completed iteration
        conv, reason = False, ""
        w0 = float(omega) if relaxation != "none" else 1.0
        r_prev, w = None, w0
        minfo = {}
        # on a failure at an extrapolated (predictor) or over-relaxed iterate, restart once
        # or twice from a known state: the last mechanics response (or the previous field)
        fallback, retries = q_start.copy(), 0
        extrapolated = predictor == "secant" and np.any(q != q_start)
        for k in range(1, max_iter + 1):
            X = model.particle_positions(q)
            g = _min_gap(X, R)
            failure = None
            if g < floor:
                failure = pull_in.format(floor / Rmin)
            else:
                try:
                    F, T, okm, msgm, minfo = magnetics(X, B)
                    if not okm:
                        failure = f"magnetic solve did not converge: {msgm}"
                except OverlapError as exc:
                    failure = f"magnetic solve failed: {exc}"
                except MagflexInputError:
                    raise   # bad options etc.: an input error, not a convergence event
                except Exception as exc:  # noqa: BLE001  (meshing / solver breakdown: report)
                    failure = f"magnetic solve failed: {type(exc).__name__}: {exc}"
            if failure is None:
                try:
                    qt, _, okk, msgk = mechanics(q, F, T)
                except (RuntimeError, np.linalg.LinAlgError, OverlapError,
                        MagflexInputError) as exc:
                    okk, msgk, qt = False, f"mechanics failed: {exc}", q
                if not okk:
                    failure = msgk
            if failure is not None:
                moved = np.any(q != fallback)
                if retries < 2 and moved and (extrapolated or relaxation != "none"):
                    retries += 1
                    history.append((math.nan, w))
                    q, r_prev, w, extrapolated = fallback.copy(), None, w0, False
                    continue
                reason = failure
                break
            Xt = model.particle_positions(qt)
            change = rel_change(X, Xt)
            last_good = (qt, F, T, change, minfo)
            r = (qt - q) / scale
            if relaxation == "aitken" and r_prev is not None:
                dr = r - r_prev
                den = float(dr @ dr)
                if den > 0:
                    w = float(np.clip(-w * float(r_prev @ dr) / den, OMEGA_MIN, omega_max))
            history.append((change, w))
            if change <= rtol:
                conv = True
                break
            r_prev = r
            fallback = qt.copy()
            q = q + shorten(q, w * r * scale)
        else:
            reason = (f"no convergence in max_iter = {max_iter} iterations (last relative "
                      f"position change {last_good[3] if last_good else math.nan:.3g} > rtol "
                      f"{rtol:g})")
        # the state --------------------------------------------------------------------
        if last_good is None:   # nothing completed at this field: the previous state
            qs = q_start
            Xs = model.particle_positions(qs)
            F = T = np.full(X0.shape, np.nan)
            change = math.nan
        else:
            qs, F, T, change, minfo = last_good
            Xs = model.particle_positions(qs)
        obs, events = {}, []
        t_obs = time.perf_counter()
        try:
            obs = dict(model.observables(qs))
            events = [dict(e, B=B) for e in model.check(qs)]
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            events.append({"kind": "observables_failed", "B": B, "message": str(exc)})
        stats["mechanics_time_s"] += time.perf_counter() - t_obs
        msg = (f"converged in {len(history)} iterations (relative position change "
               f"{change:.2e} <= {rtol:g})" + (f", {retries} restart(s)" if retries else "")
               if conv else
               f"not converged at B = {B:.6g} T: {reason}; reported: the last good state")
        st = StaggeredState(B=B, q=np.array(qs, float), positions=np.array(Xs), forces=np.array(F),
                            torques=np.array(T), converged=conv, iterations=len(history),
                            change=float(change), min_gap=_min_gap(Xs, R), history=history,
                            observables=obs, events=events, message=msg, magnetic_info=dict(minfo))
        states.append(st)
        if callback is not None:
            callback(st)
        if not conv:
            ok_all = False
            rest = B_all[jB + 1:]
            message = msg + (f"; fields not attempted: {np.array2string(rest, precision=4)} T"
                             if rest.size else "")
            break
        done.append((B, np.array(qs, float)))
        q_start = np.array(qs, float)
    if ok_all:
        message = (f"{len(states)} field values converged in "
                   f"{sum(s.iterations for s in states)} staggered iterations")
    run_info = dict(stats, time_s=time.perf_counter() - t_start, rtol=rtol, atol_m=atol_si,
                    relaxation=relaxation, predictor=predictor, method=load.method,
                    options=dict(load.options), gap_floor_m=floor)
    return StaggeredSweep(states=states, converged=ok_all, message=message, B_requested=B_all,
                          info=run_info)


__all__ = ["staggered", "StaggeredSweep", "StaggeredState", "RELAXATIONS", "PREDICTORS"]
