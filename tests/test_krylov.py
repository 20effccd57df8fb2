"""The dense GMRES of the coplanar multipole blocks against a direct solve: the answer to
its tolerance, from a start and without, through restarts, the exact solution of a
low-rank update in as many iterations as its rank, and an honest failure report."""
import numpy as np
import pytest

from magflex.magnetics.krylov import dense_gmres


def _system(n, scale, seed=0):
    rng = np.random.default_rng(seed)
    return np.eye(n) - scale * rng.normal(size=(n, n)) / np.sqrt(n), rng.normal(size=n)


@pytest.mark.parametrize("rtol", [1e-6, 1e-10])
def test_answer_within_its_tolerance_with_and_without_a_start(rtol):
    M, b = _system(200, 0.6)
    x_ref = np.linalg.solve(M, b)
    for x0 in (None, x_ref + 1e-3 * np.random.default_rng(1).normal(size=b.size)):
        x, its, ok = dense_gmres(M, b, x0=x0, rtol=rtol)
        res = np.linalg.norm(b - M @ x) / np.linalg.norm(b)
        assert ok and res <= rtol and res > 1e-3 * rtol          # stops near, not far below, rtol
        assert np.linalg.norm(x - x_ref) / np.linalg.norm(x_ref) < 10 * rtol * np.linalg.cond(M)
    # a good start takes fewer iterations
    assert dense_gmres(M, b, x0=x_ref * (1 + 1e-6), rtol=1e-10)[1] < dense_gmres(M, b, rtol=1e-10)[1]


def test_restarts_reach_the_answer_and_a_rank_k_update_takes_k_iterations():
    M, b = _system(120, 0.9, seed=2)
    x, its, ok = dense_gmres(M, b, rtol=1e-9, restart=5, max_cycles=200)
    assert ok and its > 5 and np.linalg.norm(b - M @ x) <= 1e-9 * np.linalg.norm(b)
    rng = np.random.default_rng(3)
    U, W = rng.normal(size=(80, 3)), rng.normal(size=(3, 80))
    x, its, ok = dense_gmres(np.eye(80) + U @ W / 80, rng.normal(size=80), rtol=1e-12)
    assert ok and its == 4          # the Krylov space of I + rank 3 is exhausted at 4 vectors


def test_zero_rhs_and_an_unreachable_tolerance_are_reported():
    M, b = _system(50, 0.5)
    x, its, ok = dense_gmres(M, np.zeros(50))
    assert ok and its == 0 and not np.any(x)
    x, its, ok = dense_gmres(M, b, rtol=1e-12, restart=2, max_cycles=1)
    assert not ok and its == 2
