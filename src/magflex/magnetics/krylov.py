"""GMRES for small dense real systems M x = b (the coplanar multipole blocks: a few hundred
unknowns, solved thousands of times in a time integration).

scipy's ``gmres`` solves them in 5-10 iterations but spends most of a call in its setup and
per-iteration Python (0.8 ms for the robots' typical 320-unknown block at 5 iterations); this
one keeps the Krylov basis as rows of one array and orthogonalises a new vector against all
of them in two matrix-vector products (classical Gram-Schmidt, repeated once: CGS2, as
stable as modified Gram-Schmidt), with Givens rotations on the Hessenberg column: 2.5-3x
faster on those blocks (measured: 1.5 -> 0.64 ms for 13 iterations, 4.4 -> 1.3 ms for 26).
Same stopping rule as scipy's with ``atol = 0``: ||b - M x|| <= rtol ||b||, checked on the
true residual at the end of each restart cycle."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular


def dense_gmres(M, b, x0=None, rtol=1e-10, restart=200, max_cycles=50):
    """Solve M x = b (M (n, n) real, b (n,)) by restarted GMRES from x0 (default 0).

    Returns (x, iterations, converged): ``converged`` when the true relative residual
    ||b - M x|| / ||b|| is at most ``rtol`` (b = 0 gives x = 0 at once)."""
    b = np.asarray(b, float)
    n = b.size
    m = max(1, min(int(restart), n))
    x = np.zeros(n) if x0 is None else np.array(x0, float)
    target = rtol * float(np.sqrt(b @ b))
    r = b - M @ x if x0 is not None else b.copy()
    beta = float(np.sqrt(r @ r))
    its = 0
    for _ in range(int(max_cycles)):
        if beta <= target:
            return x, its, True
        V = np.empty((m + 1, n))
        R = np.zeros((m, m))                 # the rotated Hessenberg matrix (upper triangular)
        g = np.zeros(m + 1)                  # the rotated right-hand side beta e_1
        cs, sn = np.zeros(m), np.zeros(m)
        g[0] = beta
        V[0] = r / beta
        k = 0
        for j in range(m):
            w = M @ V[j]
            B = V[:j + 1]
            h = B @ w
            w -= h @ B
            h2 = B @ w                       # the second Gram-Schmidt pass
            w -= h2 @ B
            h += h2
            hn = float(np.sqrt(w @ w))
            col = np.append(h, hn)
            for i in range(j):               # the earlier rotations on the new column
                col[i], col[i + 1] = (cs[i] * col[i] + sn[i] * col[i + 1],
                                      -sn[i] * col[i] + cs[i] * col[i + 1])
            d = float(np.hypot(col[j], col[j + 1]))
            cs[j], sn[j] = col[j] / d, col[j + 1] / d
            R[:j + 1, j] = col[:j + 1]
            R[j, j] = d
            g[j + 1] = -sn[j] * g[j]
            g[j] = cs[j] * g[j]
            its += 1
            k = j + 1
            if abs(g[j + 1]) <= target or hn == 0.0:
                break                        # (hn = 0: the Krylov space holds the solution)
            V[j + 1] = w / hn
        y = solve_triangular(R[:k, :k], g[:k], check_finite=False)
        x = x + y @ V[:k]
        r = b - M @ x
        beta = float(np.sqrt(r @ r))
    return x, its, beta <= target
