"""The truncated pair operator of the multipole solver (interactions="truncated", module
magflex.magnetics.largen) against the exact operator: its pieces to round-off, the
solutions on random clouds within rtol, conservation laws, covariance and convergence."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magflex as mf
from magflex.errors import MagflexInputError
from magflex.magnetics import harmonics as hm
from magflex.magnetics import largen as lg
from magflex.magnetics.multipole import _Interactions

from conftest import R

FIELD = mf.UniformField("100 mT", [1, 0.3, 0.5])


def cloud(N, phi, seed, gap=0.5):
    """Random sequential addition of N centres in a cube at volume fraction phi with surface
    gaps >= gap (units of R), in metres."""
    rng = np.random.default_rng(seed)
    side = (N * 4 / 3 * np.pi / phi) ** (1 / 3)
    pts = np.empty((0, 3))
    while len(pts) < N:
        x = rng.uniform(0, side, 3)
        if len(pts) == 0 or np.min(np.linalg.norm(pts - x, axis=1)) >= 2 + gap:
            pts = np.vstack([pts, x])
    return pts * R


def rel_err(a, b):
    """Largest per-sphere vector error relative to the largest reference vector."""
    return np.linalg.norm(a - b, axis=1).max() / np.linalg.norm(b, axis=1).max()


def random_real_coeffs(rng, N, L):
    c = np.zeros((N, L + 1, 2 * L + 1), complex)
    for n in range(1, L + 1):
        for m in range(n + 1):
            z = rng.normal(size=N) + (1j * rng.normal(size=N) if m else 0)
            c[:, n, L + m] = z
            c[:, n, L - m] = (-1) ** m * np.conj(z)
    return c


def test_dipole_far_field_equals_exact_reexpansion():
    # dipole sources, targets to degree 2 (field and gradient), unequal radii: the dense
    # Cartesian far-field matrices against rotate-translate-rotate (measured 1.9e-15)
    rng = np.random.default_rng(2)
    pos, radii = rng.normal(size=(6, 3)) * 4, rng.uniform(0.7, 1.3, 6)
    a = np.zeros((6, 2, 3), complex)
    a[:, 1] = hm.l1_from_vector(rng.normal(size=(6, 3)))
    exact = _Interactions(pos, radii, collinear=False).total(a, 2)
    trunc = lg.TruncatedInteractions(pos, radii, rtol=1e-4, full_degree=99, tol_factor=1e9)  # all far
    assert trunc.counts(2) == {1: 30}
    np.testing.assert_allclose(trunc.total(a, 2)[:, 1:], exact[:, 1:], rtol=0,
                               atol=1e-13 * np.abs(exact).max())


@pytest.mark.parametrize("ls,lt", [(2, 3), (5, 6), (9, 10)])
def test_closed_form_blocks_equal_rotations(ls, lt):
    # T = c Y_(n+k)^(m-m') / d^(n+k+1) with the radius factors, in the real basis, for
    # both orders of each pair, against the exact operator on real potentials (measured
    # <= 4e-13 of the largest entry)
    rng = np.random.default_rng(ls)
    pos, radii = rng.normal(size=(5, 3)) * 5, rng.uniform(0.8, 1.2, 5)
    a = random_real_coeffs(rng, 5, ls)
    exact = _Interactions(pos, radii, collinear=False).total(a, lt)
    trunc = lg.TruncatedInteractions(pos, radii, rtol=1e-4, full_degree=99)
    ii, jj = np.triu_indices(5, 1)
    trunc.n_far, trunc.classes, trunc._blocks = 0, [(ls, ii, jj)], {}
    got = trunc.total(a, lt)                  # the class of degree ls: targets to ls + 1 = lt
    np.testing.assert_allclose(got[:, 1:], exact[:, 1:], rtol=0, atol=1e-12 * np.abs(exact).max())
    # the real-basis blocks are real: the imaginary part dropped is round-off
    T0 = lg.pair_blocks(pos / radii.max(), ii, jj, ls, lt)
    At, As = lg.real_basis(lt), lg.real_basis(ls)
    full = np.einsum("ab,bcp,dc->pad", At, T0, As.conj())
    assert np.abs(full.imag).max() < 1e-12 * np.abs(full).max()


@pytest.fixture(scope="module")
def dilute():
    """40 saturating iron spheres at volume fraction 0.03 (so that far pairs exist), and the
    exact operator's answer at rtol 1e-6."""
    p = mf.Particles(cloud(40, 0.03, 5), radius=R, material="iron")
    return p, mf.solve_magnetics(p, FIELD, rtol=1e-6, interactions="exact")


@pytest.mark.parametrize("case", ["dilute-saturating", "dense-linear"])
def test_truncated_matches_exact_on_random_clouds(case, dilute):
    # the truncated operator (point dipoles for the far pairs, lower degrees in between)
    # against the exact operator converged to 1e-6.  Claimed: forces and moments
    # within rtol = 1e-4 of the largest; measured 1.5e-5 / 1.1e-5 (forces), 1.4e-6 / 1.8e-6
    # (moments), 5e-6 / 7e-6 (assembly torque).  Two-sided: the truncation is real (far
    # pairs exist and the answers differ)
    if case == "dilute-saturating":
        p, re = dilute
    else:
        p = mf.Particles(cloud(45, 0.1, 6), radius=R, material="iron-linear")
        re = mf.solve_magnetics(p, FIELD, rtol=1e-6, interactions="exact")
    rt = mf.solve_magnetics(p, FIELD, rtol=1e-4, interactions="truncated")
    assert rt.converged and rt.info["interactions"] == "truncated" and re.info["interactions"] == "exact"
    # pairs below the solver's degree (and, in the dilute cloud, point dipoles)
    assert min(rt.info["pair_degrees"]) < rt.degree
    assert case == "dense-linear" or rt.info["pair_degrees"][1] > 0
    eF, em = rel_err(rt.forces, re.forces), rel_err(rt.moments, re.moments)
    assert 1e-7 < eF < 1e-4, eF
    assert 1e-8 < em < 1e-4, em
    # the assembly torque, against the torque scale max|F| times the cloud's extent
    scale = np.linalg.norm(re.forces, axis=1).max() * np.ptp(p.positions, axis=0).max()
    assert np.linalg.norm(rt.torque - re.torque) < 1e-4 * scale


# rtol 1e-4: the blocks are stored in float32 (largen.FLOAT32_MIN_TOL), so the symmetries
# hold to its rounding; rtol 1e-5: float64 storage, round-off
SYMMETRY = [(1e-4, 1e-6, 2e-6, 2e-7), (1e-5, 1e-12, 1e-10, 1e-10)]


@pytest.mark.parametrize("rtol, third_law, rot_F, rot_m", SYMMETRY)
def test_newton_third_law_uniform_field(rtol, third_law, rot_F, rot_m):
    # each pair is truncated the same way in both orders (symmetric degrees, symmetric far
    # field), so the pair forces still cancel: round-off (measured 1.1e-15 of the largest in
    # float64, 7.3e-8 with float32 blocks)
    p = mf.Particles(cloud(40, 0.03, 7), radius=R, material="iron")
    r = mf.solve_magnetics(p, FIELD, rtol=rtol, interactions="truncated")
    assert np.abs(r.forces.sum(axis=0)).max() < third_law * np.abs(r.forces).max()


@pytest.mark.parametrize("rtol, third_law, rot_F, rot_m", SYMMETRY)
def test_rotational_covariance(rtol, third_law, rot_F, rot_m):
    # pair degrees depend on distances only and every piece is covariant: the rotated
    # problem is the same one up to round-off (measured in float64 4.8e-15 forces, 1e-15
    # moments; with float32 blocks 1.9e-7 and 1.6e-8; the GMRES iterates rotate with it)
    pos = cloud(40, 0.03, 8)
    Q = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    r0 = mf.solve_magnetics(mf.Particles(pos, radius=R, material="iron"), FIELD, rtol=rtol,
                            interactions="truncated")
    r1 = mf.solve_magnetics(mf.Particles(pos @ Q.T, radius=R, material="iron"),
                            mf.UniformField("100 mT", Q @ np.array([1, 0.3, 0.5])), rtol=rtol,
                            interactions="truncated")
    assert r0.degree == r1.degree
    assert rel_err(r1.forces, r0.forces @ Q.T) < rot_F
    assert rel_err(r1.moments, r0.moments @ Q.T) < rot_m


def test_error_falls_with_rtol(dilute):
    # the truncated answer converges to the exact one as rtol falls, each within its rtol
    # (measured 1.6e-4, 1.5e-5, 1.5e-6 at rtol 1e-3, 1e-4, 1e-5, saturating iron)
    p, ref = dilute
    errs = [rel_err(mf.solve_magnetics(p, FIELD, rtol=t, interactions="truncated").forces, ref.forces)
            for t in (1e-3, 1e-4, 1e-5)]
    assert errs[0] > errs[1] > errs[2], errs
    assert all(e < t for e, t in zip(errs, (1e-3, 1e-4, 1e-5))), errs


def test_pair_degrees_fall_with_distance():
    # the estimate gives the closest pairs the highest degree and far ones point dipoles
    # (far pairs are not listed: l_p = 1)
    pos = np.array([[0, 0, 0], [2.5, 0, 0], [6, 0, 0], [40, 0, 0.0]])
    ii, jj, lp = lg.pair_degrees(pos, np.ones(4), 1e-4)
    deg = {(i, j): l for i, j, l in zip(ii, jj, lp)}
    assert deg[(0, 1)] > deg[(0, 2)] >= 2 and (0, 3) not in deg
    assert all(deg[(i, j)] == deg[(j, i)] for i, j in deg)


def all_pair_degrees(pos, R, rtol, tol_factor=lg.PAIR_TOL_FACTOR):
    """The error estimate of the largen docstring evaluated on every ordered pair (O(N^2))."""
    N = len(pos)
    ii, jj = np.nonzero(~np.eye(N, dtype=bool))
    d = np.linalg.norm(pos[ii] - pos[jj], axis=1)
    rho = np.exp(-np.arccosh(np.maximum(d / (R[ii] + R[jj]), 1 + 1e-12)))
    rho_nn = np.zeros(N)
    np.maximum.at(rho_nn, ii, rho)
    q = -np.log(rho * np.maximum(rho_nn[ii], rho_nn[jj]))
    lp = np.clip(np.ceil(np.log((d.min() / d) ** 4 / (tol_factor * rtol)) / q), 1, hm.MAX_DEGREE)
    return ii, jj, lp.astype(int)


@pytest.mark.parametrize("unequal", [False, True])
def test_pair_search_finds_every_pair_the_estimate_needs(unequal):
    # the k-d tree search within the bound's cutoff against the estimate on all N^2 pairs:
    # the same pairs with l_p >= 2 and the same degrees, with equal and unequal radii (the
    # nearest-neighbour factor then needs the ball search beyond the 8 nearest)
    rng = np.random.default_rng(5)
    pos = cloud(400, 0.1, 3) / R
    radii = rng.uniform(0.4, 1.6, 400) if unequal else np.ones(400)
    pos = pos * (1.6 if unequal else 1.0)   # keep the spheres apart at the larger radii
    for rtol in (1e-3, 1e-5):
        ii, jj, lp = lg.pair_degrees(pos, radii, rtol)
        ai, aj, al = all_pair_degrees(pos, radii, rtol)
        keep = al >= 2
        assert 0 < ii.size < ai.size
        np.testing.assert_array_equal(ii, ai[keep])
        np.testing.assert_array_equal(jj, aj[keep])
        np.testing.assert_array_equal(lp, al[keep])


def test_fmm_far_field_equals_dense_far_field(monkeypatch):
    # the far field as FMM3D over all pairs minus the near pairs' dipole terms, against
    # the dense far matrices: the operator on random coefficients and a whole solve
    # (measured: operator 1.1e-7 of its largest entry at FMM eps 1e-7 -- above round-off,
    # so FMM3D used its expansions; forces 5.6e-8 of the largest, float32 dense storage)
    N = 700
    pos = cloud(N, 0.1, 7)
    radii = np.full(N, R)
    rng = np.random.default_rng(8)
    a = random_real_coeffs(rng, N, 3)
    posn = pos / R
    dense = lg.TruncatedInteractions(posn, radii / R, rtol=1e-4, full_degree=99, linear_tol=1e-8)
    monkeypatch.setattr(lg, "FAR_DENSE_BYTES", 0)
    fmm = lg.TruncatedInteractions(posn, radii / R, rtol=1e-4, full_degree=99, linear_tol=1e-6)
    assert fmm.far_fmm and not dense.far_fmm and fmm.n_far == dense.n_far > N * (N - 1) // 3
    assert fmm.fmm_eps == pytest.approx(lg.FAR_FMM_EPS_FACTOR * 1e-6)
    td, tf = dense.total(a, 4), fmm.total(a, 4)
    err = np.abs(tf - td).max() / np.abs(td).max()
    assert 1e-12 < err < 1e-6, err
    p = mf.Particles(pos, radius=R, material="iron")
    r_f = mf.solve_magnetics(p, FIELD, rtol=1e-4, interactions="truncated")
    monkeypatch.setattr(lg, "FAR_DENSE_BYTES", 256 * 2 ** 20)
    r_d = mf.solve_magnetics(p, FIELD, rtol=1e-4, interactions="truncated")
    assert r_f.converged and r_d.converged and r_f.degree == r_d.degree
    assert rel_err(r_f.forces, r_d.forces) < 1e-6


def test_options_are_checked():
    p = mf.Particles(cloud(5, 0.03, 1), radius=R, material="iron")
    with pytest.raises(MagflexInputError, match="Input interactions must be one of"):
        mf.solve_magnetics(p, FIELD, interactions="fast")
    with pytest.raises(MagflexInputError, match="Input stiffness must be False"):
        mf.solve_magnetics(p, FIELD, interactions="truncated", stiffness=True)
    # auto: the exact operator below AUTO_TRUNCATED_N spheres
    assert mf.solve_magnetics(p, FIELD, rtol=1e-3).info["interactions"] == "exact"
