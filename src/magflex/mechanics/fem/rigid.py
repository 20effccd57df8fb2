"""Rigid-body kinematics of the particles in the FEM matrix: rotation matrices and their
exact first and second derivatives with respect to the rotation vector (3D) or angle (2D)."""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


_E = [skew(e) for e in np.eye(3)]


def rotation_derivatives(phi):
    """Q = exp([phi]x), dQ/dphi_k (3,3,3) and d2Q/dphi_k dphi_l (3,3,3,3), exact
    (block-triangular matrix exponentials give the Frechet derivatives)."""
    A = skew(phi)
    Q = expm(A)
    d1 = np.zeros((3, 3, 3))
    Z = np.zeros((3, 3))
    for k in range(3):
        B = expm(np.block([[A, _E[k]], [Z, A]]))
        d1[k] = B[:3, 3:]
    d2 = np.zeros((3, 3, 3, 3))
    half = np.zeros((3, 3, 3, 3))
    for k in range(3):
        for l in range(3):
            B = expm(np.block([[A, _E[k], Z], [Z, A, _E[l]], [Z, Z, A]]))
            half[k, l] = B[:3, 6:]
    for k in range(3):
        for l in range(3):
            d2[k, l] = half[k, l] + half[l, k]
    return Q, d1, d2


def rot2(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s], [s, c]])
