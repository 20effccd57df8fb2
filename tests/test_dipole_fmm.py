"""Tests of the fast multipole operator of the point-dipole solver (operator="fmm").

Truths: the direct pair sums written here from the textbook dipole field and its gradient
(tests/oracles.py), the dense operator (itself checked against a dense linear solve in
test_dipole.py), closed forms for one and two spheres, Newton's third law and rotation
covariance.  Sizes are chosen so that FMM3D really uses its expansions (at N of a few
thousand and tight eps it sums everything directly, which would test nothing).
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from magflex.design.materials import FrohlichKennelly, LinearMaterial
from magflex.design.particles import Particles
from magflex.errors import MagflexInputError
from magflex.fields import GradientField, UniformField
from magflex.magnetics import dipole, solve
from magflex.magnetics import dipole_fmm
from magflex.magnetics.dipole_fmm import dipole_fields_and_forces, fmm_eps
from magflex.units import MU0

from oracles import dipole_field_gradient, mutual_dipole_pair

R = 180e-6
H0 = 0.1 / MU0


def cloud(n, phi=0.15, min_gap=0.5, seed=0, r=R):
    """Random non-overlapping centres (surface gaps >= min_gap r) at volume fraction phi:
    random sequential addition in batches with k-d trees."""
    rng = np.random.default_rng(seed)
    L = (n * 4 / 3 * np.pi * r ** 3 / phi) ** (1 / 3)
    dmin = r * (2 + min_gap)
    pts = np.zeros((0, 3))
    while len(pts) < n:
        c = rng.uniform(0, L, (max(2 * (n - len(pts)), 16), 3))
        if len(pts):
            c = c[cKDTree(pts).query(c)[0] > dmin]
        keep = np.ones(len(c), bool)
        for i, j in cKDTree(c).query_pairs(dmin, output_type="ndarray"):
            if keep[i] and keep[j]:
                keep[j] = False
        pts = np.concatenate([pts, c[keep]])[:n]
    return pts


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def direct_sums(y, m, targets):
    """Field and (m_i . grad) H of all other dipoles at the target indices, summed pair
    by pair from the closed-form field and its gradient."""
    H, F = np.zeros((len(targets), 3)), np.zeros((len(targets), 3))
    for k, i in enumerate(targets):
        others = np.arange(len(y)) != i
        r, mj = y[i] - y[others], m[others]
        d2 = np.sum(r * r, axis=1)[:, None]
        rm = np.sum(r * mj, axis=1)[:, None]
        H[k] = np.sum(3 * r * rm / d2 ** 2.5 - mj / d2 ** 1.5, axis=0) / (4 * np.pi)
        F[k] = dipole_field_gradient(r, mj).sum(axis=0) @ m[i]
    return H, F


# ---------------------------------------------------------------------------------------
def test_operator_against_direct_sums():
    n = 2000
    y = cloud(n, seed=1, r=1.0)
    m = np.random.default_rng(2).normal(size=(n, 3))
    targets = np.random.default_rng(3).choice(n, 200, replace=False)
    H_ref, F_ref = direct_sums(y, m, targets)
    for eps in (1e-3, 1e-5):
        H, F = dipole_fields_and_forces(y, m, eps)
        eH, eF = rel(H[targets], H_ref), rel(F[targets], F_ref)
        # FMM3D's eps is close to a max-norm relative bound (measured here 3.6e-4/2.4e-4
        # at eps 1e-3, 2.8e-6/2.8e-6 at 1e-5; up to 1.7 eps seen on other clouds); above
        # round-off: the expansions were used (a direct sum would agree to 1e-14)
        assert 1e-12 < eH < 3 * eps and 1e-12 < eF < 3 * eps, (eps, eH, eF)


def test_fmm_solve_matches_dense_operator():
    n = 2000
    pos = cloud(n, seed=4)
    radii = np.where(np.arange(n) % 4 == 0, 0.8 * R, R)
    mats = [LinearMaterial(mu_r=1000.0) if k % 3 else LinearMaterial(mu_r=50.0) for k in range(n)]
    p = Particles(pos, radius=list(radii), material=mats)
    f = GradientField.axial("80 mT", direction=(0.2, 0.1, 1), gradient="5 T/m", axis=(0, 0, 1),
                            origin=pos.mean(axis=0))
    ref = solve(p, f, method="dipole", operator="dense", rtol=1e-12, precision="float64")
    for rtol in (1e-3, 1e-4):
        r = solve(p, f, method="dipole", operator="fmm", rtol=rtol)
        assert r.converged and r.residual <= rtol
        assert r.info["operator"] == "fmm"
        k = r.info["fmm_tightenings"]
        assert r.info["fmm_eps"] == pytest.approx(fmm_eps(rtol) / dipole_fmm.FMM_TIGHTEN ** k,
                                                  rel=1e-12)
        assert r.info["sampled_residual"] <= rtol
        assert r.info["sampled_force_error"] <= dipole_fmm.FORCE_TOL_FACTOR * rtol
        # max-norm errors of a few rtol for the moments, up to the forces' 10 rtol target
        # (measured: moments 6.7e-4 / 1.3e-4, forces 1.1e-3 / 6.2e-4, co-energy 5.3e-7 /
        # 4.9e-7 at rtol 1e-3 / 1e-4); the assembly torque is the applied field's, free
        # of the FMM's error in the pair terms (measured 9.5e-4 / 1.1e-4)
        assert rel(r.moments, ref.moments) < 5 * rtol, rtol
        assert rel(r.forces, ref.forces) < dipole_fmm.FORCE_TOL_FACTOR * rtol, rtol
        assert r.coenergy == pytest.approx(ref.coenergy, rel=rtol, abs=0)
        assert rel(r.torque, ref.torque) < 5 * rtol


def test_sampled_check_estimates_the_exact_residual():
    """The check's residual estimate against the exact-operator residual over every sphere
    (the test's own direct sums), and the check's direct sums against them."""
    n = 2000
    pos = cloud(n, seed=9)
    p = Particles(pos, radius=R, material=LinearMaterial(mu_r=1000.0))
    f = UniformField("100 mT", direction=(0.3, 0, 1))
    H0v = f.H(pos[:1])[0]
    alpha = 4 * np.pi * R ** 3 * 999 / 1002
    for rtol in (1e-3, 1e-4, 1e-6):
        r = solve(p, f, method="dipole", operator="fmm", rtol=rtol)
        y, m = pos / R, r.moments / R ** 3
        H, _ = direct_sums(y, m, np.arange(n))
        exact = np.linalg.norm(m - alpha / R ** 3 * (H0v + H)) / np.linalg.norm(
            np.broadcast_to(alpha / R ** 3 * H0v, (n, 3)))
        est = r.info["sampled_residual"]
        # an estimate from 48 of 2000 rows: within a factor 2 either way (measured
        # est / exact 0.96, 0.97, 0.81), and the exact residual itself within the target
        assert 0.5 * exact < est < 2 * exact, (rtol, est, exact)
        assert exact < 1.5 * rtol
    sample = np.array([3, 500, 1999])
    mm = np.random.default_rng(3).normal(size=(n, 3))
    Hd, Fd = dipole_fmm.direct_sums(y, mm, sample)
    Ho, Fo = direct_sums(y, mm, sample)
    assert rel(Hd, Ho) < 1e-12 and rel(Fd, Fo) < 1e-12


def test_failed_check_tightens_the_fmm_or_reports_not_converged(monkeypatch):
    n = 2000
    pos = cloud(n, seed=10)
    p = Particles(pos, radius=R, material="iron-linear")
    f = UniformField("100 mT", direction=(0, 0, 1))
    ref = solve(p, f, method="dipole", operator="dense", rtol=1e-12, precision="float64")
    rtol = 1e-6
    # a first attempt far too loose for rtol (eps 1e-2): the check must catch it
    monkeypatch.setattr(dipole_fmm, "FMM_EPS_RATIO", 1e4)
    r = solve(p, f, method="dipole", operator="fmm", rtol=rtol)
    assert r.converged and r.info["fmm_tightenings"] >= 1, r.message
    assert r.info["fmm_eps"] < 1e-2 and r.info["sampled_residual"] <= rtol
    assert rel(r.moments, ref.moments) < 5 * rtol
    # no tightening allowed: the same failed check is reported, not hidden
    monkeypatch.setattr(dipole_fmm, "FMM_MAX_TIGHTEN", 0)
    bad = solve(p, f, method="dipole", operator="fmm", rtol=rtol)
    assert not bad.converged and bad.status == "not_converged"
    assert bad.info["sampled_residual"] > rtol and "not converged" in bad.message
    assert rel(bad.moments, ref.moments) > 5 * rtol  # the check was right to fail it


def test_saturating_cloud_matches_dense():
    n = 1500
    pos = cloud(n, seed=5)
    mat = FrohlichKennelly(chi0=1000.0, Ms=2.15 / MU0)
    p = Particles(pos, radius=R, material=mat)
    f = UniformField("1 T", direction=(0, 0, 1))  # deep into saturation: mu_eff << chi0
    ref = solve(p, f, method="dipole", operator="dense", rtol=1e-9, precision="float64",
                saturation_rtol=1e-8)
    r = solve(p, f, method="dipole", operator="fmm", rtol=1e-3, saturation_rtol=1e-8)
    assert r.converged and r.info["saturation_iterations"] >= 2
    mu_r, mu_ref = r.info["mu_effective"], ref.info["mu_effective"]
    assert np.max(mu_ref) < 50  # the test is about saturation (measured max 13.6)
    # (measured 3.3e-4 mu, 4.2e-4 moments, 6.1e-4 forces)
    assert rel(mu_r, mu_ref) < 5e-3
    assert rel(r.moments, ref.moments) < 5e-3 and rel(r.forces, ref.forces) < 5e-3


def test_newton_third_law_and_rotation():
    n = 3000
    pos = cloud(n, seed=6)
    d = np.array([0.1, 0.3, 1.0])
    f = UniformField("100 mT", direction=d)
    rtol = 1e-4
    res = solve(Particles(pos, radius=R, material="iron-linear"), f, method="dipole",
                operator="fmm", rtol=rtol)
    # in a uniform field the pair forces cancel: the FMM's error in their sum is removed,
    # so the total is round-off (the forces themselves still carry the FMM error)
    scale = np.abs(res.forces).sum()
    assert np.linalg.norm(res.forces.sum(axis=0)) < 1e-13 * scale
    # rotating cloud and field rotates the moments and forces; FMM3D builds a different
    # tree for the rotated cloud, so they agree to the FMM and Krylov errors, not round-off
    # (measured 2.7e-4, 1.4e-3, co-energy 8.8e-7)
    Q = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    rot = solve(Particles(pos @ Q.T + 1e-3, radius=R, material="iron-linear"),
                UniformField("100 mT", direction=Q @ d), method="dipole", operator="fmm",
                rtol=rtol)
    assert rel(rot.moments, res.moments @ Q.T) < 5 * rtol
    assert rel(rot.forces, res.forces @ Q.T) < 2 * dipole_fmm.FORCE_TOL_FACTOR * rtol
    assert rot.coenergy == pytest.approx(res.coenergy, rel=0.1 * rtol, abs=0)


def test_closed_forms():
    mu = 1000.0
    a = 4 * np.pi * R ** 3 * (mu - 1) / (mu + 2)
    # an isolated sphere: m = 4 pi R^3 beta H0, no force (round-off only)
    one = solve(Particles([[1e-3, 0, 0]], radius=R, material=LinearMaterial(mu_r=mu)),
                UniformField("100 mT", direction=(1, 2, 2)), method="dipole", operator="fmm")
    np.testing.assert_allclose(one.moments[0], a * H0 * np.array([1, 2, 2]) / 3, rtol=1e-13)
    np.testing.assert_allclose(one.forces, 0, atol=1e-30)
    # two spheres along the field: mutual induction and attraction (N = 2: summed directly)
    d = 2.5 * R
    (m_par, F_par), _ = mutual_dipole_pair(a, H0, d)
    two = solve(Particles([[0, 0, 0], [d, 0, 0]], radius=R, material=LinearMaterial(mu_r=mu)),
                UniformField("100 mT", direction=(1, 0, 0)), method="dipole", operator="fmm",
                rtol=1e-10)
    np.testing.assert_allclose(two.moments[:, 0], m_par, rtol=1e-10)
    np.testing.assert_allclose(two.forces[1, 0], F_par, rtol=2e-10)
    np.testing.assert_allclose(two.forces[0, 0], -F_par, rtol=2e-10)


def test_auto_switches_at_threshold(monkeypatch):
    p = Particles(cloud(300, seed=7), radius=R, material="iron-linear")
    f = UniformField("100 mT")
    assert solve(p, f, method="dipole").info["operator"] == "dense"
    monkeypatch.setattr(dipole, "AUTO_FMM_N", 300)
    r = solve(p, f, method="dipole")
    assert r.info["operator"] == "fmm" and r.info["target_tol"] == dipole.FMM_DEFAULT_RTOL
    assert "FMM" in r.message and r.converged


@pytest.mark.parametrize("kw", [dict(operator="fast"), dict(operator=None),
                                dict(operator="fmm", chunk=16),
                                dict(operator="fmm", precision="float32"),
                                dict(operator="fmm", near_field=4.0),
                                dict(operator="fmm", memory_limit="1 kB"),
                                dict(operator="fmm", rtol=0.0)])
def test_bad_options(kw):
    p = Particles.row(3, "1 R", material="iron-linear")
    with pytest.raises(MagflexInputError, match="Input"):
        solve(p, UniformField("100 mT"), method="dipole", **kw)


def test_auto_keeps_dense_when_dense_options_given(monkeypatch):
    p = Particles(cloud(300, seed=8), radius=R, material="iron-linear")
    monkeypatch.setattr(dipole, "AUTO_FMM_N", 300)
    for kw in (dict(chunk=64), dict(precision="float32"), dict(near_field=4.0)):
        assert solve(p, UniformField("100 mT"), method="dipole", **kw).info["operator"] == "dense"
    assert solve(p, UniformField(0.0), method="dipole").info["operator"] == "fmm"
