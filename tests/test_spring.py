"""Spring-network matrix (magflex.mechanics.spring) against the closed form of central
springs: f = dPi/dq with Pi = sum k (d - d0)^2 / 2, its tangent by finite differences, the
projection on the allowed axes and the observables."""
import numpy as np
import pytest

import magflex as mf
from magflex.errors import MagflexInputError
from magflex.mechanics.spring import SpringModel

R = 180e-6


def energy(X, pairs, k, d0):
    return sum(0.5 * kk * (np.linalg.norm(X[i] - X[j]) - dd) ** 2 for (i, j), kk, dd in zip(pairs, k, d0))


def chain():
    X0 = np.array([[0, 0, 0], [2.5, 0.3, 0.1], [4.8, -0.2, 0.4], [2.0, 2.6, -0.3]]) * R
    p = mf.Particles(X0, radius=R)
    pairs = [(0, 1), (1, 2), (1, 3), (2, 3)]
    k = np.array([2.0, 3.0, 1.5, 4.0])
    return p, SpringModel(p, k, pairs=pairs, fixed=(0,)), pairs, k


def test_internal_force_is_the_gradient_of_the_spring_energy():
    p, m, pairs, k = chain()
    d0 = [np.linalg.norm(p.positions[i] - p.positions[j]) for i, j in pairs]
    assert m.n == 9 and np.array_equal(m.q0, np.zeros(9))
    f0, K0 = m.internal(m.q0)
    np.testing.assert_array_equal(f0, 0)            # reference state is stress free
    q = np.random.default_rng(0).normal(size=m.n) * 0.2 * R   # spring stretches 1.003 ... 1.10
    f, K = m.internal(q)
    X = m.particle_positions(q)
    # closed form: the force on a free particle j from spring (i, j) is
    # k (d - d0) (X_j - X_i)/d, i.e. dPi/dX_j
    f_cf = np.zeros((4, 3))
    for (i, j), kk, dd in zip(pairs, k, d0):
        r = X[j] - X[i]
        d = np.linalg.norm(r)
        f_cf[j] += kk * (d - dd) * r / d
        f_cf[i] -= kk * (d - dd) * r / d
    np.testing.assert_allclose(f, f_cf[1:].ravel(), rtol=0, atol=1e-14 * np.abs(f_cf).max())
    # and the gradient of Pi by central differences (h = 1e-6 R: truncation 1e-12,
    # round-off 1e-16 Pi/h; measured 2.2e-10 of the largest force)
    h = 1e-6 * R
    g = np.array([(energy(m.particle_positions(q + h * e), pairs, k, d0)
                   - energy(m.particle_positions(q - h * e), pairs, k, d0)) / (2 * h) for e in np.eye(m.n)])
    np.testing.assert_allclose(f, g, rtol=0, atol=6e-10 * np.abs(g).max())
    # tangent: symmetric, the Jacobian of f (measured 2.1e-10)
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-15 * np.abs(K).max())
    Kfd = np.stack([(m.internal(q + h * e)[0] - m.internal(q - h * e)[0]) / (2 * h)
                    for e in np.eye(m.n)], axis=1)
    np.testing.assert_allclose(K, Kfd, rtol=0, atol=6e-10 * np.abs(K).max())
    # in the reference state: linear springs, K0 = sum k u u^T with u = (e at i, -e at j)
    # restricted to the free particles; rank = number of springs (a mechanism otherwise)
    Kfull = np.zeros((12, 12))
    for (a, b), kk, dd in zip(pairs, k, d0):
        u = np.zeros(12)
        e = (p.positions[a] - p.positions[b]) / dd
        u[3 * a:3 * a + 3], u[3 * b:3 * b + 3] = e, -e
        Kfull += kk * np.outer(u, u)
    np.testing.assert_allclose(K0, Kfull[3:, 3:], rtol=0, atol=1e-14 * k.max())
    assert np.linalg.matrix_rank(K0) == len(pairs)


def test_single_spring_on_a_line():
    # the pull-in model problem: particle 1 moves along the pair axis only; f = k (d - d0)
    p = mf.Particles.row(2, "1.0 R", radius=R)
    k = 0.7
    m = SpringModel(p, k, fixed=[0], axes=[[2.0, 0, 0]])   # axes are normalised
    assert m.n == 1
    d0 = 3 * R
    for u in (-0.3 * R, 0.0, 0.2 * R):
        f, K = m.internal(np.array([u]))
        assert f[0] == pytest.approx(k * u, rel=1e-12, abs=1e-30)
        assert K[0, 0] == pytest.approx(k, rel=1e-12)
        obs = m.observables(np.array([u]))
        assert obs["length_change"] == pytest.approx(u, rel=1e-12, abs=1e-20)
        assert obs["min_spring_stretch"] == pytest.approx((d0 + u) / d0, rel=1e-12)
    np.testing.assert_allclose(m.particle_positions(np.array([0.1 * R]))[1], p.positions[1] + [0.1 * R, 0, 0],
                               rtol=0, atol=1e-20)
    np.testing.assert_array_equal(m.particle_jacobian(m.q0), [[0], [0], [0], [1], [0], [0]])
    # a transverse displacement of a straight spring: no linear stiffness across it, the
    # geometric one k (d - d0)/d appears under tension
    m3 = SpringModel(p, k, fixed=[0])
    q = np.array([0.1 * R, 0, 0])
    _, K3 = m3.internal(q)
    d = d0 + 0.1 * R
    np.testing.assert_allclose(np.diag(K3), [k, k * (d - d0) / d, k * (d - d0) / d], rtol=1e-12, atol=0)
    # generalized load: the work-conjugate of particle forces, P^T F
    F = np.array([[5.0, 6.0, 7.0], [1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(m3.generalized_load(q, F, None), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(m.generalized_load(q[:1], F, None), [1.0])


def test_default_pairs_and_bad_inputs():
    p = mf.Particles.row(3, "0.5 R", radius=R)
    m = SpringModel(p, [1.0, 2.0])
    assert m.pairs == [(0, 1), (1, 2)] and m.free == [1, 2]
    np.testing.assert_allclose(m.d0, 2.5 * R, rtol=1e-14)
    for k in (0.0, -1.0, np.inf, [1.0, np.nan]):
        with pytest.raises(MagflexInputError, match="stiffness"):
            SpringModel(p, k)
    with pytest.raises(MagflexInputError, match="at least one particle left free"):
        SpringModel(p, 1.0, fixed=(0, 1, 2))
