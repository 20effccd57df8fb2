"""Dense float64 reference of the mutual point-dipole model (an oracle for the tests and
benchmarks of :mod:`magflex.magnetics.dipole`; it shares no code with it)."""
from __future__ import annotations

import numpy as np

from ..units import MU0


def solve_dense(pos, radii, mu, H, G=None):
    """Dense float64 version of the point-dipole model, for checks (N up to ~2000):
    the full 3N x 3N interaction tensor, a direct solve and explicit pair forces.
    ``mu`` (N,) linear relative permeabilities, ``H`` (N, 3) applied field at the centres,
    ``G`` (N, 3, 3) its gradient.  Returns (moments (N, 3) A m^2, forces (N, 3) N); shares
    no code with :func:`solve`."""
    N = len(pos)
    r = pos[:, None, :] - pos[None, :, :]
    d = np.linalg.norm(r, axis=2)
    np.fill_diagonal(d, np.inf)
    T = (3 * r[..., :, None] * r[..., None, :] / d[..., None, None] ** 5
         - np.eye(3) / d[..., None, None] ** 3) / (4 * np.pi)
    T = T.transpose(0, 2, 1, 3).reshape(3 * N, 3 * N)
    radii = np.asarray(radii, float)
    mu = np.asarray(mu, float)
    a = np.repeat(4 * np.pi * radii ** 3 * (mu - 1) / (mu + 2), 3)
    m = np.linalg.solve(np.eye(3 * N) - a[:, None] * T, a * H.ravel()).reshape(N, 3)
    ri = np.einsum("ija,ia->ij", r, m)
    rj = np.einsum("ija,ja->ij", r, m)
    mm = m @ m.T
    f = 3 * MU0 / (4 * np.pi) * ((1 / d ** 5)[..., None] * (ri[..., None] * m[None] + rj[..., None] * m[:, None]
                                                          + mm[..., None] * r)
                                 - 5 * (ri * rj / d ** 7)[..., None] * r)
    F = f.sum(axis=1)
    if G is not None:
        F = F + MU0 * np.einsum("nij,nj->ni", G, m)
    return m, F
