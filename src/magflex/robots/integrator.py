"""Implicit, adaptive time integration of mechanical systems described by mass points.

A *system* has n generalized coordinates z and P mass points with world positions X_k(z)
(P, d) and Jacobians J_k = dX_k/dz (P, d, n).  Its equations of motion are d'Alembert's
principle over the points,

    sum_k J_k^T (M_k A_k - f_k(V_k)) - Q(t, z) + C_g zdot = 0,

with M_k the point's mass tensor (its mass, plus an added mass of the fluid), V_k and A_k
the point's world velocity and acceleration, f_k velocity-dependent point forces (drag,
floor friction), Q the generalized forces that depend on the configuration (elasticity,
magnetism, contact) and C_g a generalized damping (viscoelasticity).  Points with no mass
and no drag make the system a DAE of index 1 (their coordinates follow the static
balance), which the method handles as it is.

Method.  Variable-step BDF2 (BDF1 on the first step and after every breakpoint of the
forcing) applied to the *world* trajectories of the points: V_k = D[X_k], A_k = D[V_k],
zdot = D[z], with D the variable-coefficient BDF derivative over the accepted history.  The
inertia of a point is then exact Newton-Euler in any parametrisation (no Coriolis terms to
derive).  BDF2 is A-stable and L-stable, so the stiff elastic modes (10^2-10^4 Hz beside
field cycles of seconds) cost nothing but are damped (by a factor ~(omega h)^-2 per step for
omega h >> 1); the error control keeps the resolved motion accurate.  Newton on z each
step with the matrix

    sum_k (alpha/h)^2 J_k^T M_k J_k - dQ/dz + (alpha/h) (C_g - sum_k J_k^T df_k/dV J_k),

reused across iterations while it contracts (a fresh one otherwise).

Error control: the predictor z_p = z_n + h zdot_n + h^2/2 zddot_n (Taylor, from the history;
Newton itself starts from z_n + h zdot_n, see ``_attempt``) and the corrector are both
second order; their difference estimates the local error,
err = (4/7) |z - z_p| (constant-step error constants of BDF2, -2/9 h^3 z''', and of the
predictor, 1/6 h^3 z'''), measured per coordinate against ``atol`` (array or scalar, in
the coordinates' units) + ``rtol`` |z|.  Accepted when the max-norm is <= 1; the next step
h (0.9 err^(-1/3)) limited to [0.2, 2] x h and to ``h_max``.  A step whose Newton fails is
halved; below ``h_min`` the integration stops with the last good state and the reason.

The system interface (duck typed):

* ``n``, ``dim`` and ``kinematics(z) -> (X (P, d), J (P, d, n))``;
* ``mass_tensors(z) -> (P, d, d)`` kg (lagged: evaluated at the predictor);
* ``begin_step(t, z_pred)`` (optional): a hook to linearise expensive forces about the
  predicted state (the robots' magnetics: one solve per step);
* ``forces(t, z, V, zdot) -> dict`` with ``Q`` (n,), ``dQdz`` (n, n), ``f`` (P, d),
  ``dfdV`` (P, d, d) and optionally ``Cg`` (n, n) and a generalized velocity-dependent
  force ``Qv`` (n,) with ``dQdzdot`` (n, n) (forces between two points: contact friction);
* ``breakpoints(t0, t1)`` (optional): times in (t0, t1] where the forcing is not smooth
  (a square wave's edges): steps end on them and the method restarts at order 1;
* ``events(t, z, V)`` (optional): a list of event dicts for the accepted state;
* ``partial_jacobian = True`` (optional): ``forces`` takes ``jacobian=False`` for the
  iterations that reuse the Newton matrix (then ``dQdz`` and ``Cg`` may be left out: the
  residual alone); with ``jacobian=True`` it may return a lagged ``dQdz`` (of a nearby
  state: modified Newton across steps), with ``jacobian="fresh"`` it must not (asked after
  a slow contraction and after a Newton failure);
* ``point_geometric_stiffness(z, G) -> (n, n)`` (optional): sum_k (dJ_k/dz)^T G_k, the
  geometric term of the point forces G_k = M_k A_k - f_k in the Newton matrix (points whose
  Jacobian depends on z: a turning base);
* ``algebraic() -> (n,) bool`` (optional): the coordinates whose equations are static
  (no point with mass or drag moves them, no damping): left out of the error estimate, as
  DAE codes do (IDA's ``suppressalg``), since they follow the differential ones and jump
  where the forcing does (a field switched on at t = 0);
* ``newton_limit(z, V, dV) -> alpha`` (optional): the fraction in (0, 1] of a Newton update
  (dV the update of the points' velocities) to take, e.g. a friction law's
  transition-aware limit (a limited step is never the last one).
"""
from __future__ import annotations

import time

import numpy as np

from ..errors import MechanicsConvergenceError

ERR_FACTOR = 4.0 / 7.0   # LTE ~ (4/7)(corrector - predictor), constant-step BDF2 + Taylor predictor
SAFETY = 0.9
# Newton iterations per attempt before the step is halved.  Friction-limited updates
# (``newton_limit``) make some iterations short on purpose; 12 was too few for them:
# the calibrated swimmer in Stokes flow on the floor (mu_k = mu_s) failed at a release, where
# nearly every point leaves the stick band at once, its steps halving to 1e-12 s; with 20-40
# it runs through (no Newton failure, 7.5 s for 2 cycles), and in water Newton failures
# fall from 28 to 5 per 2 cycles (ten cycles 47.3 -> 41.4 s)
MAX_NEWTON = 30
NEWTON_TOL = 1e-3        # Newton's step, in units of the error tolerance
# after a breakpoint (order 1 again, the forcing's kink ahead) the step restarts at this
# fraction of the controller's proposal: local, so a run's steps do not depend on its length
# (ten swimmer cycles: 1e-3 49.9 s; 0.25 75.6 s, its first steps fail Newton; the former
# 1e-6 x the run's span 51.5 s)
RESTART = 1e-3


def bdf_weights(h, h_prev):
    """(a0, a1, a2): D y_{n+1} = (a0 y_{n+1} + a1 y_n + a2 y_{n-1}) / h; BDF1 when h_prev is None."""
    if h_prev is None:
        return 1.0, -1.0, 0.0
    w = h / h_prev
    return (1 + 2 * w) / (1 + w), -(1 + w), w * w / (1 + w)


class History:
    """The last two accepted states (t, z, zdot, zddot, X, V) for the BDF formulas."""

    def __init__(self, t, z, zdot, X, V):
        self.t = [t]
        self.z, self.zdot, self.X, self.V = [z], [zdot], [X], [V]
        self.zddot = [np.zeros_like(z)]

    def push(self, t, z, zdot, zddot, X, V):
        for lst, v in ((self.t, t), (self.z, z), (self.zdot, zdot), (self.zddot, zddot), (self.X, X), (self.V, V)):
            lst.append(v)
            del lst[:-2]

    def restart(self):
        """Forget the older state: the next step is BDF1 (after a breakpoint)."""
        for lst in (self.t, self.z, self.zdot, self.zddot, self.X, self.V):
            del lst[:-1]

    @property
    def h_prev(self):
        return self.t[-1] - self.t[-2] if len(self.t) == 2 else None

    def derivative(self, h, y_new, key):
        a0, a1, a2 = bdf_weights(h, self.h_prev)
        seq = getattr(self, key)
        out = a0 * y_new + a1 * seq[-1]
        if len(seq) == 2:
            out = out + a2 * seq[-2]
        return out / h


class Step:
    """One accepted step's record."""
    __slots__ = ("t", "z", "zdot", "X", "V", "newton", "h", "err", "events", "history", "h_next")

    def __init__(self, **kw):
        for k, v in kw.items():
            setattr(self, k, v)


class Result:
    """``steps`` (accepted states), ``converged`` (reached t_end), ``status`` ("finished",
    "failed", "interrupted"), ``message``, counters (steps, rejected, newton, factorizations,
    time_s) and the last good state."""

    def __init__(self, steps, converged, status, message, counters):
        self.steps, self.converged, self.status, self.message = steps, converged, status, message
        self.counters = counters

    @property
    def last(self):
        return self.steps[-1]


def _weighted(err, z, atol, rtol):
    return float(np.max(np.abs(err) / (atol + rtol * np.abs(z))))


def integrate(system, z0, t_span, zdot0=None, rtol=1e-4, atol=1e-8, h0=None, h_max=np.inf,
              h_min=1e-12, on_step=None, max_steps=1_000_000, start=None):
    """Integrate ``system`` (module docstring) from z0 at t_span[0] to t_span[1].

    ``atol`` (scalar or (n,)) in the coordinates' units, ``rtol`` relative; ``h0`` the first
    step (default (t1 - t0) * 1e-4, at most h_max); ``on_step(step)`` is called with every
    accepted :class:`Step` (writers, progress bars; return False to stop: status
    "interrupted"; ``step.history`` is the live :class:`History` and ``step.h_next`` the next
    step size, what a checkpoint needs).  ``start`` = {"history": History, "h": step}
    continues an interrupted integration from its checkpoint (z0, zdot0 are then ignored).
    Returns a :class:`Result`.

    BLAS runs on one thread: the Newton matrices are small (n of a few hundred), where a
    second thread only adds overhead, and beside another job it oversubscribes the cores
    (measured: the gripper's 179 x 179 LU 163 ms with two threads, 0.3 ms with one)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):
        return _integrate(system, z0, t_span, zdot0, rtol, atol, h0, h_max, h_min, on_step,
                          max_steps, start)


def _integrate(system, z0, t_span, zdot0, rtol, atol, h0, h_max, h_min, on_step, max_steps, start):
    """:func:`integrate` (its arguments, positional)."""
    t0, t1 = map(float, t_span)
    h = min(h0 if h0 is not None else (t1 - t0) * 1e-4, h_max)
    if start is None:
        z = np.asarray(z0, float).copy()
        zdot = np.zeros(z.size) if zdot0 is None else np.asarray(zdot0, float).copy()
        X, J = system.kinematics(z)
        V = np.einsum("pdn,n->pd", J, zdot)
        hist = History(t0, z, zdot, X, V)
    else:
        hist, h = start["history"], float(start["h"])
        z, zdot, X, V = hist.z[-1], hist.zdot[-1], hist.X[-1], hist.V[-1]
    n = z.size
    atol = np.broadcast_to(np.asarray(atol, float), (n,))
    err_atol = np.array(atol)
    alg = getattr(system, "algebraic", None)
    if alg is not None:
        err_atol[np.asarray(alg(), bool)] = np.inf    # out of the error estimate (not Newton's)
    first = Step(t=hist.t[-1], z=z, zdot=zdot, X=X, V=V, newton=0, h=0.0, err=0.0,
                 events=_events(system, hist.t[-1], z, V), history=hist, h_next=h)
    steps = [first]
    if on_step is not None:
        on_step(first)
    cnt = {"steps": 0, "rejected": 0, "newton_failures": 0, "newton": 0, "factorizations": 0}
    tic = time.perf_counter()
    bps = list(_breakpoints(system, t0, t1))
    failed = False          # the last attempt's Newton failed: the next starts from a fresh matrix
    status, message = "finished", "reached the end time"
    while hist.t[-1] < t1 * (1 - 1e-15) - 1e-300:
        t = hist.t[-1]
        nxt = min([b for b in bps if b > t * (1 + 1e-13) + 1e-300] + [t1])
        hit = t + h >= nxt * (1 - 1e-12)
        hh = (nxt - t) if hit else h
        if hh < h_min:
            status, message = "failed", (f"the step fell below h_min = {h_min:g} s at t = {t:.6g} s "
                                         f"(Newton failures or error control)")
            break
        try:
            z_new, info = _attempt(system, hist, hh, atol, rtol, cnt, err_atol, fresh=failed)
            failed = False
        except (MechanicsConvergenceError, np.linalg.LinAlgError, FloatingPointError, OverflowError) as exc:
            cnt["newton_failures"] += 1
            failed = True
            h = hh / 2
            last_reason = f"{type(exc).__name__}: {exc}"
            if h < h_min:
                status, message = "failed", f"at t = {t:.6g} s: {last_reason}"
                break
            continue
        err = info["err"]
        if err > 1.0:
            cnt["rejected"] += 1
            h = hh * max(0.2, SAFETY * err ** (-1.0 / 3.0))
            continue
        cnt["steps"] += 1
        t_new = nxt if hit else t + hh
        hist.push(t_new, z_new, info["zdot"], info["zddot"], info["X"], info["V"])
        grow = min(2.0, SAFETY * err ** (-1.0 / 3.0)) if err > 0 else 2.0
        h = min(hh * max(grow, 0.2), h_max)
        if hit and nxt in bps:
            hist.restart()
            h = max(RESTART * h, h_min * 10)
        st = Step(t=t_new, z=z_new, zdot=info["zdot"], X=info["X"], V=info["V"], newton=info["newton"],
                  h=hh, err=err, events=_events(system, t_new, z_new, info["V"]), history=hist, h_next=h)
        steps.append(st)
        if on_step is not None and on_step(st) is False:
            status, message = "interrupted", f"stopped by the caller at t = {t_new:.6g} s"
            break
        if cnt["steps"] >= max_steps:
            status, message = "failed", f"max_steps = {max_steps} reached at t = {t_new:.6g} s"
            break
    cnt["time_s"] = time.perf_counter() - tic
    return Result(steps, status == "finished", status, message, cnt)


def _breakpoints(system, t0, t1):
    f = getattr(system, "breakpoints", None)
    return sorted(float(b) for b in (f(t0, t1) if f else ()) if t0 < b <= t1)


def _events(system, t, z, V):
    f = getattr(system, "events", None)
    return list(f(t, z, V)) if f else []


def _attempt(system, hist, h, atol, rtol, cnt, err_atol, fresh=False):
    """One BDF step of size h from the history; returns (z, info) or raises (``err_atol``:
    the error estimate's absolute tolerances, infinite for the algebraic coordinates;
    ``fresh``: the first Newton matrix with ``forces(..., jacobian="fresh")``, as every
    later one of the attempt that a slow contraction asks for)."""
    z_n, zd_n, zdd_n = hist.z[-1], hist.zdot[-1], hist.zddot[-1]
    z_pred = z_n + h * zd_n + 0.5 * h * h * zdd_n
    t = hist.t[-1] + h
    a0 = bdf_weights(h, hist.h_prev)[0]
    g = a0 / h
    hook = getattr(system, "begin_step", None)
    if hook is not None:
        hook(t, z_pred)
    Mt = system.mass_tensors(z_pred)
    # Newton starts from the first-order prediction: the second-order one extrapolates the
    # last step's acceleration, which after a stick (a jump to the creep speed) lands in
    # the sliding branch of a Stribeck friction law (two roots of the implicit step)
    z = z_n + h * zd_n
    limit = getattr(system, "newton_limit", None)
    partial = getattr(system, "partial_jacobian", False)
    geometric = getattr(system, "point_geometric_stiffness", None)
    A = None
    lu = None
    prev = np.inf
    for it in range(1, MAX_NEWTON + 1):
        X, J = system.kinematics(z)
        V = hist.derivative(h, X, "X")
        Acc = hist.derivative(h, V, "V")
        zdot = hist.derivative(h, z, "z")
        fr = (system.forces(t, z, V, zdot, jacobian=("fresh" if fresh else True) if lu is None else False)
              if partial else system.forces(t, z, V, zdot))
        Cg = fr.get("Cg")
        Jf = J.reshape(-1, J.shape[2])                      # (P d, n)
        G = np.matmul(Mt, Acc[:, :, None])[:, :, 0] - fr["f"]      # (P, d): M A - f per point
        inert = Jf.T @ G.ravel()
        r = inert - fr["Q"] - fr.get("Qv", 0.0) + (Cg @ zdot if Cg is not None else 0.0)
        if lu is None:
            W = g * g * Mt - g * fr["dfdV"]                 # (P, d, d): inertia and drag
            A = Jf.T @ np.matmul(W, J).reshape(Jf.shape) - fr["dQdz"]
            if Cg is not None:
                A = A + g * Cg
            if "dQdzdot" in fr:
                A = A - g * fr["dQdzdot"]
            if geometric is not None:
                A = A + geometric(z, G)
            lu = _factor(A)
            cnt["factorizations"] += 1
        dz = -_solve(lu, r)
        if not np.all(np.isfinite(dz)):
            raise FloatingPointError("a non-finite Newton step")
        alpha = limit(z, V, g * (J.reshape(-1, J.shape[2]) @ dz).reshape(V.shape)) if limit else 1.0
        if alpha < 1.0:                  # a limited step: a fresh matrix where it lands
            dz = alpha * dz
            lu = None
        z = z + dz
        cnt["newton"] += 1
        size = _weighted(dz, z, atol, rtol)
        if alpha < 1.0 and size >= NEWTON_TOL:
            prev = np.inf
            continue
        # converged when the step, or the remaining error theta/(1 - theta) x step that the
        # observed contraction theta promises, is below NEWTON_TOL
        theta = size / prev if prev < np.inf else 1.0
        if size < NEWTON_TOL or (theta < 0.9 and theta / (1.0 - theta) * size < NEWTON_TOL):
            break
        if size > 0.5 * prev:           # slow contraction: a fresh matrix next iteration
            lu = None
            fresh = True
        prev = size
    else:
        raise MechanicsConvergenceError(f"Newton did not converge in {MAX_NEWTON} iterations "
                                        f"(last step {size:.3g} of the tolerance)")
    X, J = system.kinematics(z)
    V = hist.derivative(h, X, "X")
    zdot = hist.derivative(h, z, "z")
    zddot = hist.derivative(h, zdot, "zdot")
    err = ERR_FACTOR * _weighted(z - z_pred, z, err_atol, rtol)
    return z, {"X": X, "V": V, "zdot": zdot, "zddot": zddot, "err": err, "newton": it}


def _factor(A):
    """LU factors of the Newton matrix (LAPACK getrf directly: scipy's ``lu_factor`` and
    ``lu_solve`` wrappers cost as much as the 180 x 180 solve itself); an exactly singular
    matrix raises LinAlgError, a non-finite one gives a non-finite step (both: the step is
    halved)."""
    from scipy.linalg.lapack import dgetrf

    lu, piv, info = dgetrf(A)
    if info > 0:
        raise np.linalg.LinAlgError(f"singular Newton matrix (zero pivot {info})")
    return lu, piv


def _solve(lu, r):
    from scipy.linalg.lapack import dgetrs

    x, info = dgetrs(lu[0], lu[1], r)
    return x
