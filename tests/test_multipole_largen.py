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
    pos = np.array([[0, 0, 0], [2.5, 0, 0], [6, 0, 0], [40, 0, 0.0]])
    ii, jj, lp = lg.pair_degrees(pos, np.ones(4), 1e-4)
    deg = {(i, j): l for i, j, l in zip(ii, jj, lp)}
    assert deg[(0, 1)] > deg[(0, 2)] > deg[(0, 3)] == 1
    assert all(deg[(i, j)] == deg[(j, i)] for i, j in deg)


def test_options_are_checked():
    p = mf.Particles(cloud(5, 0.03, 1), radius=R, material="iron")
    with pytest.raises(MagflexInputError, match="Input interactions must be one of"):
        mf.solve_magnetics(p, FIELD, interactions="fast")
    with pytest.raises(MagflexInputError, match="Input stiffness must be False"):
        mf.solve_magnetics(p, FIELD, interactions="truncated", stiffness=True)
    # auto: the exact operator below AUTO_TRUNCATED_N spheres
    assert mf.solve_magnetics(p, FIELD, rtol=1e-3).info["interactions"] == "exact"
