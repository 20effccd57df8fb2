"""Shared geometry: pairwise surface gaps of spheres, collinearity, planar polygons and the
band of a deformed strip.  Pure functions over arrays, SI units (m) or any consistent unit.

* :func:`pair_gaps` -- every pair i < j of spheres with centre distance and surface gap.
* :func:`min_gap` -- the smallest surface gap (k-d tree for large sets), ``inf`` for one.
* :func:`nearest_gaps` -- each sphere's smallest gap and the close pairs (mesh refinement).
* :func:`collinear_axis` -- the unit axis through all centres, or ``None``.
* :func:`coplanar_normal` -- the unit normal of the plane through all centres, or ``None``.
* :func:`point_polygon` / :func:`check_simple_polygon` -- point inside a polygon, distance
  to its boundary; no self-intersection.
* :func:`strip_band` -- the two edges of a strip of width ``w`` around a centreline.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .validate import fail

DENSE_PAIRS_MAX_N = 2000   # above this many spheres, pair searches use a k-d tree


def pair_gaps(X, R):
    """(i, j, gap, distance) for all pairs i < j of spheres at centres X (N, d), radii R (N,).

    ``gap`` is the surface gap (centre distance minus both radii).  Dense: O(N^2) memory.
    """
    X = np.asarray(X, float)
    R = np.asarray(R, float)
    i, j = np.triu_indices(X.shape[0], 1)
    d = np.linalg.norm(X[i] - X[j], axis=1)
    return i, j, d - R[i] - R[j], d


def min_gap(X, R) -> float:
    """Smallest surface gap (same unit as X); ``inf`` for fewer than two spheres."""
    X = np.asarray(X, float)
    R = np.asarray(R, float)
    if X.shape[0] < 2:
        return float("inf")
    if X.shape[0] <= DENSE_PAIRS_MAX_N:
        return float(np.min(pair_gaps(X, R)[2]))
    # nearest centres bound the smallest gap for equal radii; with unequal radii search all
    # pairs closer than the largest possible contact distance plus the nearest-centre gap
    tree = cKDTree(X)
    d, idx = tree.query(X, k=2)
    best = float(np.min(d[:, 1] - R - R[idx[:, 1]]))
    pairs = tree.query_pairs(best + 2.0 * float(R.max()), output_type="ndarray")
    if pairs.size:
        g = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1) - R[pairs[:, 0]] - R[pairs[:, 1]]
        best = min(best, float(g.min()))
    return best


def close_pairs(X, R, reach):
    """(i, j, gap) of the pairs whose surface gap is below ``reach`` (k-d tree for large N)."""
    X = np.asarray(X, float)
    R = np.asarray(R, float)
    if X.shape[0] < 2:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    if X.shape[0] <= DENSE_PAIRS_MAX_N:
        i, j, g, _ = pair_gaps(X, R)
    else:
        pairs = cKDTree(X).query_pairs(float(reach) + 2.0 * float(R.max()), output_type="ndarray")
        if pairs.size == 0:
            return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        i, j = pairs[:, 0], pairs[:, 1]
        g = np.linalg.norm(X[i] - X[j], axis=1) - R[i] - R[j]
    keep = g < reach
    return i[keep], j[keep], g[keep]


def nearest_gaps(X, R, close_factor=2.0):
    """(near (N,), pairs): each sphere's smallest surface gap, and the pairs (i, j, gap)
    closer than ``close_factor`` times the larger of their radii (for mesh refinement)."""
    X = np.asarray(X, float)
    R = np.asarray(R, float)
    N = len(R)
    near = np.full(N, np.inf)
    pairs = []
    if N < 2:
        return near, pairs
    i, j, g, _ = pair_gaps(X, R)
    np.minimum.at(near, i, g)
    np.minimum.at(near, j, g)
    for a, b, gg in zip(i, j, g):
        if gg < close_factor * max(R[a], R[b]):
            pairs.append((int(a), int(b), float(gg)))
    return near, pairs


def collinear_axis(X, rtol=1e-12):
    """Unit axis of the line through all centres X (N, 3), or ``None`` when they are not on
    one line (the second singular value of the centred points above ``rtol`` of the first)
    or when there are fewer than two distinct points."""
    X = np.asarray(X, float)
    if X.shape[0] < 2:
        return None
    Y = X - X.mean(axis=0)
    _, s, Vt = np.linalg.svd(Y, full_matrices=False)
    if s[0] == 0 or (len(s) > 1 and s[1] > rtol * s[0]):
        return None
    return Vt[0] / np.linalg.norm(Vt[0])


def coplanar_normal(X, rtol=1e-12):
    """Unit normal of the plane through all centres X (N, 3), or ``None`` when they are not
    in one plane (the third singular value of the centred points above ``rtol`` of the
    first) or span less than a plane (fewer than three points, or all on one line: see
    :func:`collinear_axis`).  The normal of a plane with normal +-z is returned as exactly
    (0, 0, 1)."""
    X = np.asarray(X, float)
    if X.shape[0] < 3:
        return None
    Y = X - X.mean(axis=0)
    _, s, Vt = np.linalg.svd(Y, full_matrices=False)
    if s[0] == 0 or s[1] <= rtol * s[0] or (len(s) > 2 and s[2] > rtol * s[0]):
        return None
    if np.all(np.abs(Y[:, 2]) <= rtol * s[0]):
        return np.array([0.0, 0.0, 1.0])
    return Vt[2] / np.linalg.norm(Vt[2])


# -- planar polygons -----------------------------------------------------------------------
def point_polygon(P, pt):
    """(inside, distance to the boundary, nearest boundary point) of a 2D point ``pt`` and
    a simple polygon ``P`` (M, 2) (even-odd rule; the boundary counts as outside or inside
    by round-off)."""
    M = P.shape[0]
    inside = False
    best, near = np.inf, None
    for k in range(M):
        a, b = P[k], P[(k + 1) % M]
        if (a[1] > pt[1]) != (b[1] > pt[1]):
            xc = a[0] + (pt[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            if pt[0] < xc:
                inside = not inside
        ab = b - a
        t = np.clip(np.dot(pt - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        c = a + t * ab
        d = np.linalg.norm(pt - c)
        if d < best:
            best, near = d, c
    return inside, best, near


def check_simple_polygon(P, name="polygon_xy"):
    """Raise an input error naming ``name`` if two non-adjacent edges of ``P`` cross."""
    M = P.shape[0]
    seg = [(P[k], P[(k + 1) % M]) for k in range(M)]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(M):
        for j in range(i + 1, M):
            if j == i + 1 or (i == 0 and j == M - 1):
                continue
            a, b = seg[i]
            c, d = seg[j]
            if (cross(a, b, c) * cross(a, b, d) < 0) and (cross(c, d, a) * cross(c, d, b) < 0):
                fail(name, "a simple (non-self-intersecting) polygon", f"edges {i} and {j} cross")


def strip_band(r, width):
    """(lower, upper) edges (n, 2) of a strip of in-plane ``width`` around the centreline
    nodes ``r`` (n, 2): offset by -+width/2 along the node normals (normals of the mean of
    the adjacent edge directions; the end edges' at the ends)."""
    r = np.asarray(r, float)
    e = np.diff(r, axis=0)
    t = np.vstack([e[0], (e[:-1] + e[1:]) / 2, e[-1]])
    t /= np.linalg.norm(t, axis=1)[:, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return r - nrm * width / 2, r + nrm * width / 2
