"""Local compliance of the particles in the rod model: the matrix around each rigid sphere
deforms locally as it carries the sphere's load into the strip.  Analytic (Stokes:
Rotne-Prager-Yamakawa mobility of spheres in an unbounded incompressible solid) and the
linear-algebra helpers of the FEM calibration (rigid motions of the particle centres,
mirror symmetries, condensed in-plane compliance)."""
from __future__ import annotations

import numpy as np


def perp(v):
    """v rotated by +90 degrees in the plane (..., 2)."""
    v = np.asarray(v)
    out = np.empty(v.shape, np.result_type(v, float))
    out[..., 0] = -v[..., 1]
    out[..., 1] = v[..., 0]
    return out


def stokes_mobility(X, R, G):
    """In-plane Rotne-Prager-Yamakawa mobility (2N x 2N, m/N) of spheres at X (N, 2) with
    radii R in an unbounded incompressible solid of shear modulus G."""
    N = X.shape[0]
    M = np.zeros((2 * N, 2 * N))
    for p in range(N):
        M[2 * p:2 * p + 2, 2 * p:2 * p + 2] = np.eye(2) / (6 * np.pi * G * R[p])
        for q in range(p + 1, N):
            r = X[q] - X[p]
            d = float(np.linalg.norm(r))
            e = r / d
            s2 = (R[p] ** 2 + R[q] ** 2) / d ** 2
            B = ((1 + s2 / 3) * np.eye(2) + (1 - s2) * np.outer(e, e)) / (8 * np.pi * G * d)
            M[2 * p:2 * p + 2, 2 * q:2 * q + 2] = B
            M[2 * q:2 * q + 2, 2 * p:2 * p + 2] = B
    return M


def rigid_basis(X):
    """Orthonormal basis (2N, 3) of the in-plane rigid motions of the points X (N, 2)."""
    N = X.shape[0]
    Rm = np.zeros((2 * N, 3))
    Rm[0::2, 0] = 1.0
    Rm[1::2, 1] = 1.0
    c = X - X.mean(axis=0)
    Rm[0::2, 2] = -c[:, 1]
    Rm[1::2, 2] = c[:, 0]
    return np.linalg.qr(Rm)[0]


def mirror_average(C, X, R):
    """Average the particle compliance C (2N x 2N) over the strip's mirror symmetries
    (x -> -x, y -> -y about its centre) that map the particle set onto itself.  The
    continuum compliance has these symmetries; an unstructured 3D mesh breaks them at the
    discretisation-error level (measured: transverse motions of 2e-7 of the row's extent for
    a row on the axis pulled along it, enough to take the multipole solver off its exact
    collinear path)."""
    N = X.shape[0]
    tol = 1e-9 * max(float(np.max(np.abs(X))), float(np.max(R)))
    for axis in (0, 1):
        Y = X.copy()
        Y[:, axis] *= -1.0
        d = np.linalg.norm(Y[:, None, :] - X[None, :, :], axis=2)
        j = np.argmin(d, axis=1)
        if not (np.all(d[np.arange(N), j] <= tol) and len(set(j.tolist())) == N
                and np.allclose(R[j], R)):
            continue
        T = np.zeros((2 * N, 2 * N))
        sign = np.array([-1.0, 1.0]) if axis == 0 else np.array([1.0, -1.0])
        for i in range(N):
            T[2 * j[i]:2 * j[i] + 2, 2 * i:2 * i + 2] = np.diag(sign)
        C = 0.5 * (C + T @ C @ T.T)
    return C


def inplane_compliance(model, q0, K=None):
    """Compliance (2N x 2N) of the particle centres' in-plane positions under in-plane forces
    on them (all other generalized forces zero) of a model at q0 (K: its tangent there)."""
    if K is None:
        K = model.internal(q0)[1]
    P = model.particle_jacobian(q0)
    N = P.shape[0] // 3
    ip = np.array([3 * i + c for i in range(N) for c in (0, 1)])
    P = P[ip]
    C = P @ np.linalg.solve(K, P.T)
    return 0.5 * (C + C.T)
