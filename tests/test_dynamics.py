"""Time integration and robot dynamics against independent truth: a harmonic oscillator's
period and energy, a block on an incline (stick below tan(theta) = mu_s, then
a = g (sin(theta) - mu_k cos(theta))), a sphere's terminal speed in Stokes flow, the first
bending frequency of a clamped strip with its particles' masses against an Euler-Bernoulli
beam (Hermite finite elements with point masses, in tests/oracles.py)."""
import numpy as np
import pytest

from magflex.fields.program import FieldProgram
from magflex.mechanics.rod.network import Arm, RodNetwork
from magflex.robots.dynamics import RobotDynamics
from magflex.robots.floor import FloorFriction
from magflex.robots.fluid import FluidModel
from magflex.robots.integrator import integrate

from oracles import eb_first_frequency
from test_network import newton


class Point1D:
    """One point of mass m on a line: spring k, constant force F0, point forces f(V)."""
    n, dim = 1, 1

    def __init__(self, m=1.0, k=0.0, F0=0.0, point_force=None, M=None):
        self.m, self.k, self.F0, self.pf = m, k, F0, point_force
        self.M = m if M is None else M

    def kinematics(self, z):
        return z.reshape(1, 1), np.ones((1, 1, 1))

    def mass_tensors(self, z):
        return np.full((1, 1, 1), self.M)

    def forces(self, t, z, V, zdot):
        f, d = (np.zeros((1, 1)), np.zeros((1, 1, 1))) if self.pf is None else self.pf(V)
        return {"Q": self.F0 - self.k * z, "dQdz": -self.k * np.eye(1), "f": f, "dfdV": d}


def crossings(t, y):
    i = np.nonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0)[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def test_oscillator_period_energy_and_tolerance():
    errs = []
    for rtol in (1e-4, 1e-6):
        res = integrate(Point1D(k=(2 * np.pi) ** 2), [1.0], (0, 5.0), rtol=rtol, atol=rtol * 1e-2)
        assert res.converged and res.status == "finished"
        t = np.array([s.t for s in res.steps])
        z = np.array([s.z[0] for s in res.steps])
        v = np.array([s.zdot[0] for s in res.steps])
        zc = crossings(t, z)
        # period 1 s; BDF2's phase error per step ~ (omega h)^2 with h ~ rtol^(1/3) (measured
        # 1.6e-3 and 9.7e-5)
        assert np.mean(np.diff(zc[::2])) == pytest.approx(1.0, rel=1.5 * rtol ** (2 / 3))
        E = 0.5 * v ** 2 + 0.5 * (2 * np.pi) ** 2 * z ** 2
        errs.append(abs(E[-1] / E[0] - 1))
    # BDF2 damps the energy by ~ (omega h)^3 per step: the tolerance controls it
    assert errs[0] < 0.1 and errs[1] < errs[0] / 20


@pytest.mark.parametrize("theta_deg, sticks", [(20.0, True), (35.0, False)])
def test_block_on_an_incline_sticks_then_slides(theta_deg, sticks):
    g, mu_s, mu_k = 9.81, 0.5, 0.3           # tan(26.6 deg) = 0.5
    th = np.radians(theta_deg)
    fl = FloorFriction(mu_s, mu_k, v_stick="1 um/s")
    N = np.array([g * np.cos(th)])          # m = 1 kg
    res = integrate(Point1D(F0=g * np.sin(th), point_force=lambda V: fl.forces(V, N)), [0.0],
                    (0, 0.5), rtol=1e-6, atol=1e-9)
    assert res.converged
    s, v = res.last.z[0], res.last.zdot[0]
    if sticks:   # creeping at ~ v_stick atanh(tan(theta) / mu(s)): measured 0.99 um/s
        assert 0.9e-6 * np.arctanh(np.tan(th) / mu_s) < v < 1e-6 * np.arctanh(np.tan(th) / mu_s) * 1.1
        assert s < 1e-6
    else:        # a = g (sin - mu_k cos) once past the Stribeck speed (10 um/s)
        a = g * (np.sin(th) - mu_k * np.cos(th))
        assert v == pytest.approx(a * 0.5, rel=1e-3)
        assert fl.events(np.array([[v]]), N)[0]["kind"] == "floor_slip"


def test_sphere_settles_at_the_stokes_speed():
    mu, rho_f, rho_s, R, g = 1e-3, 1000.0, 2500.0, 50e-6, 9.81
    fluid = FluidModel("stokes", viscosity=mu, density=rho_f)
    V = 4 / 3 * np.pi * R ** 3
    pf = lambda Vel: fluid.sphere_forces(np.column_stack([Vel, np.zeros(1)]), [R])
    f2 = lambda Vel: tuple(a[:, :1] if a.ndim == 2 else a[:, :1, :1] for a in pf(Vel))
    res = integrate(Point1D(m=rho_s * V, F0=-(rho_s - rho_f) * V * g, point_force=f2), [0.0],
                    (0, 0.05), rtol=1e-8, atol=1e-12)
    u_ref = -2 * (rho_s - rho_f) * g * R ** 2 / (9 * mu)
    assert res.last.zdot[0] == pytest.approx(u_ref, rel=1e-6)


def strip(n_elements=30):
    arm = Arm.with_row(3e-3, 0.6e-3, 0.5e-3, 4, "1.0 R", 90e-6, side="center", n_elements=n_elements)
    return arm, RodNetwork([arm], local_compliance="none", rigid_particles=False)


def test_clamped_strip_rings_at_the_euler_bernoulli_frequency():
    arm, net = strip()
    sysm = RobotDynamics(net, FieldProgram(0.0, (1, 0, 0)), FluidModel("none"), free=False)
    F = np.zeros((4, 3))
    F[3, 1] = 1e-6                                       # N: released from a static tip load
    q0 = newton(net, F)
    res = integrate(sysm, q0, (0, 0.03), rtol=1e-5, atol=1e-9)
    assert res.converged
    t = np.array([s.t for s in res.steps])
    y = np.array([sysm.tips(s.z)[0, 1] for s in res.steps])
    f_sim = 1.0 / np.mean(np.diff(crossings(t, y)[::2]))
    E = 2 * net.mat.G * (1 + net.mat.nu)
    w, th = arm.width, arm.thickness
    V = 4 / 3 * np.pi * arm.particles.radii ** 3
    pm = [(s, (m.density - net.mat.density) * v) for s, m, v in
          zip(arm.particles.positions[:, 0], arm.particles.materials, V)]
    f_ref = eb_first_frequency(arm.length, E * th * w ** 3 / 12, net.mat.density * w * th, pm)
    # measured +0.1% (82.87 against 82.77 Hz; 84.74 Hz without the particles' masses)
    assert f_sim == pytest.approx(f_ref, rel=5e-3)


def test_clamped_strip_rings_down_in_water_as_a_damped_euler_bernoulli_beam():
    # a uniform strip (one 1 um speck of iron), quasi-steady water: drag xi per length
    # (resistive-force theory) and added mass m_a = rho pi h^2 / 4 per length on the normal
    # motion; uniform drag on a uniform beam damps every mode with zeta = xi / (2 (m + m_a)
    # omega_n), omega_n = 1.8751^2 sqrt(EI / ((m + m_a) L^4)).  The quadratic drag is ~1e-3
    # of the linear one at this 20 nm amplitude.
    import magflex as mf

    L, w, th = 3e-3, 0.6e-3, 0.5e-3
    speck = mf.Particles([[L / 2, 0, 0]], radius=1e-6, material="iron")
    net = RodNetwork([Arm(L, w, th, speck, n_elements=20)], local_compliance="none", rigid_particles=False)
    fluid = FluidModel("quasi-steady")
    sysm = RobotDynamics(net, FieldProgram(0.0, (1, 0, 0)), fluid, free=False)
    E = 2 * net.mat.G * (1 + net.mat.nu)
    EI = E * th * w ** 3 / 12
    m = net.mat.density * w * th + 1000.0 * np.pi * th ** 2 / 4
    xi = fluid.rft_coefficients(L, w, th)[0]
    wn = 1.875104 ** 2 * np.sqrt(EI / (m * L ** 4))
    zeta = xi / (2 * m * wn)
    # released from the static shape under a tip force (20 nm of tip deflection)
    P = 2e-8 * 3 * EI / L ** 3
    tip = RodNetwork([Arm(L, w, th, mf.Particles([[L - 1e-6, 0, 0]], radius=1e-6, material="iron"),
                          n_elements=20)], local_compliance="none", rigid_particles=False)
    q0 = newton(tip, np.array([[0.0, P, 0.0]]))
    res = integrate(sysm, q0, (0, 4 * 2 * np.pi / wn), rtol=1e-5, atol=1e-13)
    assert res.converged
    t = np.array([s.t for s in res.steps])
    y = np.array([sysm.tips(s.z)[0, 1] for s in res.steps])
    zc = crossings(t, y)
    wd = 2 * np.pi / np.mean(np.diff(zc[::2]))
    assert wd == pytest.approx(wn * np.sqrt(1 - zeta ** 2), rel=5e-3)
    # the decay rate: uniform drag on a uniform beam is mass-proportional damping, so every
    # mode decays at sigma = xi / (2 (m + m_a)) (the released shape carries a little of the
    # second mode, which a peak count would mistake); from the envelope of the analytic
    # signal, fitted over the middle of the run
    from scipy.signal import hilbert

    tu = np.linspace(0, t[-1], 4000)
    env = np.abs(hilbert(np.interp(tu, t, y)))
    T1 = 2 * np.pi / wn
    mid = (tu > T1) & (tu < tu[-1] - T1)
    sigma = -np.polyfit(tu[mid], np.log(env[mid]), 1)[0]
    print(f"zeta {zeta:.4g}: frequency {wd / (wn * np.sqrt(1 - zeta ** 2)) - 1:+.2e}, decay rate "
          f"{sigma / (zeta * wn) - 1:+.2e}")
    # measured: zeta 0.0125, frequency -0.41%, decay rate -2.1% (-2.0% at rtol 1e-6: BDF2's
    # own damping is not what is left; 20 elements)
    assert sigma == pytest.approx(zeta * wn, rel=0.05)


def test_lagged_elastic_tangent_changes_only_the_newton_matrix():
    # a strip released from a large tip deflection (geometrically nonlinear: its tangent
    # changes along the swing) rings in water: the run whose Newton matrices lag the elastic
    # tangent (RobotDynamics.tangent_reuse, 0.1 element) and the one that takes it fresh at
    # every factorisation follow the same motion to far below the integrator's tolerance
    arm, net = strip(n_elements=20)
    F = np.zeros((4, 3))
    F[3, 1] = 2e-4                      # N: 1.3 mm of tip deflection on the 3 mm strip
    q0 = newton(net, F)
    runs = {}
    for lag in (True, False):
        sysm = RobotDynamics(net, FieldProgram(0.0, (1, 0, 0)), FluidModel("quasi-steady"), free=False)
        if not lag:
            sysm.tangent_reuse = 0.0
        res = integrate(sysm, q0, (0, 0.005), rtol=1e-4, atol=1e-9)
        assert res.converged
        t = np.array([s.t for s in res.steps])
        y = np.array([sysm.tips(s.z)[0, 1] for s in res.steps])
        runs[lag] = (t, y, dict(sysm.stats), res.counters)
    (t1, y1, st1, c1), (t0, y0, st0, c0) = runs[True], runs[False]
    amp = np.max(np.abs(y0))
    assert amp > 1e-3
    # the lag served most Newton matrices; without it every matrix took a fresh tangent
    assert st1["tangents_lagged"] > st1["tangents"] > 0
    assert st0["tangents_lagged"] == 0 and st0["tangents"] == c0["factorizations"]
    # the same motion: the Newton iterates differ by ~NEWTON_TOL of the step's error
    # tolerance (measured 4.6e-8 of the amplitude over 0.02 s); 1e-5 is a tenth of rtol
    assert np.max(np.abs(np.interp(t1, t0, y0) - y1)) < 1e-5 * amp


def test_elastic_tangent_is_fresh_when_asked_and_lagged_only_nearby():
    arm, net = strip(n_elements=20)
    sysm = RobotDynamics(net, FieldProgram(0.0, (1, 0, 0)), FluidModel("none"), free=False)
    F = np.zeros((4, 3))
    F[3, 1] = 2e-4
    q = newton(net, F)
    f0, K0 = sysm._elastic(q, True)                     # fresh (nothing cached)
    np.testing.assert_array_equal(K0, net.internal(q)[1])
    near = q + 0.5 * sysm.tangent_reuse                 # within the lag: the cached tangent
    f1, K1 = sysm._elastic(near, True)
    assert K1 is K0
    np.testing.assert_allclose(f1, net.internal(near, tangent=False)[0], rtol=0, atol=0)
    Kf = sysm._elastic(near, "fresh")[1]                # asked fresh: the tangent at near
    np.testing.assert_allclose(Kf, net.internal(near)[1], rtol=1e-12, atol=0)
    assert np.max(np.abs(Kf - K0)) > 0
    far = q + 2 * sysm.tangent_reuse                    # beyond it: fresh again
    np.testing.assert_allclose(sysm._elastic(far, True)[1], net.internal(far)[1], rtol=1e-12, atol=0)
    assert sysm.stats["tangents"] == 3 and sysm.stats["tangents_lagged"] == 1
