"""Exact multipole solver against closed forms, limits, conservation laws and
independent evaluations (co-energy derivative, Maxwell stress)."""
import numpy as np
import pytest
from scipy.special import sph_harm_y

import magflex as mf
from magflex.errors import MagflexInputError
from magflex.units import MU0

from conftest import R, beta, pair
from oracles import mutual_dipole_pair, saturating_sphere_moment, sphere_quadrature

B100 = mf.UniformField("100 mT", direction=[1, 0, 0])
H100 = 0.1 / MU0


def solve(p, f=B100, **kw):
    return mf.solve_magnetics(p, f, method="multipole", **kw)


def test_isolated_sphere_moment():
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000}))
    m_exact = 4 * np.pi * R ** 3 * beta(1000) * H100
    assert r.converged
    # exact: one degree-1 term (measured 1.5e-16)
    np.testing.assert_allclose(r.moments[0], [m_exact, 0, 0], rtol=0, atol=1e-13 * m_exact)
    np.testing.assert_array_equal(r.forces, 0)
    # co-energy of a sphere: (mu0/2) m H0 (measured 2.2e-16)
    np.testing.assert_allclose(r.coenergy, 0.5 * MU0 * m_exact * H100, rtol=1e-13, atol=0)


@pytest.mark.parametrize("direction,k,coef", [((1, 0, 0), 0, 4.0), ((0, 1, 0), 1, -2.0)],
                         ids=["parallel", "perpendicular"])
def test_dipole_limit_far_apart(direction, k, coef):
    # centre distance d = 42R.  Mutual point dipoles (each polarized by the applied field and
    # the other's dipole field) are exact up to the quadrupole terms, O((R/d)^5) ~ 1e-8
    # relative (measured 9.2e-8 parallel, 6.1e-8 perpendicular).  Isolated dipoles
    # (m = alpha H0) miss the mutual induction k = beta (R/d)^3: F/F_iso - 1 = +4k along
    # the line, -2k across it (measured +3.995 and -1.9985 (R/d)^3).
    d = 42 * R
    r = solve(pair(40.0), mf.UniformField("100 mT", direction=direction))
    alpha = 4 * np.pi * R ** 3 * beta(1000)
    m_mut, F_mut = mutual_dipole_pair(alpha, H100, d)[k]
    np.testing.assert_allclose(r.forces[1, 0], F_mut, rtol=2e-7, atol=0)
    np.testing.assert_allclose(r.forces[0, 0], -F_mut, rtol=2e-7, atol=0)
    np.testing.assert_allclose(r.moments[:, k], m_mut, rtol=1e-11, atol=0)   # measured 9e-13
    F_iso = (-3 if k == 0 else 1.5) * MU0 * (alpha * H100) ** 2 / (2 * np.pi * d ** 4)
    assert (r.forces[1, 0] / F_iso - 1) / (R / d) ** 3 == pytest.approx(coef, abs=0.02)


@pytest.mark.parametrize("gap", [0.05, 0.2, 1.0])
def test_newton_third_law_and_no_net_torque_uniform_field(gap):
    pos = np.array([[0, 0, 0], [2 + gap, 0.4, 0.1], [0.8, 2.3 + gap, -0.5]]) * R
    f = mf.UniformField("150 mT", direction=[1, 0.4, -0.3])
    r = solve(mf.Particles(pos, radius=R, material={"mu_r": 500}), f)
    assert r.converged
    Fmax = np.abs(r.forces).max()
    # the pair interactions of the truncated system cancel exactly: round-off
    # (measured 2.2e-15 of the largest force at gap 0.05R)
    assert np.abs(r.forces.sum(0)).max() < 2e-14 * Fmax
    # and so do their torques: the assembly torque is that of the applied field on the total
    # moment, mu0 (sum m) x H0 (measured 9.4e-15)
    T_field = MU0 * np.cross(r.moments.sum(0), f.H(pos)[0])
    np.testing.assert_allclose(r.torque, T_field, rtol=0, atol=5e-14 * np.abs(T_field).max())


def _coenergy(pos, f, degree, mu=1000.0, radii=R):
    return solve(mf.Particles(pos, radius=radii, material={"mu_r": mu}), f, degree=degree).coenergy


@pytest.mark.parametrize("config", ["row", "triangle", "unequal"])
def test_force_equals_coenergy_derivative(config):
    f = mf.UniformField("100 mT", direction=[1, 0.3, 0.2])
    radii = R
    if config == "row":
        pos = mf.Particles.row(3, "0.3 R", radius=R, direction=[1, 1, 0]).positions
    elif config == "triangle":
        pos = np.array([[0, 0, 0], [2.4, 0.3, 0], [1.1, 2.3, 0.4]]) * R
    else:
        radii = np.array([R, 0.6 * R])
        pos = np.array([[0, 0, 0], [1.9 * R, 0.5 * R, 0.2 * R]])
    r = solve(mf.Particles(pos, radius=radii, material={"mu_r": 1000}), f, rtol=1e-9)
    h = 1e-4 * R
    for k in range(3):
        e = np.zeros_like(pos)
        e[1, k] = h
        dW = (_coenergy(pos + e, f, r.degree, radii=radii) - _coenergy(pos - e, f, r.degree, radii=radii)) / (2 * h)
        # central difference error O(h^2 F'') ~ 1e-8 relative; solver 1e-9 (measured 2.9e-8
        # of the largest force, triangle)
        np.testing.assert_allclose(dW, r.forces[1, k], rtol=0, atol=1e-7 * np.abs(r.forces).max())


def _potential(a, A, Hs, Rad, x):
    """Total potential near one sphere (own outgoing + local regular), x in the sphere frame."""
    L = A.shape[0] - 1
    La = a.shape[0] - 1
    rr = np.linalg.norm(x, axis=-1) / Rad
    th, ph = np.arccos(x[:, 2] / (rr * Rad)), np.arctan2(x[:, 1], x[:, 0])
    tot = 0
    for n in range(1, L + 1):
        for m in range(-n, n + 1):
            Y = sph_harm_y(n, m, th, ph)
            if n <= La:
                tot = tot + a[n, m + La] * rr ** (-(n + 1)) * Y
            tot = tot + A[n, m + L] * rr ** n * Y
    return np.real(tot) * Hs * Rad


def test_maxwell_stress_force_equals_multipole_force():
    # a collinear pair along z (solver frame = global frame), field oblique to the axis
    p = mf.Particles.row(2, "1.0 R", radius=R, direction=[0, 0, 1], material={"mu_r": 200})
    f = mf.UniformField("100 mT", direction=[1, 0, 1])
    r = solve(p, f, rtol=1e-10)
    assert np.allclose(r.info["_frame"], np.eye(3))
    a, A, Hs = r.info["_a"][1], r.info["_A"][1], r.info["_Hs"]
    rho = 1.25 * R   # inside the gap (neighbour surface at 2R from this centre)
    L = A.shape[0] - 1
    # T.n has spherical degree <= 2(L + 1) + 1: the rule of degree 2 (L + 1) + 1 is exact
    pts, w = sphere_quadrature(L + 1)
    x = pts * rho
    h = 1e-5 * R
    H = np.stack([-(_potential(a, A, Hs, R, x + h * e) - _potential(a, A, Hs, R, x - h * e)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    Tn = MU0 * (H * np.sum(H * pts, axis=1)[:, None] - 0.5 * np.sum(H * H, axis=1)[:, None] * pts)
    F_stress = (Tn * w[:, None]).sum(0) * rho ** 2
    # quadrature exact for the band-limited field; finite differences O((h/rho)^2) ~ 6e-11
    # (measured 7e-11)
    np.testing.assert_allclose(F_stress, r.forces[1], rtol=0, atol=2e-10 * np.abs(r.forces[1]).max())


def test_rotation_invariance():
    pos = np.array([[0, 0, 0], [2.3, 0.2, 0], [1.0, 2.4, 0.3], [3.1, 2.2, -0.9]]) * R
    H = np.array([1.0, 0.2, -0.5])
    r0 = solve(mf.Particles(pos, radius=R, material={"mu_r": 800}),
               mf.UniformField("120 mT", direction=H), rtol=1e-8)
    from scipy.spatial.transform import Rotation
    Q = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    r1 = solve(mf.Particles(pos @ Q.T, radius=R, material={"mu_r": 800}),
               mf.UniformField("120 mT", direction=Q @ H), rtol=1e-8)
    # forces, moments and torque rotate with the assembly, the co-energy is invariant: the
    # solver works in pair frames, so the rotated problem is the same one up to round-off
    # (measured 1.6e-15, 2.6e-16, 2.1e-15, 2.2e-16)
    for a, b in ((r1.forces, r0.forces @ Q.T), (r1.moments, r0.moments @ Q.T), (r1.torque, Q @ r0.torque)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * np.abs(b).max())
    np.testing.assert_allclose(r1.coenergy, r0.coenergy, rtol=1e-14, atol=0)


def test_general_path_agrees_with_collinear_path():
    p = mf.Particles.row(4, "0.3 R", radius=R, direction=[1, 1, 0.5], material={"mu_r": 1000})
    r1 = solve(p, mf.UniformField("80 mT", direction=[1, 0.2, 0]), rtol=1e-8)
    pos = p.positions.copy()
    pos[1] += 1e-10 * R * np.array([0, 0, 1])  # off the line: the general GMRES path is taken
    r2 = solve(mf.Particles(pos, radius=R, material={"mu_r": 1000}),
               mf.UniformField("80 mT", direction=[1, 0.2, 0]), rtol=1e-8)
    assert r1.info["collinear"] and not r2.info["collinear"]
    # two different linear solvers (per-order LU along the axis, GMRES) on the same system,
    # both at the inner tolerance min(1e-10, 1e-3 rtol) = 1e-11: measured 3.1e-10
    np.testing.assert_allclose(r2.forces, r1.forces, rtol=0, atol=1e-9 * np.abs(r1.forces).max())


def test_scaling_with_field_and_radius():
    # linear magnetostatics: F = mu0 H0^2 R^2 f(gaps/R, mu): scale field x3, radius x0.1
    r0 = solve(pair(0.3))
    r1 = mf.solve_magnetics(pair(0.3, radius=0.1 * R), mf.UniformField("300 mT"))
    # the solver works in units of R and H0: round-off (measured 2e-16, 1.5e-16, 1.1e-16)
    for a, b in ((r1.forces, r0.forces * 9 * 0.01), (r1.moments, r0.moments * 3 * 1e-3)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * np.abs(b).max())
    np.testing.assert_allclose(r1.coenergy, r0.coenergy * 9 * 1e-3, rtol=1e-14, atol=0)  # W ~ H^2 R^3


@pytest.mark.parametrize("gap,Lmax,tol,straight", [(0.2, 34, 0.015, 0.15), (0.5, 22, 0.005, 0.4)])
def test_exponential_convergence_in_degree(gap, Lmax, tol, straight):
    # two equal spheres at centre distance d = 2R + D: the exterior field of each is singular
    # at the limit point of the bispherical coordinates inside it, R e^-mu from its centre
    # and R e^mu from the other's, cosh mu = d/2R = 1 + D/2R.  Outgoing and local
    # coefficients both decay like e^(-mu n), so the force error (their products) like
    # e^(-2 mu L): slope -2 arcosh(1 + D/2R) = -0.887 at 0.2R, -1.386 at 0.5R.  Degrees
    # stop before the error reaches round-off (~1e-13).  Measured slope/theory 0.9944 and
    # 0.9992; largest deviation from the straight line 0.054 and 0.13 (in log).
    p = pair(gap)
    ref = solve(p, degree=120).forces[1, 0]
    Ls = np.arange(6, Lmax, 3) if gap == 0.2 else np.arange(4, Lmax, 2)
    err = np.array([abs(solve(p, degree=int(L)).forces[1, 0] - ref) / abs(ref) for L in Ls])
    slope, icpt = np.polyfit(Ls, np.log(err), 1)
    fit = np.exp(icpt + slope * Ls)
    expected = -2 * np.arccosh(1 + gap / 2)
    assert abs(slope / expected - 1) < tol, (slope, expected)
    assert np.all(np.abs(np.log(err / fit)) < straight)        # straight on a log scale: geometric


@pytest.mark.parametrize("rtol", [1e-4, None], ids=["1e-4", "default"])
def test_adaptive_degree_meets_tolerance_at_close_gap(rtol):
    # the error estimate bounds the true error (against degree + 60) and is below rtol
    # (measured at 0.01R: 9.7e-7 <= 3.8e-5 at rtol 1e-4; 5.4e-10 <= 1.4e-7 at the default
    # 1e-6)
    p = pair(0.01)
    r = solve(p) if rtol is None else solve(p, rtol=rtol)
    rtol = 1e-6 if rtol is None else rtol
    ref = solve(p, degree=min(r.degree + 60, 300)).forces[1, 0]
    assert r.converged and r.degree > 40
    err = abs(r.forces[1, 0] - ref) / abs(ref)
    assert err <= r.error_estimate <= rtol, (err, r.error_estimate)


def test_nonconvergence_is_reported_not_hidden():
    r = solve(pair(0.01), rtol=1e-8, max_degree=20)
    assert not r.converged
    assert "degree limit" in r.message
    assert r.error_estimate > 1e-8


def test_torque_on_row_is_sin_2theta_with_polarizability_amplitude():
    f = mf.UniformField("50 mT", direction=[1, 0, 0])
    H0 = 0.05 / MU0

    def row(theta):
        return mf.Particles.row(4, "0.5 R", radius=R, direction=[np.cos(theta), np.sin(theta), 0],
                                material={"mu_r": 1000})
    m_par = solve(row(0.0), f, rtol=1e-9).moments.sum(0)[0]
    m_perp = solve(row(np.pi / 2), f, rtol=1e-9).moments.sum(0)[0]
    da = (m_par - m_perp) / H0     # alpha_par - alpha_perp (m^3)
    for th in np.radians([10, 30, 45, 60, 80]):
        T = solve(row(th), f, rtol=1e-9).torque[2]
        # exact for linear media in a uniform field: W' = (mu0/2) H0.alpha.H0, for the
        # truncated system too (measured 1.2e-13)
        np.testing.assert_allclose(T, -0.5 * MU0 * H0 ** 2 * da * np.sin(2 * th), rtol=1e-12, atol=0)
    assert da > 0  # a row is more polarizable along its axis: torque turns it to the field


def test_assembly_torque_equals_coenergy_angle_derivative():
    pos = np.array([[0, 0, 0], [2.4, 0.3, 0], [1.1, 2.3, 0.4]]) * R
    p = mf.Particles(pos, radius=R, material={"mu_r": 1000})
    d = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1])
    r = solve(p, mf.UniformField("100 mT", direction=d), rtol=1e-9)
    # rotating the body by +eps about z == rotating the field by -eps: T_z = dW'/d(eps)
    eps = 1e-5
    def W(e):
        c, s = np.cos(-e), np.sin(-e)
        return solve(p, mf.UniformField("100 mT", direction=[c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]]),
                     degree=r.degree).coenergy
    r_c = solve(p, mf.UniformField("100 mT", direction=d), degree=r.degree)
    dW = (W(eps) - W(-eps)) / (2 * eps)
    # truncation O(eps^2) ~ 1e-10; the rest is round-off of W' / eps (measured 2.1e-8)
    np.testing.assert_allclose(dW, r_c.torque[2], rtol=1e-7, atol=0)


def test_gradient_field_on_single_sphere():
    # F = mu0 (m.grad) H for an isolated sphere in a uniform gradient; exact (degree 2)
    f = mf.GradientField.axial("100 mT", direction=[0, 0, 1], gradient="2 T/m", axis=[0, 0, 1])
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000}), f)
    m = 4 * np.pi * R ** 3 * beta(1000) * 0.1 / MU0
    # mu0 m dH/dz = m dB/dz (measured 5.8e-16)
    np.testing.assert_allclose(r.forces[0], [0, 0, m * 2.0], rtol=0, atol=1e-14 * m * 2.0)


@pytest.mark.parametrize("saturation_rtol,tol", [(None, 2e-6), (1e-9, 5e-9)], ids=["default", "1e-9"])
@pytest.mark.parametrize("B", ["10 mT", "1 T", "3 T"])
def test_saturating_isolated_sphere_is_exact(B, saturation_rtol, tol):
    # uniformly magnetized sphere: H_in = H0 - M(H_in)/3 (scalar root, tests/oracles.py).
    # The secant-permeability iteration stops when beta changes by < saturation_rtol:
    # measured 8.1e-9 / 1.08e-6 / 1.3e-7 at the default 1e-6, <= 1.5e-9 at 1e-9
    mat = mf.FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
    kw = {} if saturation_rtol is None else {"saturation_rtol": saturation_rtol}
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material=mat), mf.UniformField(B), **kw)
    H0 = mf.to_si(B, "magnetic_flux_density") / MU0
    assert r.converged
    np.testing.assert_allclose(r.moments[0, 0], saturating_sphere_moment(mat.M, R, H0), rtol=tol, atol=0)
    assert r.moments[0, 0] < 4 / 3 * np.pi * R ** 3 * mat.Ms


def test_saturating_pair_low_and_high_field_limits():
    fk = mf.FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
    pair_fk = mf.Particles.row(2, "0.2 R", radius=R, material=fk)
    # low field: H_in ~ 2.4 A/m, chi0 H_in/Ms ~ 1.4e-3, and beta moves by ~3/mu of that (more
    # where the gap concentrates the field), so the linear law mu_r = 1 + chi0 holds to
    # O(1e-5) (measured 1.7e-5)
    f = mf.UniformField("1 mT")
    r_fk = solve(pair_fk, f)
    r_li = solve(mf.Particles.row(2, "0.2 R", radius=R, material=mf.LinearMaterial(1001.0)), f)
    assert abs(r_fk.forces[1, 0] / r_li.forces[1, 0] - 1) < 5e-5
    # deep saturation (200 T): both spheres are uniformly magnetized at ~Ms, whose exterior
    # field is exactly a dipole's, so F -> -3 mu0 (Ms V)^2/(2 pi d^4); what is left is the
    # response of the secant permeability, O(beta) = 3.6e-3 (measured +1.8e-3)
    r = solve(pair_fk, mf.UniformField("200 T"))
    m_sat = 4 / 3 * np.pi * R ** 3 * fk.Ms
    F_sat = -3 * MU0 * m_sat ** 2 / (2 * np.pi * (2.2 * R) ** 4)
    assert abs(r.forces[1, 0] / F_sat - 1) < 3e-3
    np.testing.assert_allclose(r.moments[:, 0], m_sat, rtol=3e-5, atol=0)   # 1 - 1.1e-5


def test_saturation_warm_start_and_secants_change_the_work_not_the_answer():
    """A saturating coplanar row along a field ramp (the robots' case): each solve started
    from the last one's permeabilities and Anderson secants gives the cold solve's answer
    (to the saturation tolerance) in fewer fixed-point iterations; bad secants are refused."""
    fk = mf.FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
    pos = np.array([[0, 0, 0], [2.3, 0, 0], [4.6, 0.2, 0], [1.0, 2.5, 0]]) * R
    p = mf.Particles(pos, radius=R, material=fk)
    warm = cold = 0
    prev = None
    for B in (0.100, 0.104, 0.108, 0.112):
        f = mf.UniformField(B, direction=[1, 0.3, 0])
        r0 = solve(p, f, degree=6, error_check=False)
        kw = {} if prev is None else {"mu_guess": prev.info["mu_effective"],
                                      "mu_secants": prev.info["_mu_secants"]}
        r1 = solve(p, f, degree=6, error_check=False, **kw)
        # both stop within saturation_rtol = 1e-6 of the fixed point in beta: forces ~2e-6
        np.testing.assert_allclose(r1.forces, r0.forces, rtol=0, atol=5e-6 * np.abs(r0.forces).max())
        assert r1.info["_mu_secants"] is not None and r1.info["_mu_secants"][0].shape[0] == 4
        if prev is not None:
            warm += r1.info["saturation_iterations"]
            cold += solve(p, f, degree=6, error_check=False,
                          mu_guess=prev.info["mu_effective"]).info["saturation_iterations"]
        prev = r1
    assert warm < cold
    with pytest.raises(MagflexInputError, match="mu_secants"):
        solve(p, mf.UniformField(0.1), mu_secants=(np.zeros((3, 1)), np.zeros((3, 1))))


@pytest.mark.parametrize("config", ["row", "triangle", "gradient"])
def test_analytic_stiffness_matches_finite_differences(config):
    f = mf.UniformField("100 mT", [1, 0.2, 0.1])
    if config == "row":
        pos = mf.Particles.row(3, "0.3 R", radius=R).positions
    elif config == "triangle":
        pos = np.array([[0, 0, 0], [2.4, 0.3, 0], [1.1, 2.3, 0.4]]) * R
    else:
        pos = mf.Particles.row(2, "0.5 R", radius=R, direction=[0, 1, 0]).positions
        f = mf.GradientField.axial("50 mT", [0, 1, 0], "5 T/m", [1, 0, 0])
    mk = lambda x: mf.Particles(x, radius=R, material={"mu_r": 1000})
    r = solve(mk(pos), f, rtol=1e-8, stiffness=True)
    N = len(pos)
    K = np.zeros((3 * N, 3 * N))
    h = 1e-5 * R
    for k in range(N):
        for c in range(3):
            e = np.zeros_like(pos)
            e[k, c] = h
            K[:, 3 * k + c] = ((solve(mk(pos + e), f, degree=r.degree).forces
                                - solve(mk(pos - e), f, degree=r.degree).forces) / (2 * h)).ravel()
    # central differences at fixed degree: O(h^2) ~ 1e-10, plus the inner solver tolerance
    # (1e-11) divided by h/R = 1e-5 (measured 2.2e-8 row, 1.2e-9 triangle, 3.9e-10 gradient)
    assert np.abs(r.stiffness - K).max() < 7e-8 * np.abs(K).max()
    # conservative forces: the stiffness is the (negative) Hessian of -W', hence symmetric
    # (measured 3e-13)
    np.testing.assert_allclose(r.stiffness, r.stiffness.T, rtol=0, atol=1e-12 * np.abs(K).max())


# -- coplanar centres: the dense parity-block path -------------------------------------------
def test_planar_operator_equals_pair_rotations():
    # the scaled kernel (one matrix for every in-plane pair, real form, parity blocks)
    # against the rotate-translate-rotate re-expansion, unequal radii, degree 7 -> 8
    from magflex.magnetics.multipole import _Interactions

    rng = np.random.default_rng(3)
    pos = np.column_stack([rng.uniform(-4, 4, (5, 2)), np.zeros(5)])
    Rs = np.array([1.0, 0.7, 1.3, 0.9, 1.1])
    L = 7
    # coefficients of real potentials: a_n,-m = (-1)^m conj(a_nm)
    a = np.zeros((5, L + 1, 2 * L + 1), complex)
    for n in range(1, L + 1):
        for m in range(0, n + 1):
            c = rng.normal() + (1j * rng.normal() if m else 0)
            a[:, n, L + m] = c * rng.normal(size=5)
            a[:, n, L - m] = (-1) ** m * np.conj(a[:, n, L + m])
    dense = _Interactions(pos, Rs, collinear=False, planar=True).total(a, L + 1)
    rot = _Interactions(pos, Rs, collinear=False).total(a, L + 1)
    # the same operator evaluated two ways: round-off; degree 0 (a constant potential, which
    # no force, moment or energy uses) is left out of the dense blocks (measured 3.7e-15)
    assert not np.any(dense[:, 0])
    np.testing.assert_allclose(dense[:, 1:], rot[:, 1:], rtol=0, atol=1e-13 * np.abs(rot).max())


def test_real_layout_round_trip():
    from magflex.magnetics.planar import from_real, parity_layout, to_real
    from magflex.magnetics.harmonics import packed_degrees

    L = 6
    n, m = packed_degrees(L)
    rng = np.random.default_rng(5)
    for parity in (0, 1):
        _, cols, _, cl = parity_layout(L, parity)
        # as many real coordinates as complex coefficients (Re for m >= 0, Im for m > 0)
        assert cl["pos"].size == cols.size
        x = np.zeros(cols.size, complex)
        for i in np.nonzero(m[cols] >= 0)[0]:
            x[i] = rng.normal() + (1j * rng.normal() if m[cols][i] else 0)
            j = np.nonzero((n[cols] == n[cols][i]) & (m[cols] == -m[cols][i]))[0][0]
            x[j] = (-1) ** m[cols][i] * np.conj(x[i])
        np.testing.assert_array_equal(from_real(to_real(x, cl), cl), x)


@pytest.mark.parametrize("field", ["in-plane", "oblique"])
def test_coplanar_path_agrees_with_general_path(monkeypatch, field):
    # five spheres of unequal radii in a tilted plane, saturating and linear materials; an
    # oblique field excites both parities.  The coplanar path (dense parity blocks: GMRES
    # for the forces, one LU for all stiffness columns) against the general path (pair
    # rotations, GMRES per column), forced by declaring the centres non-coplanar
    from scipy.spatial.transform import Rotation

    from magflex.magnetics import multipole

    Q = Rotation.from_rotvec([0.4, -0.9, 0.2]).as_matrix()
    pos = np.array([[0, 0], [2.6, 0.1], [5.2, -0.2], [1.2, 2.7], [3.9, 2.6]]) * R
    pos = np.column_stack([pos, np.zeros(5)]) @ Q.T
    radii = R * np.array([1.0, 1.1, 0.9, 1.0, 1.05])
    mats = ["iron", {"mu_r": 800}, "iron", "iron", {"mu_r": 300}]
    p = mf.Particles(pos, radius=radii, material=mats)
    d = Q @ (np.array([1.0, 0.3, 0.0]) if field == "in-plane" else np.array([0.5, 0.2, 0.8]))
    f = mf.UniformField("80 mT", direction=d)
    r1 = solve(p, f, rtol=1e-8, stiffness=True)
    assert r1.info["coplanar"] and not r1.info["collinear"]
    monkeypatch.setattr(multipole, "coplanar_normal", lambda X: None)
    r2 = solve(p, f, rtol=1e-8, stiffness=True)
    assert not r2.info["coplanar"]
    assert r1.degree == r2.degree
    # two linear solvers on the same system at the inner tolerance 1e-11 (measured 4e-12
    # forces, 5e-12 stiffness)
    np.testing.assert_allclose(r1.forces, r2.forces, rtol=0, atol=1e-9 * np.abs(r2.forces).max())
    np.testing.assert_allclose(r1.moments, r2.moments, rtol=0, atol=1e-9 * np.abs(r2.moments).max())
    np.testing.assert_allclose(r1.stiffness, r2.stiffness, rtol=0,
                               atol=1e-9 * np.abs(r2.stiffness).max())
    # requested columns only (coplanar path): the same numbers in those columns
    monkeypatch.undo()
    cols = [0, 1, 4, 8, 13]
    r3 = solve(p, f, degree=r1.degree, stiffness=cols,
               mu_guess=r1.info["mu_effective"], error_check=False)
    r4 = solve(p, f, degree=r1.degree, stiffness=True,
               mu_guess=r1.info["mu_effective"], error_check=False)
    np.testing.assert_allclose(r3.stiffness[:, cols], r4.stiffness[:, cols], rtol=0,
                               atol=1e-12 * np.abs(r4.stiffness).max())
    assert r3.info["coplanar"] and not np.any(np.delete(r3.stiffness, cols, axis=1))


@pytest.mark.parametrize("radii", ["equal", "unequal"])
def test_coplanar_operator_built_by_reciprocity_is_every_pair_built(radii):
    """The coplanar parity blocks build one pair of each reversed couple and take the other
    by reciprocity ((-1)^(m + m') and the radius ratio): the same operator as every ordered
    pair built on its own, both parities."""
    from magflex.magnetics.multipole import _Interactions

    rng = np.random.default_rng(5)
    pos = np.c_[rng.uniform(0, 10, (6, 2)), np.zeros(6)]
    R = np.ones(6) if radii == "equal" else rng.uniform(0.5, 1.5, 6)
    a = _Interactions(pos, R, collinear=False, planar=True)
    b = _Interactions(pos, R, collinear=False, planar=True)
    b._recip = (np.arange(b.ii.size), np.zeros(0, int))         # every pair on its own
    assert a._reciprocal_pairs()[1].size == 15
    for L, parity in ((3, 0), (7, 0), (7, 1)):
        Ta, Tb = a._planar_operator(L, parity)["T"], b._planar_operator(L, parity)["T"]
        np.testing.assert_allclose(Ta, Tb, rtol=0, atol=1e-14 * np.abs(Tb).max())
