"""Shared geometry (magflex.geometry) against brute-force loops and closed forms."""
import numpy as np
import pytest

from magflex import geometry as g
from magflex.errors import MagflexInputError

rng = np.random.default_rng(11)


def brute_gaps(X, R):
    out = {}
    for i in range(len(X)):
        for j in range(i + 1, len(X)):
            d = float(np.sqrt(np.sum((X[i] - X[j]) ** 2)))
            out[(i, j)] = (d - R[i] - R[j], d)
    return out


def test_pair_gaps_against_brute_force():
    X = rng.uniform(0, 1, (13, 3))
    R = rng.uniform(0.01, 0.05, 13)
    i, j, gap, d = g.pair_gaps(X, R)
    ref = brute_gaps(X, R)
    assert len(i) == 13 * 12 // 2 and np.all(i < j)
    assert set(zip(i.tolist(), j.tolist())) == set(ref)
    for a, b, gg, dd in zip(i, j, gap, d):
        assert gg == pytest.approx(ref[(a, b)][0], rel=0, abs=1e-15)
        assert dd == pytest.approx(ref[(a, b)][1], rel=1e-15, abs=0)
    # 2D centres work the same way
    i2, j2, gap2, _ = g.pair_gaps(X[:, :2], R)
    assert gap2[0] == pytest.approx(np.linalg.norm(X[0, :2] - X[1, :2]) - R[0] - R[1], abs=1e-15)


def test_min_gap_small_sets():
    assert g.min_gap(np.zeros((1, 3)), [1.0]) == np.inf
    assert g.min_gap(np.zeros((0, 3)), np.zeros(0)) == np.inf
    # two unit spheres 2.5 apart: gap 0.5; three in a row with a closer pair
    assert g.min_gap([[0, 0, 0], [2.5, 0, 0]], [1, 1]) == pytest.approx(0.5, abs=1e-15)
    assert g.min_gap([[0, 0, 0], [2.5, 0, 0], [4.6, 0, 0]], [1, 1, 1]) == pytest.approx(0.1, abs=1e-15)
    # overlap: negative gap
    assert g.min_gap([[0, 0, 0], [1.0, 0, 0]], [1, 1]) == pytest.approx(-1.0, abs=1e-15)


def _cloud(n, seed, unequal, box=200.0):
    r = np.random.default_rng(seed)
    X = r.uniform(0, box, (n, 3))
    R = r.uniform(0.05, 0.6, n) if unequal else np.full(n, 0.3)
    return X, R


@pytest.mark.parametrize("unequal", [False, True])
def test_min_gap_kd_tree_path_matches_dense(unequal):
    # above DENSE_PAIRS_MAX_N the k-d tree path is taken; it must find the same gap as the
    # dense O(N^2) search.  Planted outside the random cloud (whose smallest gap is ~0.4):
    # two small spheres with the nearest centres (0.1 apart, gap 0.06) and, with unequal
    # radii, two large ones farther apart (2.02) with the smaller gap 0.02, which a search
    # over nearest centres alone would miss.
    n = g.DENSE_PAIRS_MAX_N + 500
    X, R = _cloud(n, 3, unequal)
    X[0], X[1] = [-100.0, 0, 0], [-99.9, 0, 0]
    R[:2] = 0.02
    expected = 0.06
    if unequal:
        X[2], X[3] = [-100.0, 50.0, 0], [-97.98, 50.0, 0]
        R[2:4] = 1.0
        expected = 0.02
    dense = float(np.min(g.pair_gaps(X, R)[2]))
    assert dense == pytest.approx(expected, abs=1e-12)
    assert g.min_gap(X, R) == pytest.approx(dense, rel=0, abs=1e-13)
    # the random cloud alone (no planted pair): the same answer both ways as well
    k = g.DENSE_PAIRS_MAX_N
    assert g.min_gap(X[4:], R[4:]) == pytest.approx(float(np.min(g.pair_gaps(X[4:], R[4:])[2])), abs=1e-13)
    assert g.min_gap(X[4:k + 4], R[4:k + 4]) == pytest.approx(
        float(np.min(g.pair_gaps(X[4:k + 4], R[4:k + 4])[2])), abs=1e-13)   # dense path at N = k


@pytest.mark.parametrize("n", [50, 2300])
def test_close_pairs_dense_and_tree(n):
    X, R = _cloud(n, 5, True, box=200.0 if n > 1000 else 15.0)
    reach = 3.0
    i, j, gap = g.close_pairs(X, R, reach)
    ii, jj, gg, _ = g.pair_gaps(X, R)
    keep = gg < reach
    assert 20 < keep.sum() < len(gg) / 2
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(ii[keep].tolist(), jj[keep].tolist()))
    order = np.lexsort((j, i))
    order_ref = np.lexsort((jj[keep], ii[keep]))
    np.testing.assert_allclose(gap[order], gg[keep][order_ref], rtol=0, atol=1e-13)


def test_nearest_gaps():
    X = np.array([[0, 0, 0], [2.2, 0, 0], [10, 0, 0], [13, 0, 0]], float)
    R = np.array([1.0, 1.0, 1.0, 0.5])
    near, pairs = g.nearest_gaps(X, R, close_factor=2.0)
    np.testing.assert_allclose(near, [0.2, 0.2, 1.5, 1.5], rtol=0, atol=1e-14)
    # close: gap < 2 max(R_i, R_j): (0, 1) 0.2 < 2, (2, 3) 1.5 < 2; (1, 2) 5.8 is not
    assert [(a, b) for a, b, _ in pairs] == [(0, 1), (2, 3)]
    assert pairs[0][2] == pytest.approx(0.2, abs=1e-14)
    near1, pairs1 = g.nearest_gaps(X[:1], R[:1])
    assert near1.tolist() == [np.inf] and pairs1 == []


def test_collinear_axis():
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    X = np.array([0.0, 0.7, 1.9, 4.0])[:, None] * u + [1.0, -2.0, 0.5]
    ax = g.collinear_axis(X)
    assert ax is not None and abs(np.linalg.norm(ax) - 1) < 1e-15
    assert abs(abs(ax @ u) - 1) < 1e-14
    # an offset of 1e-10 of the extent leaves the line (above rtol 1e-12)
    Y = X.copy()
    Y[1] += 1e-10 * np.array([2.0, -1.0, 0.0])
    assert g.collinear_axis(Y) is None
    assert g.collinear_axis(Y, rtol=1e-8) is not None
    assert g.collinear_axis(X[:1]) is None                      # one point
    assert g.collinear_axis(np.ones((3, 3))) is None            # coincident points
    assert g.collinear_axis(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)) is None


def test_coplanar_normal():
    e1, e2 = np.array([1.0, 2.0, -2.0]) / 3.0, np.array([2.0, 1.0, 2.0]) / 3.0
    X = rng.normal(size=(6, 2)) @ np.array([e1, e2]) + [0.3, -1.0, 2.0]
    nrm = g.coplanar_normal(X)
    assert nrm is not None and abs(np.linalg.norm(nrm) - 1) < 1e-15
    assert abs(abs(nrm @ np.cross(e1, e2)) - 1) < 1e-14
    # a plane normal to z: exactly z-hat (the solver then keeps the global frame)
    Z = np.column_stack([rng.normal(size=(5, 2)), np.full(5, 0.7)])
    assert g.coplanar_normal(Z).tolist() == [0.0, 0.0, 1.0]
    # an offset of 1e-10 of the extent leaves the plane (above rtol 1e-12)
    Y = X.copy()
    Y[2] += 1e-10 * np.cross(e1, e2)
    assert g.coplanar_normal(Y) is None
    assert g.coplanar_normal(Y, rtol=1e-8) is not None
    assert g.coplanar_normal(X[:2]) is None                     # two points: a line
    assert g.coplanar_normal(np.array([[0, 0, 0], [1, 1, 1], [3, 3, 3]], float)) is None  # a line
    assert g.coplanar_normal(np.ones((4, 3))) is None           # coincident points


def _brute_inside(P, pt):
    """Winding number of P around pt by summing the turning angles of the edges."""
    a = P - pt
    b = np.roll(P, -1, axis=0) - pt
    ang = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
    return abs(ang.sum()) > np.pi


def _brute_distance(P, pt, n=20001):
    t = np.linspace(0, 1, n)[:, None]
    best = np.inf
    for k in range(len(P)):
        a, b = P[k], P[(k + 1) % len(P)]
        best = min(best, float(np.min(np.linalg.norm(a + t * (b - a) - pt, axis=1))))
    return best


def test_point_polygon_against_winding_number_and_sampled_distance():
    P = np.array([[0, 0], [3.0, -0.4], [3.4, 1.5], [1.2, 2.2], [1.5, 1.0], [-0.3, 1.1]])  # not convex
    for pt in rng.uniform(-1, 4, (60, 2)):
        inside, dist, near = g.point_polygon(P, pt)
        assert inside == _brute_inside(P, pt)
        assert dist == pytest.approx(_brute_distance(P, pt), rel=0, abs=1e-4)
        assert np.linalg.norm(near - pt) == pytest.approx(dist, rel=1e-12)
    # a point on the axis of an edge: the distance is the perpendicular one
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    inside, dist, near = g.point_polygon(sq, np.array([0.5, 0.2]))
    assert inside and dist == pytest.approx(0.2, abs=1e-15)
    np.testing.assert_allclose(near, [0.5, 0.0], atol=1e-15)
    inside, dist, near = g.point_polygon(sq, np.array([2.0, 2.0]))   # nearest is a corner
    assert not inside and dist == pytest.approx(np.sqrt(2), rel=1e-15)


def test_check_simple_polygon():
    g.check_simple_polygon(np.array([[0, 0], [3.0, -0.4], [3.4, 1.5], [1.2, 2.2], [-0.3, 1.1]]))
    with pytest.raises(MagflexInputError, match="edges 0 and 2 cross"):
        g.check_simple_polygon(np.array([[0, 0], [2, 1], [2, 0], [0, 1.5]]), name="outline")


@pytest.mark.parametrize("shape", ["line", "arc"])
def test_strip_band_width(shape):
    w = 0.3
    if shape == "line":
        r = np.column_stack([np.linspace(0, 5, 11), 0.5 * np.linspace(0, 5, 11)])
    else:   # a circular arc of radius 2: the edges are concentric arcs of radius 2 -+ w/2
        th = np.linspace(0, 2.0, 41)
        r = 2.0 * np.column_stack([np.sin(th), 1 - np.cos(th)])
    lo, hi = g.strip_band(r, w)
    # the two edges are w apart across the strip, symmetric about the centreline
    np.testing.assert_allclose(np.linalg.norm(hi - lo, axis=1), w, rtol=1e-14, atol=0)
    np.testing.assert_allclose((lo + hi) / 2, r, rtol=0, atol=1e-15)
    if shape == "line":
        # offsets along the normal (-sin a, cos a): perpendicular to the line, upper to the left
        t = np.array([1.0, 0.5]) / np.linalg.norm([1.0, 0.5])
        np.testing.assert_allclose((hi - lo) @ t, 0, atol=1e-15)
        np.testing.assert_allclose(hi - r, np.tile([-t[1], t[0]], (len(r), 1)) * w / 2, atol=1e-15)
    else:
        c = np.array([0.0, 2.0])
        # interior nodes: mean of the adjacent edge directions = the arc's tangent there
        np.testing.assert_allclose(np.linalg.norm(hi[1:-1] - c, axis=1), 2.0 - w / 2, rtol=1e-14)
        np.testing.assert_allclose(np.linalg.norm(lo[1:-1] - c, axis=1), 2.0 + w / 2, rtol=1e-14)
