"""Linear algebra of the point-dipole solver (:mod:`magflex.magnetics.dipole`): the Krylov
(or, for few spheres, direct) solve of the symmetrised system ``(I - S T S) v = b`` and the
observables pass with iterative refinement against the true residual.  ``op`` is either
pair operator (dense ``dipole.DipoleOperator`` or ``dipole_fmm.FMMDipoleOperator``)."""
from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import LinearOperator, cg, gmres


def observables(op, sq, h0, v, bn, refine_tol, max_refine, max_iter, bar, direct_n):
    """One float64 field + force pass of ``op`` at v; while its residual is above
    ``refine_tol``, iterative refinement against it (up to ``max_refine`` rounds).
    Returns v, T m, pair forces, residual, Krylov iterations, refinements."""
    N = h0.shape[0]
    its, refinements = 0, 0
    while True:
        Tm, Fpair = op.field_and_forces((sq * v).reshape(N, 3))
        rvec = sq * (h0 + Tm).ravel() - v
        residual = float(np.linalg.norm(rvec) / bn)
        if not (residual > refine_tol and refinements < max_refine):
            return v, Tm, Fpair, residual, its, refinements
        # iterative refinement against the exact float64 residual: the Krylov recurrence's
        # residual drifts from the true one (and a float32 far field is only ~1e-6 accurate);
        # a Krylov solve of the correction equation closes the gap
        dv, k, _, _ = linear_solve(op, sq, rvec, None, 1e-4, max_iter, bar, direct_n)
        its += k
        refinements += 1
        v = v + dv


def linear_solve(op, sq, b, x0, rtol, max_iter, bar, direct_n):
    """CG on (I - S T S) v = b, GMRES if CG fails; LU when every pair is in the exact
    near-field matrix and N <= ``direct_n`` (``dipole.DIRECT_N``).  Returns v, iterations,
    ok, solver."""
    n = b.size
    N = n // 3
    if getattr(op, "all_near", False) and N <= direct_n:
        if op.T_dense is None:
            op.T_dense = op.T_near.toarray()
        Asys = np.eye(n) - sq[:, None] * op.T_dense * sq[None, :]
        return np.linalg.solve(Asys, b), 1, True, "direct"

    def matvec(v):
        return v - sq * op.apply((sq * v).reshape(N, 3)).ravel()

    A = LinearOperator((n, n), matvec=matvec, dtype=float)
    if not np.any(b):
        return np.zeros(n), 0, True, "cg"
    count = [0]

    def cb(_):
        count[0] += 1
        if bar is not None:
            bar.update(1)

    v, info = cg(A, b, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iter, callback=cb)
    if info == 0:
        return v, count[0], True, "cg"
    if count[0] >= max_iter:
        return v, count[0], False, "cg"
    # CG broke down (indefinite operator): GMRES from where it stopped
    v2, info2 = gmres(A, b, x0=v, rtol=rtol, atol=0.0, restart=min(50, n),
                      maxiter=max(1, (max_iter - count[0]) // 50 + 1),
                      callback=cb, callback_type="pr_norm")
    return v2, count[0], info2 == 0, "gmres"
