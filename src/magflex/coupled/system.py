"""The coupled residual G(q, B) = f_int(q) + f_contact(q) - P^T F(X(q), B) of a mechanics
model under a magnetic load, its Jacobian, the contact barrier, step limiting, convergence
tests and the fixed-field corrector shared by continuation and load control."""
from __future__ import annotations

import numpy as np

from ..errors import ConvergenceError, MagflexInputError, OverlapError
from ..geometry import pair_gaps

#: the failures a coupled iteration expects and handles (a shorter step, a restart, a state
#: flagged not converged): anything else is a bug or bad input and propagates
EXPECTED_FAILURES = (ConvergenceError, OverlapError, np.linalg.LinAlgError)

#: contact distance between particle surfaces used by every coupled solve unless given: the
#: matrix layer that cannot be squeezed out of a gap (the barrier keeps it)
DEFAULT_GAP_FLOOR = "0.05 R"


class _System:
    """G(q, B) and its derivatives for a model + magnetic load (+ contact penalty)."""

    def __init__(self, model, load, gap_floor, contact_stiffness):
        self.model, self.load = model, load
        if model.rigid_modes(model.q0).shape[1]:
            raise MagflexInputError(
                f"Input model must be supported for a quasi-static solve; instead received a "
                f"model with bc={getattr(model, 'bc', None)!r} and "
                f"{model.rigid_modes(model.q0).shape[1]} rigid-body modes (use bc='free': one "
                "point and one direction held)")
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
        i, j, g, d = pair_gaps(X, self.R)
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

    def evaluate(self, q, B, jac=True, frozen=None, field_derivative=True):
        """Residual G at (q, B) and, with ``jac``, its Jacobian (Gq, GB).

        ``field_derivative=False`` skips GB = dG/dB (one magnetic solve for saturating
        materials): Newton at a fixed field and stability checks need only Gq.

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
        load_state = self.load.state() if hasattr(self.load, "state") else None
        F, T, KF = self.load(X, B, need_stiffness=jac and frozen is None, columns=cols)
        mag = dict(getattr(self.load, "last", {"converged": True}))
        fi, Ki = m.internal(q, tangent=jac)
        fc, Kc, active = self.contact(X)
        fm = m.generalized_load(q, F, T)
        G = fi + P.T @ fc - fm
        out = {"G": G, "X": X, "F": F, "T": T, "contact": active, "mag": mag,
               "load_state": load_state,
               "scale": max(float(np.linalg.norm(fi)), float(np.linalg.norm(fm)))}
        if jac:
            if not field_derivative:
                dFdB = None
            elif frozen is not None and frozen.get("dFdB") is not None and not (
                    self.load.linear or self.load.force_law is not None):
                dFdB = frozen["dFdB"]
            else:
                dFdB = self.load.dF_dB(X, B, F)
            if frozen is not None:
                KF = frozen["KF"]
            # the geometric term takes every force on the particles: the magnetic forces and
            # the contact forces (-fc), which in contact nearly balance each other
            Fc = -fc.reshape(-1, 3)
            Gq = Ki + P.T @ Kc @ P - P.T @ KF @ P - m.load_geometric_stiffness(q, F + Fc)
            GB = None if dFdB is None else -P.T @ dFdB.ravel()
            out.update(Gq=Gq, GB=GB, KF=KF, dFdB=dFdB)
        return out


def _limit(model, q, dz, ell, R):
    """Damp a (scaled) Newton step so that no surface gap shrinks by more than half."""
    n = model.n
    X0 = model.particle_positions(q)
    if X0.shape[0] < 2:
        return dz
    g0 = pair_gaps(X0, R)[2]
    lam = 1.0
    for _ in range(30):
        g1 = pair_gaps(model.particle_positions(q + lam * dz[:n] * ell), R)[2]
        if np.all(g1 > 0.5 * g0):
            return lam * dz
        lam *= 0.5
    return lam * dz


def _correct_at_B(sysm, q, B, tol, max_newton, frozen):
    """Modified Newton at fixed B from q, with the magnetic stiffness of ``frozen`` (a full
    evaluation at a nearby traced state) until the iteration slows down.

    Returns (q, ev, iterations, residual, converged) where ``ev`` is the evaluation *at the
    returned q* (its residual is that of q; its Jacobian may carry the frozen magnetic
    stiffness: evaluate afresh for a stability check)."""
    model = sysm.model
    ell = float(np.min(sysm.R))
    ev, q_ev = None, None
    prev = np.inf
    refreshed = 0
    its = 0
    for its in range(1, 3 * max_newton + 1):
        try:
            ev = sysm.evaluate(q, B, frozen=frozen, field_derivative=False)
            q_ev = q
            res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
            if res > 0.25 * prev and refreshed < 3 and its > 1:
                ev = frozen = sysm.evaluate(q, B, field_derivative=False)
                refreshed += 1
            prev = res
            dq = np.linalg.solve(ev["Gq"], -ev["G"])
            if _converged(ev, tol, sysm.noise) and _small_step(dq / ell, q / ell, tol):
                return q, ev, its, res, True
        except EXPECTED_FAILURES:
            break
        dq = _limit(model, q, np.concatenate([dq / ell, [0.0]]), ell, sysm.R)[:-1] * ell
        q = q + dq
    if ev is not None:
        q = q_ev      # the last evaluated state, not the stepped one (its residual is unknown)
    if ev is None:
        X = model.particle_positions(q)
        ev = {"G": np.full(model.n, np.nan), "X": X, "F": np.full_like(X, np.nan),
              "T": np.full_like(X, np.nan), "contact": False, "scale": 0.0,
              "mag": {"converged": False}, "load_state": None}
        return q, ev, its, float("nan"), False
    res = float(np.linalg.norm(ev["G"]) / sysm.fscale)
    return q, ev, its, res, _converged(ev, tol, sysm.noise)


def _small_step(dz, z, rtol):
    """Newton step (scaled units) below rtol of the scaled state (at least of 1)."""
    return float(np.max(np.abs(dz))) <= rtol * max(1.0, float(np.max(np.abs(z))))


def _converged(ev, rtol, noise):
    return float(np.linalg.norm(ev["G"])) <= rtol * ev["scale"] + noise


def _n_negative(Gq):
    H = 0.5 * (Gq + Gq.T)
    return int(np.sum(np.linalg.eigvalsh(H) < -1e-10 * np.abs(H).max()))


def _no_jump(model, q0, q1, R):
    """False when a load-control Newton step moved a particle by more than 0.5 R: it then
    converged onto another branch (a snap that must be followed, not jumped over)."""
    dX = model.particle_positions(q1) - model.particle_positions(q0)
    return float(np.max(np.linalg.norm(dX, axis=1))) <= 0.5 * float(np.min(R))


def _net_load(X, F, T):
    """(|sum F| / max|F|, |sum (X x F + T)| / (max|F| extent)): the unbalanced part of the
    magnetic load (zero for a uniform field along a row; a free body has no static
    equilibrium under it)."""
    Fm = float(np.max(np.linalg.norm(F, axis=1))) if F.size else 0.0
    if not Fm > 0:
        return 0.0, 0.0
    c = X.mean(axis=0)
    ext = max(float(np.max(np.linalg.norm(X - c, axis=1))), 1e-300)
    Tn = np.cross(X - c, F).sum(axis=0) + (T.sum(axis=0) if T is not None else 0.0)
    return float(np.linalg.norm(F.sum(axis=0)) / Fm), float(np.linalg.norm(Tn) / (Fm * ext))
