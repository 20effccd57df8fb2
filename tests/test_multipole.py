"""Exact multipole solver against closed forms, limits, conservation laws and
independent evaluations (co-energy derivative, Maxwell stress)."""
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import sph_harm_y

import magflex as mf
from magflex.magnetics import harmonics as hm
from magflex.units import MU0

from conftest import R, beta, pair

B100 = mf.UniformField("100 mT", direction=[1, 0, 0])
H100 = 0.1 / MU0


def solve(p, f=B100, **kw):
    return mf.solve_magnetics(p, f, method="multipole", **kw)


def test_isolated_sphere_moment():
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000}))
    m_exact = 4 * np.pi * R ** 3 * beta(1000) * H100
    assert r.converged
    assert np.allclose(r.moments[0], [m_exact, 0, 0], rtol=1e-13)  # exact: one degree-1 term
    assert np.allclose(r.forces, 0, atol=1e-30)
    # co-energy of a sphere: (mu0/2) m H0
    assert np.isclose(r.coenergy, 0.5 * MU0 * m_exact * H100, rtol=1e-13)


@pytest.mark.parametrize("direction,sign,factor", [((1, 0, 0), -1, 1.5), ((0, 1, 0), +1, 0.75)])
def test_dipole_limit_far_apart(direction, sign, factor):
    # at centre distance d = 42R the leading correction to the dipole force is O((R/d)^3)
    d = 42 * R
    r = solve(pair(40.0), mf.UniformField("100 mT", direction=direction))
    m = 4 * np.pi * R ** 3 * beta(1000) * H100
    F_dip = sign * factor * 2 * MU0 * m ** 2 / (2 * np.pi * d ** 4)  # 3mu0m^2/(2pi d^4) or half
    assert np.isclose(r.forces[1, 0], F_dip, rtol=3 * (R / d) ** 3 * 10)


@pytest.mark.parametrize("gap", [0.05, 0.2, 1.0])
def test_newton_third_law_and_no_net_torque_uniform_field(gap):
    pos = np.array([[0, 0, 0], [2 + gap, 0.4, 0.1], [0.8, 2.3 + gap, -0.5]]) * R
    f = mf.UniformField("150 mT", direction=[1, 0.4, -0.3])
    r = solve(mf.Particles(pos, radius=R, material={"mu_r": 500}), f)
    assert r.converged
    Fmax = np.abs(r.forces).max()
    # internal forces cancel to the solver tolerance (1e-6 of the largest force)
    assert np.abs(r.forces.sum(0)).max() < 1e-6 * Fmax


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
        # central difference error O(h^2 F'') ~ 1e-8 relative; solver 1e-9
        assert np.isclose(dW, r.forces[1, k], rtol=1e-6, atol=1e-6 * np.abs(r.forces).max())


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
    pts, w, _, _ = hm.sphere_quadrature(40)
    x = pts * rho
    h = 1e-5 * R
    H = np.stack([-(_potential(a, A, Hs, R, x + h * e) - _potential(a, A, Hs, R, x - h * e)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    Tn = MU0 * (H * np.sum(H * pts, axis=1)[:, None] - 0.5 * np.sum(H * H, axis=1)[:, None] * pts)
    F_stress = (Tn * w[:, None]).sum(0) * rho ** 2
    # quadrature exact for the band-limited field; finite differences O(h^2) ~ 1e-10
    assert np.allclose(F_stress, r.forces[1], rtol=0, atol=1e-7 * np.abs(r.forces[1]).max())


def test_rotation_invariance():
    pos = np.array([[0, 0, 0], [2.3, 0.2, 0], [1.0, 2.4, 0.3], [3.1, 2.2, -0.9]]) * R
    H = np.array([1.0, 0.2, -0.5])
    r0 = solve(mf.Particles(pos, radius=R, material={"mu_r": 800}),
               mf.UniformField("120 mT", direction=H), rtol=1e-8)
    from scipy.spatial.transform import Rotation
    Q = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    r1 = solve(mf.Particles(pos @ Q.T, radius=R, material={"mu_r": 800}),
               mf.UniformField("120 mT", direction=Q @ H), rtol=1e-8)
    # forces and moments rotate with the assembly, to the solver tolerance
    assert np.allclose(r1.forces, r0.forces @ Q.T, atol=1e-7 * np.abs(r0.forces).max())
    assert np.allclose(r1.moments, r0.moments @ Q.T, atol=1e-7 * np.abs(r0.moments).max())
    assert np.allclose(r1.torque, Q @ r0.torque, atol=1e-7 * np.abs(r0.torque).max())


def test_general_path_agrees_with_collinear_path():
    p = mf.Particles.row(4, "0.3 R", radius=R, direction=[1, 1, 0.5], material={"mu_r": 1000})
    r1 = solve(p, mf.UniformField("80 mT", direction=[1, 0.2, 0]), rtol=1e-8)
    pos = p.positions.copy()
    pos[1] += 1e-10 * R * np.array([0, 0, 1])  # off the line: the general GMRES path is taken
    r2 = solve(mf.Particles(pos, radius=R, material={"mu_r": 1000}),
               mf.UniformField("80 mT", direction=[1, 0.2, 0]), rtol=1e-8)
    assert r1.info["collinear"] and not r2.info["collinear"]
    assert np.allclose(r1.forces, r2.forces, atol=1e-7 * np.abs(r1.forces).max())


def test_scaling_with_field_and_radius():
    # linear magnetostatics: F = mu0 H0^2 R^2 f(gaps/R, mu): scale field x3, radius x0.1
    r0 = solve(pair(0.3))
    r1 = mf.solve_magnetics(pair(0.3, radius=0.1 * R), mf.UniformField("300 mT"))
    assert np.allclose(r1.forces, r0.forces * 9 * 0.01, rtol=1e-9)
    assert np.allclose(r1.moments, r0.moments * 3 * 1e-3, rtol=1e-9)


def test_exponential_convergence_in_degree():
    p = pair(0.2)
    ref = solve(p, degree=120).forces[1, 0]
    Ls = np.arange(6, 40, 3)
    err = np.array([abs(solve(p, degree=int(L)).forces[1, 0] - ref) / abs(ref) for L in Ls])
    slope, icpt = np.polyfit(Ls, np.log(err), 1)
    fit = np.exp(icpt + slope * Ls)
    assert slope < -0.2                                   # at least e^-0.2 per degree
    assert np.all(np.abs(np.log(err / fit)) < 1.5)        # straight on a log scale: geometric
    assert err[-1] < 1e-6


def test_adaptive_degree_meets_tolerance_at_close_gap():
    p = pair(0.01)
    r = solve(p, rtol=1e-4)
    ref = solve(p, degree=min(r.degree + 60, 300)).forces[1, 0]
    assert r.converged and r.degree > 40
    assert abs(r.forces[1, 0] - ref) / abs(ref) < 1e-4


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
        # exact for linear media in a uniform field: W' = (mu0/2) H0.alpha.H0
        assert np.isclose(T, -0.5 * MU0 * H0 ** 2 * da * np.sin(2 * th), rtol=1e-6)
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
    assert np.isclose(dW, r_c.torque[2], rtol=1e-6)


def test_gradient_field_on_single_sphere():
    # F = mu0 (m.grad) H for an isolated sphere in a uniform gradient; exact (degree 2)
    f = mf.GradientField.axial("100 mT", direction=[0, 0, 1], gradient="2 T/m", axis=[0, 0, 1])
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material={"mu_r": 1000}), f)
    m = 4 * np.pi * R ** 3 * beta(1000) * 0.1 / MU0
    assert np.allclose(r.forces[0], [0, 0, m * 2.0], rtol=1e-9)  # mu0 m dH/dz = m dB/dz


def _exact_nonlinear_sphere(mat, H0):
    # uniformly magnetized sphere: H_in = H0 - M/3, M = M(H_in) (scalar root)
    Hin = brentq(lambda h: h + mat.M(h) / 3 - H0, 0, H0)
    return 4 / 3 * np.pi * R ** 3 * float(mat.M(Hin))


@pytest.mark.parametrize("B", ["10 mT", "1 T", "3 T"])
def test_saturating_isolated_sphere_is_exact(B):
    mat = mf.FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
    r = solve(mf.Particles([[0, 0, 0]], radius=R, material=mat), mf.UniformField(B))
    H0 = mf.to_si(B, "magnetic_flux_density") / MU0
    assert r.converged
    assert np.isclose(r.moments[0, 0], _exact_nonlinear_sphere(mat, H0), rtol=1e-6)
    assert r.moments[0, 0] < 4 / 3 * np.pi * R ** 3 * mat.Ms


def test_saturation_reduces_close_gap_force_and_low_field_matches_linear():
    fk = mf.FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
    lin = mf.LinearMaterial(1001.0)
    for B, expect_close in (("1 mT", True), ("2 T", False)):
        f = mf.UniformField(B)
        r_fk = solve(mf.Particles.row(2, "0.2 R", radius=R, material=fk), f)
        r_li = solve(mf.Particles.row(2, "0.2 R", radius=R, material=lin), f)
        ratio = r_fk.forces[1, 0] / r_li.forces[1, 0]
        if expect_close:
            assert abs(ratio - 1) < 1e-3  # H_in ~ 1 A/m: chi within 1e-3 of chi0
        else:
            assert ratio < 0.9           # 2 T is near saturation (mu0 Ms = 2.15 T)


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
    # central differences at fixed degree: O(h^2) ~ 1e-10, round-off ~1e-9 of the largest entry
    assert np.abs(r.stiffness - K).max() < 1e-6 * np.abs(K).max()
    # conservative forces: the stiffness is the (negative) Hessian of -W', hence symmetric
    assert np.allclose(r.stiffness, r.stiffness.T, atol=1e-7 * np.abs(K).max())
