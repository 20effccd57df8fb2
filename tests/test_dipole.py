"""Tests of the mutual point-dipole solver (magflex.magnetics.dipole).

Every test compares against an independent truth: closed forms, a dense float64
reference assembled in tests/oracles.py from the textbook dipole tensor (forces from the
dipole field gradients), finite differences of the co-energy, symmetry, or the exact
multipole solver.
"""
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from magflex.design.materials import FrohlichKennelly, LinearMaterial
from magflex.design.particles import Particles
from magflex.errors import MagflexInputError
from magflex.fields import GradientField, UniformField
from magflex.magnetics import solve
from magflex.magnetics import dipole
from magflex.units import MU0

from oracles import dense_dipoles, mutual_dipole_pair

R = 180e-6
B0 = 0.1
H0 = B0 / MU0


def alpha(mu, r=R):
    return 4 * np.pi * r ** 3 * (mu - 1) / (mu + 2)


def cloud(n, phi=0.08, min_gap=0.1, seed=0, r=R):
    """Random non-overlapping centres at volume fraction ~phi (random sequential addition)."""
    rng = np.random.default_rng(seed)
    L = (n * 4 / 3 * np.pi * r ** 3 / phi) ** (1 / 3)
    pts = np.zeros((0, 3))
    dmin = r * (2 + min_gap)
    while len(pts) < n:
        c = rng.uniform(0, L, (4 * n, 3))
        keep = []
        for p in c:
            if len(keep) + len(pts) >= n:
                break
            if len(pts) and cKDTree(pts).query(p)[0] <= dmin:
                continue
            if keep and np.min(np.linalg.norm(np.array(keep) - p, axis=1)) <= dmin:
                continue
            keep.append(p)
        pts = np.concatenate([pts, np.array(keep).reshape(-1, 3)])
    return pts[:n]


def dense_reference(pos, radii, mu, H, G=None):
    return dense_dipoles(pos, radii, mu, H, G)


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# ---------------------------------------------------------------------------------------
def test_isolated_sphere_moment_exact():
    for mu, rad in ((1000.0, R), (5.0, 50e-6), (1.0, R)):
        p = Particles([[1e-3, 2e-3, -1e-3]], radius=rad, material=LinearMaterial(mu_r=mu))
        res = solve(p, UniformField("100 mT", direction=(1, 2, 2)), method="dipole")
        expected = alpha(mu, rad) * H0 * np.array([1, 2, 2]) / 3
        # a single sphere has no interaction: only round-off separates it from the closed form
        np.testing.assert_allclose(res.moments[0], expected, rtol=1e-13, atol=1e-30)
        assert res.converged
        np.testing.assert_allclose(res.forces, 0, atol=1e-30)


def test_isolated_saturating_sphere():
    mat = FrohlichKennelly(chi0=1000.0, Ms=2.15 / MU0)
    p = Particles([[0, 0, 0]], radius=R, material=mat)
    for B in (0.1, 2.0, 10.0):
        res = solve(p, UniformField(B, direction=(0, 0, 1)), method="dipole")
        # uniformly magnetised sphere: interior field h satisfies h + M(h)/3 = H0
        h = brentq(lambda x: x + mat.M(x) / 3 - B / MU0, 0, B / MU0, xtol=1e-14, rtol=1e-15)
        m_exact = 4 / 3 * np.pi * R ** 3 * mat.M(h)
        # the per-sphere Newton solve converges to 1e-14; saturation_rtol 1e-6 only applies
        # to the (here trivial) mutual loop (measured 6.4e-15)
        np.testing.assert_allclose(res.moments[0, 2], m_exact, rtol=5e-14, atol=0)
        assert res.converged


@pytest.mark.parametrize("gap_R", [0.5, 30.0])
def test_two_spheres_closed_form(gap_R):
    mu = 1000.0
    d = (2 + gap_R) * R
    a = alpha(mu)
    p = Particles([[0, 0, 0], [d, 0, 0]], radius=R, material=LinearMaterial(mu_r=mu))
    k = a / (4 * np.pi * d ** 3)
    (m_par, F_par), (m_perp, F_perp) = mutual_dipole_pair(a, H0, d)
    # the model's own closed form holds to the solve tolerance 1e-13 (measured 3e-16);
    # F ~ m^2 doubles the relative error
    # parallel: mutual induction m = a (H0 + 2 m/(4 pi d^3)); force -3 mu0 m^2/(2 pi d^4)
    res = solve(p, UniformField(B0, direction=(1, 0, 0)), method="dipole", rtol=1e-13)
    np.testing.assert_allclose(res.moments[:, 0], m_par, rtol=1e-13, atol=0)
    np.testing.assert_allclose(res.forces[1, 0], F_par, rtol=2e-13, atol=0)
    np.testing.assert_allclose(res.forces[0, 0], -F_par, rtol=2e-13, atol=0)
    # perpendicular: m = a (H0 - m/(4 pi d^3)); repulsion +3 mu0 m^2/(4 pi d^4)
    res = solve(p, UniformField(B0, direction=(0, 0, 1)), method="dipole", rtol=1e-13)
    np.testing.assert_allclose(res.moments[:, 2], m_perp, rtol=1e-13, atol=0)
    np.testing.assert_allclose(res.forces[1, 0], F_perp, rtol=2e-13, atol=0)
    np.testing.assert_allclose(res.forces[:, 2], 0, atol=1e-12 * abs(res.forces[1, 0]))
    if gap_R > 10:  # far apart: isolated moments a H0 miss the mutual induction, -2k + 3k^2
        F_iso = 3 * MU0 * (a * H0) ** 2 / (4 * np.pi * d ** 4)
        assert res.forces[1, 0] / F_iso - 1 == pytest.approx(-2 * k, rel=1e-4)


def test_newton_third_law_and_sphere_torques():
    pos = cloud(40, seed=1)
    p = Particles(pos, radius=R, material="iron-linear")
    res = solve(p, UniformField("100 mT", direction=(0.2, 0.5, 1)), method="dipole")
    scale = np.abs(res.forces).sum()
    # pair forces cancel exactly in exact arithmetic: round-off (measured 7e-17)
    assert np.linalg.norm(res.forces.sum(axis=0)) < 1e-15 * scale
    # isotropic spheres: m parallel to H_loc, so mu0 m x H_loc vanishes up to the residual
    # of the default solve (4.7e-11; measured 1.25e-10 of mu0 m H0)
    Tscale = MU0 * np.abs(res.moments).max() * H0
    assert res.residual < 1e-10
    assert np.abs(res.sphere_torques).max() < 3e-10 * Tscale
    # rigid assembly in a uniform field: the mutual (internal) torques cancel, so the
    # total torque about any point is mu0 (sum m) x H0
    Hvec = H0 * np.array([0.2, 0.5, 1]) / np.linalg.norm([0.2, 0.5, 1])
    expected = MU0 * np.cross(res.moments.sum(axis=0), Hvec)
    # (measured 1.9e-13: the sphere torques above, relative to a total 1e3 times smaller)
    np.testing.assert_allclose(res.torque, expected, rtol=0, atol=5e-13 * np.abs(expected).max())


def test_force_is_coenergy_derivative():
    pos = cloud(5, phi=0.15, min_gap=0.3, seed=3)
    mat = LinearMaterial(mu_r=1000.0)
    f = UniformField("100 mT", direction=(0.3, -0.2, 1))

    def W(x):
        return solve(Particles(x, radius=R, material=mat), f, method="dipole", rtol=1e-14).coenergy

    res = solve(Particles(pos, radius=R, material=mat), f, method="dipole", rtol=1e-14)
    h = 1e-4 * R
    Fmax = np.abs(res.forces).max()
    for i in (0, 3):
        for a in range(3):
            xp, xm = pos.copy(), pos.copy()
            xp[i, a] += h
            xm[i, a] -= h
            dW = (W(xp) - W(xm)) / (2 * h)
            # central difference: truncation (h/d)^2 ~ 1e-8 times the relative third
            # derivative, round-off ~1e-14 W/(h F) ~ 1e-9 (measured 1.2e-9)
            assert abs(dW - res.forces[i, a]) < 4e-9 * Fmax, (i, a, dW, res.forces[i, a])


def test_rotation_invariance():
    pos = cloud(25, seed=4)
    p = Particles(pos, radius=R, material="iron-linear")
    d = np.array([0.1, 0.3, 1.0])
    res = solve(p, UniformField("50 mT", direction=d), method="dipole", rtol=1e-12)
    Q = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    c = np.array([1e-3, -2e-3, 5e-4])
    pr = Particles(pos @ Q.T + c, radius=R, material="iron-linear")
    rr = solve(pr, UniformField("50 mT", direction=Q @ d), method="dipole", rtol=1e-12)
    # the physics is frame independent; Krylov iterates of a rotated system are the rotated
    # iterates, so what is left is round-off (measured 6.6e-16, 2e-15, 1.2e-16)
    assert rel(rr.moments, res.moments @ Q.T) < 1e-14
    assert rel(rr.forces, res.forces @ Q.T) < 1e-14
    assert abs(rr.coenergy - res.coenergy) < 1e-14 * abs(res.coenergy)


def test_dipole_vs_multipole_gap_dependence():
    gaps = [20.0, 10.0, 5.0, 2.0, 1.0, 0.5, 0.2]
    errs, ratios = [], []
    f = UniformField("100 mT", direction=(1, 0, 0))
    for g in gaps:
        p = Particles.row(2, f"{g} R", material="iron-linear")
        fd = solve(p, f, method="dipole", rtol=1e-13).forces[1, 0]
        fm = solve(p, f, method="multipole", rtol=1e-10).forces[1, 0]
        errs.append(abs(fd - fm) / abs(fm))
        ratios.append(fm / fd)
    # far field: mutual dipoles miss the induced quadrupoles, a relative (R/d)^5 correction
    # to the force (measured log-log slopes -5.02 (20R-10R) and -5.06 (10R-5R); 4.9e-5 at 10R)
    d = np.array(gaps[:3]) + 2.0
    slopes = np.diff(np.log(errs[:3])) / np.diff(np.log(d))
    np.testing.assert_allclose(slopes, -5.0, rtol=0, atol=0.15)
    # the point-dipole error grows monotonically as the gap closes
    assert all(e2 > e1 for e1, e2 in zip(errs, errs[1:])), errs
    # GUIDE sec. 2 says the dipole model underestimates the attraction ~3x at 0.2R for
    # mu_r 1000.  That figure (2.79 here) belongs to the *isolated-moment* formula
    # -3 mu0 (alpha H0)^2/(2 pi d^4); the self-consistent (mutual) dipoles recover part of
    # the enhancement and are short by 1.84x (README).  Both against the exact multipole
    # force (measured 2.7917 and 1.8440).
    d02 = 2.2 * R
    f_iso = 3 * MU0 * (alpha(1000.0) * H0) ** 2 / (2 * np.pi * d02 ** 4)
    assert gaps[-1] == 0.2
    assert abs(fm) / f_iso == pytest.approx(2.79, abs=0.005)
    assert ratios[-1] == pytest.approx(1.84, abs=0.005)


def test_dense_reference_and_chunking():
    pos = cloud(60, seed=5)
    radii = np.where(np.arange(60) % 3 == 0, 0.8 * R, R)
    mats = [LinearMaterial(mu_r=1000.0) if k % 2 else LinearMaterial(mu_r=50.0) for k in range(60)]
    p = Particles(pos, radius=list(radii), material=mats)
    f = GradientField.axial("80 mT", direction=(0.2, 0.1, 1), gradient="5 T/m", axis=(0, 0, 1),
                            origin=pos.mean(axis=0))
    m_ref, F_ref = dense_reference(pos, radii, np.array([m.mu_r for m in mats]),
                                   f.H(pos), f.grad_H(pos))
    base = solve(p, f, method="dipole", rtol=1e-12, chunk=60)  # one block = unchunked
    for kw in (dict(chunk=7), dict(chunk=1), dict(chunk=13, near_field=0.0),
               dict(chunk=13, memory_limit="5 MB")):  # last one: blocks recomputed, not stored
        r = solve(p, f, method="dipole", rtol=1e-12, **kw)
        # same operator in a different block order: round-off only (measured 1.3e-15
        # moments, 3.2e-14 forces)
        assert rel(r.moments, base.moments) < 1e-13, kw
        assert rel(r.forces, base.forces) < 1e-13, kw
    # the dense reference is an independent implementation; rtol 1e-12 (measured 8.9e-13
    # moments, 2.1e-12 forces)
    assert rel(base.moments, m_ref) < 5e-12
    assert rel(base.forces, F_ref) < 5e-12


def test_float32_far_field_accuracy():
    pos = cloud(700, seed=6)
    p = Particles(pos, radius=R, material="iron-linear")
    f = UniformField("100 mT", direction=(0, 0, 1))
    m_ref, F_ref = dense_reference(pos, np.full(700, R), np.full(700, 1000.0), f.H(pos))
    # float64 at the default rtol (README: error 1e-10 at N = 1e4; measured here 3.8e-10
    # moments, 3.2e-10 forces)
    r = solve(p, f, method="dipole")
    assert r.converged and rel(r.moments, m_ref) < 1e-9 and rel(r.forces, F_ref) < 1e-9
    r = solve(p, f, method="dipole", precision="float32", chunk=64)
    # float32 Krylov to the 2e-6 floor (README: 5e-6; measured 1.9e-6 both)
    assert r.info["precision"] == "float32" and r.converged
    assert rel(r.moments, m_ref) < 5e-6 and rel(r.forces, F_ref) < 5e-6
    # explicit tight tol: mixed-precision refinement against float64 residuals
    r = solve(p, f, method="dipole", precision="float32", chunk=64, rtol=1e-10)
    assert r.converged and r.info["refinements"] >= 1 and r.residual <= 1e-9
    # left: float32 storage of the far weights (1e-7 per pair) bounds the agreement
    # (measured 1.9e-9 moments, 3.3e-9 forces)
    assert rel(r.moments, m_ref) < 1e-8 and rel(r.forces, F_ref) < 1e-8


def test_gradient_field_single_sphere():
    x0 = np.array([3e-4, -2e-4, 1e-4])
    f = GradientField.axial("100 mT", direction=(0, 0, 1), gradient="2 T/m", axis=(0, 0.6, 0.8))
    p = Particles([x0], radius=R, material="iron-linear")
    res = solve(p, f, method="dipole")
    m = alpha(1000.0) * f.H(x0[None])[0]
    F = MU0 * f.grad_H(x0[None])[0] @ m  # mu0 (m . grad) H, grad[i, j] = dH_i/dx_j
    # a single sphere: round-off (measured 1.5e-16, 2e-16)
    np.testing.assert_allclose(res.moments[0], m, rtol=1e-14, atol=0)
    np.testing.assert_allclose(res.forces[0], F, rtol=0, atol=1e-14 * np.abs(F).max())


def test_small_clusters_are_solved_directly_and_agree_with_the_iterative_path():
    from magflex.magnetics.dipole import DIRECT_N

    for mat in ("iron-linear", "iron"):
        p = Particles(cloud(40, phi=0.2, seed=3), radius=R, material=mat)
        d = solve(p, UniformField("300 mT", [1, 0.2, 0.1]), method="dipole")
        it = solve(p, UniformField("300 mT", [1, 0.2, 0.1]), method="dipole", near_field=8.0)
        assert d.info["solver"] == "direct" and it.info["solver"] == "cg" and 40 <= DIRECT_N
        assert d.converged and d.residual < 1e-13
        scale = np.abs(it.forces).max()
        assert np.abs(d.forces - it.forces).max() < 1e-8 * scale         # CG at rtol 1e-10
        np.testing.assert_allclose(d.moments, it.moments, rtol=1e-8, atol=1e-8 * np.abs(it.moments).max())


def test_non_convergence_is_reported_not_raised():
    pos = cloud(200, phi=0.2, seed=7)
    p = Particles(pos, radius=R, material="iron-linear")
    # (near_field given: the iterative path; with the defaults N <= DIRECT_N is solved by LU)
    res = solve(p, UniformField("100 mT"), method="dipole", max_iter=2, near_field=8.0)
    assert not res.converged and "not converged" in res.message
    assert np.all(np.isfinite(res.forces))


def test_zero_field():
    p = Particles.row(3, "1 R", material="iron-linear")
    res = solve(p, UniformField(0.0), method="dipole")
    assert res.converged and not np.any(res.moments) and res.coenergy == 0.0


@pytest.mark.parametrize("kw", [dict(rtol=0.0), dict(rtol=2.0), dict(precision="half"),
                                dict(memory_limit="lots"), dict(memory_limit=-1),
                                dict(chunk=0), dict(max_iter=0), dict(near_field=-1.0),
                                dict(progress="yes"), dict(max_refine=-1),
                                dict(memory_limit="1 kB")])
def test_bad_options(kw):
    p = Particles.row(2, "1 R", material="iron-linear")
    with pytest.raises(MagflexInputError):
        solve(p, UniformField("100 mT"), method="dipole", **kw)


def test_bad_inputs():
    with pytest.raises(MagflexInputError):
        dipole.solve(np.zeros((2, 3)), UniformField("100 mT"))
    with pytest.raises(MagflexInputError):
        solve(Particles.row(2, "1 R"), UniformField("100 mT"), method="dipole", degree=3)
    assert dipole.parse_memory("1.5 GiB") == int(1.5 * 2 ** 30)
    assert dipole.parse_memory("2GB") == 2_000_000_000
