"""Exact magnetic stiffness dF_i/dx_k of the mutual point-dipole model (``stiffness=True``).

Model (SI, as in :mod:`magflex.magnetics.dipole`)
-------------------------------------------------
Sphere i at x_i carries ``m_i = f_i(h_i)``, the moment of a uniformly magnetised sphere of
volume V_i in the local field ``h_i = H0(x_i) + sum_{j != i} T(r_ij) m_j``, r_ij = x_i - x_j,
``T(r) = (3 r r^T / r^5 - I / r^3) / 4 pi``; ``|m| = V M(h_in)`` along h, with the interior
field h_in solving ``h_in + M(h_in)/3 = |h|``.  The force is

    F_i = mu0 [G0(x_i) m_i + sum_j grad_r phi(r_ij; m_i, m_j)],   phi(r; a, b) = a^T T(r) b,

G0 = grad H0 (symmetric: the applied field is curl free).

Derivative
----------
Differentiating the fixed point and the force (implicit function theorem):

* the moments: ``dm_i = A_i dh_i`` with the sphere's differential polarisability
  ``A_i = (|m_i|/|h_i|)(I - u u^T) + kappa_i u u^T``, u = h_i/|h_i|,
  ``kappa_i = V_i chi_d / (1 + chi_d/3)``, chi_d = dM/dH at h_in (linear spheres:
  A_i = 4 pi R^3 (mu-1)/(mu+2) I);
* the local fields: ``dh = D dx + T dm`` with ``D_ii = G_i`` (the whole field gradient at
  x_i: applied plus the other dipoles') and ``D_ij = -G^(j)(r_ij)`` (the field gradient of
  dipole j at x_i), so ``dm = (I - A T)^-1 A D dx``;
* the forces: ``dF = mu0 [P dx + (diag(G_i) + C) dm]`` with ``P_ii = d(G0 m_i)/dx_i +
  sum_j Hess phi(r_ij)``, ``P_ij = -Hess phi(r_ij)`` and ``C_ij = G^(i)(r_ij)`` (the
  gradient of dipole i's field at r_ij: d grad phi / d m_j).

So ``K = mu0 [P + (diag(G) + C)(I - A T)^-1 A D]`` (3N x 3N, N/m), exact for the model,
saturation included (the dependence of each sphere's permeability on its local field is in
A).  The applied field's second derivatives d(G0)/dx come from central differences of
``field.grad_H`` (zero for uniform and linear-gradient fields).  Dense O(N^2) tensors:
offered up to ``MAX_N`` spheres (the robots' and rows' sizes; a finite-difference
stiffness, 6N solves, was the only option before and took 0.6 s for 8 spheres).
Verified against central differences of the converged forces in
tests/test_dipole_stiffness.py.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag

from ..units import MU0

_FOUR_PI = 4.0 * np.pi
#: largest N for the dense stiffness (its pair tensors hold 9 N^2 doubles several times over)
MAX_N = 600
#: step of the central differences of the applied field gradient, in units of the smallest radius
#: (sources vary over mm; a magpylib gradient is itself a difference with ~1e-7 error)
FIELD_FD_STEP = 0.05


def _pair_geometry(x):
    """r_ij = x_i - x_j (N, N, 3) and the powers 1/r^3, 1/r^5, 1/r^7 (zero on the diagonal)."""
    r = x[:, None, :] - x[None, :, :]
    d2 = np.einsum("ija,ija->ij", r, r)
    np.fill_diagonal(d2, 1.0)
    w3 = d2 ** -1.5
    np.fill_diagonal(w3, 0.0)
    w5, w7 = w3 / d2, w3 / d2 ** 2
    return r, d2, w3, w5, w7


def _field_tensor(r, w3, w5):
    """T(r_ij) (N, N, 3, 3): the field at x_i of a unit dipole at x_j, per component."""
    I3 = np.eye(3)
    return (3.0 * w5[..., None, None] * r[..., :, None] * r[..., None, :]
            - w3[..., None, None] * I3) / _FOUR_PI


def _dipole_gradient(r, w5, w7, b):
    """G^(b)(r) (N, N, 3, 3): grad of the field of dipole b (at x_j for ``b`` (N, 3) indexed
    by j, or a per-pair (N, N, 3)) at x_i; symmetric in its two last indices."""
    if b.ndim == 2:
        b = np.broadcast_to(b[None, :, :], r.shape)
    q = np.einsum("ija,ija->ij", b, r)
    I3 = np.eye(3)
    return (3.0 * w5[..., None, None] * (b[..., :, None] * r[..., None, :] + r[..., :, None] * b[..., None, :]
                                         + q[..., None, None] * I3)
            - 15.0 * (w7 * q)[..., None, None] * r[..., :, None] * r[..., None, :]) / _FOUR_PI


def _phi_hessian(r, d2, w5, w7, a, b):
    """Hess_r phi(r_ij; a_i, b_j) (N, N, 3, 3) of phi = a^T T(r) b."""
    A = np.broadcast_to(a[:, None, :], r.shape)
    B = np.broadcast_to(b[None, :, :], r.shape)
    p = np.einsum("ija,ija->ij", A, r)
    q = np.einsum("ija,ija->ij", B, r)
    s = (a @ b.T)
    w9 = w7 / d2
    I3 = np.eye(3)
    outer = lambda u, v: u[..., :, None] * v[..., None, :]  # noqa: E731
    H = (3.0 * w5[..., None, None] * (outer(A, B) + outer(B, A) + (s[..., None, None] * I3))
         - 15.0 * w7[..., None, None] * (p[..., None, None] * (outer(B, r) + outer(r, B))
                                          + q[..., None, None] * (outer(A, r) + outer(r, A))
                                          + s[..., None, None] * outer(r, r)
                                          + (p * q)[..., None, None] * I3)
         + 105.0 * (w9 * p * q)[..., None, None] * outer(r, r))
    return H / _FOUR_PI


def _blocks(B):
    """(N, N, 3, 3) blocks -> (3N, 3N) matrix."""
    N = B.shape[0]
    return B.transpose(0, 2, 1, 3).reshape(3 * N, 3 * N)


def polarisabilities(mats, R, m, h):
    """A_i (N, 3, 3): dm_i/dh_i of each sphere at its local field h_i (see the module text)."""
    from .dipole import interior_field

    N = R.size
    V = 4.0 / 3.0 * np.pi * R ** 3
    hn = np.linalg.norm(h, axis=1)
    mn = np.linalg.norm(m, axis=1)
    iso, kappa = np.empty(N), np.empty(N)       # |m|/|h| across, kappa along h
    groups = {}
    for i, mat in enumerate(mats):
        groups.setdefault(id(mat), (mat, []))[1].append(i)
    for mat, idx in groups.values():
        idx = np.asarray(idx)
        chi0 = mat.mu_r_initial - 1.0
        iso[idx] = kappa[idx] = V[idx] * chi0 / (1.0 + chi0 / 3.0)
        sat = idx[hn[idx] > 0.0] if not mat.linear else idx[:0]
        if sat.size:
            chi_d = np.asarray(mat.dM_dH(interior_field(mat, hn[sat])), float)
            iso[sat] = mn[sat] / hn[sat]
            kappa[sat] = V[sat] * chi_d / (1.0 + chi_d / 3.0)
    u = h / np.where(hn > 0.0, hn, 1.0)[:, None]
    uu = u[:, :, None] * u[:, None, :]
    return iso[:, None, None] * (np.eye(3) - uu) + kappa[:, None, None] * uu


def applied_curvature(field, x, m, step):
    """d(G0(x_i) m_i)/dx_i (N, 3, 3) by central differences of the applied field gradient."""
    N = x.shape[0]
    out = np.empty((N, 3, 3))
    for d in range(3):
        e = np.zeros(3)
        e[d] = step
        Gp = np.asarray(field.grad_H(x + e), float).reshape(N, 3, 3)
        Gm = np.asarray(field.grad_H(x - e), float).reshape(N, 3, 3)
        out[:, :, d] = np.einsum("nab,nb->na", (Gp - Gm) / (2.0 * step), m)
    return out


def stiffness(x, R, mats, field, m):
    """K (3N, 3N), N/m: dF/dx of the dipole model at converged moments ``m`` (N, 3) A m^2 of
    spheres of radii R at centres x (N, 3) m in the applied ``field`` (see the module text)."""
    x = np.asarray(x, float)
    m = np.asarray(m, float)
    N = x.shape[0]
    if N > MAX_N:
        from ..errors import MagflexInputError

        raise MagflexInputError(f"Input stiffness=True of the dipole method needs at most {MAX_N} "
                                f"spheres (dense pair tensors); instead received {N}")
    H0 = np.asarray(field.H(x), float).reshape(N, 3)
    G0 = np.asarray(field.grad_H(x), float).reshape(N, 3, 3)
    r, d2, w3, w5, w7 = _pair_geometry(x)
    T = _field_tensor(r, w3, w5)
    h = H0 + np.einsum("ijab,jb->ia", T, m)
    Gj = _dipole_gradient(r, w5, w7, m)                 # field gradient of dipole j at x_i
    G = G0 + Gj.sum(axis=1)                             # whole field gradient at x_i
    A = polarisabilities(mats, np.asarray(R, float), m, h)

    D = -Gj.copy()
    D[np.arange(N), np.arange(N)] = G
    Tm = _blocks(T)
    Ab = block_diag(*A)
    dm_dx = np.linalg.solve(np.eye(3 * N) - Ab @ Tm, Ab @ _blocks(D))

    Hp = _phi_hessian(r, d2, w5, w7, m, m)
    P = -Hp
    P[np.arange(N), np.arange(N)] = Hp.sum(axis=1) + applied_curvature(
        field, x, m, FIELD_FD_STEP * float(np.min(R)))
    # C_ij = G^(i)(r_ij): dipole i's field gradient at r_ij (d grad phi / d m_j)
    C = _dipole_gradient(r, w5, w7, np.broadcast_to(m[:, None, :], r.shape))
    C[np.arange(N), np.arange(N)] = G
    return MU0 * (_blocks(P) + _blocks(C) @ dm_dx)
