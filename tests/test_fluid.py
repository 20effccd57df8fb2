"""Fluid force models (magflex.robots.fluid) against closed forms, independent root finds,
finite differences and invariants.  Tolerances are stated at each assertion."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from magflex.errors import MagflexInputError
from magflex.robots.fluid import (FluidModel, cross_flow_forces, frequency_reynolds, reynolds,
                                  schiller_naumann_drag, sperm_number)

MU, RHO, G = 1e-3, 1000.0, 9.81                     # water, gravity
L_ARM, W_ARM, H_ARM = 3e-3, 0.6e-3, 0.5e-3          # the default robot arm


def straight_arm(n=21, length=L_ARM, angle=0.0, dim=2):
    """Tangents (n, dim) and Voronoi node lengths (n,) summing to ``length``."""
    t = np.zeros((n, dim))
    t[:, 0], t[:, 1] = math.cos(angle), math.sin(angle)
    ds = np.full(n, length / (n - 1))
    ds[[0, -1]] /= 2
    return t, ds


# ---------------------------------------------------------------------------------------
# terminal settling of a sphere: the ODE integrated with the model vs closed forms
def settle(model, radius, rho_s, t_end):
    """Integrate (m + m_a) dv/dt = (rho_s - rho_f) V g (-z) + F(v) from rest (3D)."""
    V = 4.0 / 3.0 * math.pi * radius ** 3
    M = rho_s * V * np.eye(3) + model.sphere_added_mass(radius, 3)[0]
    Minv = np.linalg.inv(M)
    weight = np.array([0.0, 0.0, -(rho_s - model.density) * V * G])

    def rhs(_, v):
        return Minv @ (weight + model.sphere_forces(v[None], radius)[0][0])

    def jac(_, v):
        return Minv @ model.sphere_forces(v[None], radius)[1][0]

    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(3), method="Radau", jac=jac, rtol=1e-11,
                    atol=1e-15, dense_output=True)
    assert sol.success
    return sol


def test_stokes_settling_speed_is_the_closed_form():
    R, rho_s = 20e-6, 2500.0
    model = FluidModel("stokes")
    tau = rho_s * 4 / 3 * math.pi * R ** 3 / (6 * math.pi * MU * R)      # relaxation time
    sol = settle(model, R, rho_s, 40 * tau)                                 # e^-40 left
    v_stokes = 2 * (rho_s - RHO) * G * R ** 2 / (9 * MU)
    vz = sol.y[2, -1]
    assert vz == pytest.approx(-v_stokes, rel=1e-6)
    # the Stokes transient is v(t) = v_s (1 - exp(-t/tau)) (no added mass in 'stokes')
    assert sol.sol(tau)[2] == pytest.approx(-v_stokes * (1 - math.exp(-1)), rel=1e-6)
    assert 2 * RHO * v_stokes * R / MU < 0.1                               # indeed Stokes


def test_quasi_steady_settling_at_re_50_solves_the_schiller_naumann_balance():
    R, rho_s = 0.5e-3, 1300.0
    model = FluidModel("quasi-steady")
    sol = settle(model, R, rho_s, 1.5)
    vz = sol.y[2, -1]

    V = 4.0 / 3.0 * math.pi * R ** 3

    def balance(u):          # buoyant weight - 1/2 rho C_D A u^2, C_D from the 1933 formula
        re = 2 * RHO * u * R / MU
        cd = 24.0 / re * (1 + 0.15 * re ** 0.687)
        return (rho_s - RHO) * V * G - 0.5 * RHO * cd * math.pi * R ** 2 * u ** 2

    u_term = brentq(balance, 1e-6, 1.0, xtol=1e-15, rtol=1e-14)
    assert vz == pytest.approx(-u_term, rel=1e-6)
    re = 2 * RHO * u_term * R / MU
    assert 40 < re < 60
    # the start is drag-free: a(0) = (rho_s - rho_f) g / (rho_s + rho_f / 2) with the
    # sphere's added mass 1/2 rho_f V; v(dt) = a0 dt to O(dt^2 / tau), here < 1e-4
    a0 = (rho_s - RHO) * G / (rho_s + RHO / 2)
    dt = 1e-6
    assert sol.sol(dt)[2] / dt == pytest.approx(-a0, rel=1e-4)


# ---------------------------------------------------------------------------------------
# resistive-force theory
def test_rft_broadside_vs_lengthwise_totals_and_ratio():
    model = FluidModel("stokes")
    a = (W_ARM + H_ARM) / 4
    xi_perp, xi_par = 4 * math.pi * MU / math.log(L_ARM / a), 2 * math.pi * MU / math.log(L_ARM / a)
    U = 1e-3
    for angle in (0.0, 0.7):
        t, ds = straight_arm(angle=angle)
        e_t = t[0]
        e_n = np.array([-e_t[1], e_t[0]])
        F_side = model.arm_forces(np.tile(U * e_n, (len(ds), 1)), t, ds, W_ARM, H_ARM, L_ARM)[0].sum(0)
        F_long = model.arm_forces(np.tile(U * e_t, (len(ds), 1)), t, ds, W_ARM, H_ARM, L_ARM)[0].sum(0)
        np.testing.assert_allclose(F_side, -xi_perp * L_ARM * U * e_n, rtol=1e-12, atol=1e-20)
        np.testing.assert_allclose(F_long, -xi_par * L_ARM * U * e_t, rtol=1e-12, atol=1e-20)
        assert np.linalg.norm(F_side) / np.linalg.norm(F_long) == pytest.approx(2.0, rel=1e-12)
    # 3D: moving along z (the face) is broadside too
    t3, ds = straight_arm(dim=3)
    F_z = model.arm_forces(np.tile([0, 0, U], (len(ds), 1)), t3, ds, W_ARM, H_ARM, L_ARM)[0].sum(0)
    np.testing.assert_allclose(F_z, [0, 0, -xi_perp * L_ARM * U], rtol=1e-12, atol=1e-20)
    # the hand-computed coefficient of the default arm: a = 0.275 mm, ln(L/a) = ln 10 + ln(12/11) = 2.3895965
    assert xi_perp == pytest.approx(4 * math.pi * 1e-3 / 2.3895965, rel=1e-6)
    assert model.rft_coefficients(L_ARM, W_ARM, H_ARM)[0] == pytest.approx(5.25878e-3, rel=1e-5)


def test_rft_travelling_wave_swims_at_taylors_speed():
    """A filament carrying y = b sin(kx - wt) is force-free at U = -1/2 (xi_perp/xi_par - 1)
    w k b^2 (Gray-Hancock / Taylor, O((kb)^2) relative; kb = 0.01 here)."""
    model = FluidModel("stokes")
    lam, omega, b = 1e-3, 2 * math.pi * 2.0, 1e-3 * 0.01 / (2 * math.pi)
    k = 2 * math.pi / lam
    x = np.linspace(0, lam, 400, endpoint=False)          # one wavelength, periodic
    slope, y_t = b * k * np.cos(k * x), -b * omega * np.cos(k * x)
    t = np.column_stack([np.ones_like(x), slope])
    ds = (lam / len(x)) * np.hypot(1, slope)

    def thrust(U):
        v = np.column_stack([np.full_like(x, U), y_t])
        return model.arm_forces(v, t, ds, W_ARM / 10, H_ARM / 10, 10 * lam)[0][:, 0].sum()

    f0, f1 = thrust(0.0), thrust(1e-6)
    U = -f0 * 1e-6 / (f1 - f0)                            # linear in U
    U_taylor = -0.5 * (2.0 - 1.0) * omega * k * b ** 2
    assert U == pytest.approx(U_taylor, rel=1e-3)


def test_cross_flow_and_added_mass_hand_values():
    t, ds = straight_arm(n=3, dim=3)
    U, cd = 0.05, 2.0
    n, z = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    F_side, _ = cross_flow_forces(np.tile(U * n, (3, 1)), t, ds, W_ARM, H_ARM, RHO, cd)
    F_face, _ = cross_flow_forces(np.tile(U * z, (3, 1)), t, ds, W_ARM, H_ARM, RHO, cd)
    F_axial, _ = cross_flow_forces(np.tile([U, 0, 0], (3, 1)), t, ds, W_ARM, H_ARM, RHO, cd)
    # edgewise in plane: frontal height h; along z: the face, w; along t: none
    np.testing.assert_allclose(F_side.sum(0), -0.5 * RHO * cd * H_ARM * U ** 2 * L_ARM * n, rtol=1e-12)
    np.testing.assert_allclose(F_face.sum(0), -0.5 * RHO * cd * W_ARM * U ** 2 * L_ARM * z, rtol=1e-12)
    np.testing.assert_array_equal(F_axial, 0.0)
    A = FluidModel("quasi-steady").arm_added_mass(t, ds, W_ARM, H_ARM).sum(0)
    np.testing.assert_allclose(A, RHO * math.pi / 4 * L_ARM * np.diag([0, H_ARM ** 2, W_ARM ** 2]),
                               rtol=1e-12, atol=1e-20)
    A2 = FluidModel("quasi-steady").arm_added_mass(t[:, :2], ds, W_ARM, H_ARM).sum(0)
    np.testing.assert_allclose(A2, RHO * math.pi / 4 * L_ARM * np.diag([0, H_ARM ** 2]),
                               rtol=1e-12, atol=1e-20)
    Asph = FluidModel("quasi-steady").sphere_added_mass([1e-4, 2e-4], 2)
    np.testing.assert_allclose(Asph[1], 0.5 * RHO * 4 / 3 * math.pi * 8e-12 * np.eye(2), rtol=1e-12)


# ---------------------------------------------------------------------------------------
# Jacobians: central differences
def random_arm(rng, m, dim):
    v = rng.normal(scale=0.05, size=(m, dim))             # 5 cm/s: Re_w ~ 30, quadratic term matters
    t = rng.normal(size=(m, dim))                         # oblique to every axis
    ds = rng.uniform(0.5e-4, 2e-4, m)
    w = rng.uniform(0.2e-3, 0.8e-3, m)
    h = rng.uniform(0.1e-3, 0.6e-3, m)
    return v, t, ds, w, h


def fd_jacobian(force, V, rel_step=1e-5):
    """Per-node (M, d, d) Jacobian by central differences (the forces are node-local)."""
    M, d = V.shape
    J = np.empty((M, d, d))
    for j in range(d):
        step = rel_step * np.maximum(np.linalg.norm(V, axis=1), 1e-3)
        E = np.zeros_like(V)
        E[:, j] = step
        J[:, :, j] = (force(V + E) - force(V - E)) / (2 * step[:, None])
    return J


def assert_jacobian(force_and_jac, V, rtol=1e-6, rel_step=1e-5):
    """Per node: max |J - J_fd| <= rtol max |J|."""
    J = force_and_jac(V)[1]
    Jfd = fd_jacobian(lambda X: force_and_jac(X)[0], V, rel_step)
    scale = np.abs(J).max(axis=(1, 2))
    err = np.abs(J - Jfd).max(axis=(1, 2)) / scale
    assert np.all(err < rtol), err.max()
    return err.max()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", ["stokes", "quasi-steady"])
def test_arm_jacobian_matches_central_differences(model, dim):
    rng = np.random.default_rng(3 + dim)
    v, t, ds, w, h = random_arm(rng, 12, dim)
    fm = FluidModel(model)
    assert_jacobian(lambda X: fm.arm_forces(X, t, ds, w, h, 4e-3), v)
    if model == "quasi-steady":        # the quadratic term alone, so the RFT part cannot hide it
        assert_jacobian(lambda X: cross_flow_forces(X, t, ds, w, h, RHO), v)
        # and velocities nearly along t: the normal speed 1e-3 of |v| (the step must stay
        # well below it: the kink of |u| at u = 0 is 1e-3 |v| away)
        along = t / np.linalg.norm(t, axis=1)[:, None] * 0.05 + 1e-3 * v
        assert_jacobian(lambda X: cross_flow_forces(X, t, ds, w, h, RHO), along, rel_step=1e-8)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", ["stokes", "quasi-steady"])
def test_sphere_jacobian_matches_central_differences(model, dim):
    rng = np.random.default_rng(7 + dim)
    v = rng.normal(scale=0.05, size=(10, dim))
    R = rng.uniform(50e-6, 500e-6, 10)
    fm = FluidModel(model)
    assert_jacobian(lambda X: fm.sphere_forces(X, R), v)


def test_jacobians_are_finite_at_rest():
    t, ds = straight_arm(n=4, dim=3)
    F, J = FluidModel("quasi-steady").arm_forces(np.zeros((4, 3)), t, ds, W_ARM, H_ARM, L_ARM)
    Fs, Js = schiller_naumann_drag(np.zeros((2, 3)), 1e-4, MU, RHO)
    assert np.all(F == 0) and np.all(Fs == 0) and np.all(np.isfinite(J)) and np.all(np.isfinite(Js))
    # at rest the quasi-steady Jacobian is the Stokes one (both quadratic terms are flat)
    np.testing.assert_allclose(J, FluidModel("stokes").arm_forces(np.zeros((4, 3)), t, ds, W_ARM,
                                                                 H_ARM, L_ARM)[1], rtol=1e-14)
    np.testing.assert_allclose(Js, -6 * math.pi * MU * 1e-4 * np.eye(3)[None].repeat(2, 0), rtol=1e-14)


# ---------------------------------------------------------------------------------------
# invariants
@pytest.mark.parametrize("model", ["stokes", "quasi-steady"])
def test_drag_never_does_positive_work(model):
    rng = np.random.default_rng(11)
    fm = FluidModel(model)
    for dim in (2, 3):
        v, t, ds, w, h = random_arm(rng, 200, dim)
        F, J = fm.arm_forces(v, t, ds, w, h, 3e-3)
        assert np.all(np.sum(v * F, axis=1) < 0)
        Fs, Js = fm.sphere_forces(v, w)
        assert np.all(np.sum(v * Fs, axis=1) < 0)
        # the spheres' damping is symmetric negative definite; so is the planar arms'
        assert np.all(np.linalg.eigvalsh(0.5 * (Js + Js.transpose(0, 2, 1))) < 0)
        if dim == 2:
            assert np.all(np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1))) < 0)


def test_stokes_force_is_linear_in_viscosity():
    rng = np.random.default_rng(5)
    v, t, ds, w, h = random_arm(rng, 8, 2)
    one, two = FluidModel("stokes", viscosity="1 mPa s"), FluidModel("stokes", viscosity="2 mPa s")
    np.testing.assert_allclose(two.arm_forces(v, t, ds, w, h, 3e-3)[0],
                               2 * one.arm_forces(v, t, ds, w, h, 3e-3)[0], rtol=1e-13)
    np.testing.assert_allclose(two.sphere_forces(v, w)[0], 2 * one.sphere_forces(v, w)[0], rtol=1e-13)
    # and linear in the velocity: halving v (doubling the period) halves the force
    np.testing.assert_allclose(one.arm_forces(v / 2, t, ds, w, h, 3e-3)[0],
                               one.arm_forces(v, t, ds, w, h, 3e-3)[0] / 2, rtol=1e-13)


def test_none_returns_zeros_of_the_right_shapes():
    rng = np.random.default_rng(2)
    v, t, ds, w, h = random_arm(rng, 5, 3)
    fm = FluidModel("none")
    F, J = fm.arm_forces(v, t, ds, w, h, 3e-3)
    Fs, Js = fm.sphere_forces(v[:, :2], 1e-4)
    assert F.shape == (5, 3) and J.shape == (5, 3, 3) and Fs.shape == (5, 2) and Js.shape == (5, 2, 2)
    assert not F.any() and not J.any() and not Fs.any() and not Js.any()
    assert not fm.arm_added_mass(t, ds, w, h).any() and fm.arm_added_mass(t, ds, w, h).shape == (5, 3, 3)
    assert not fm.sphere_added_mass([1e-4] * 3, 2).any()
    assert not FluidModel("stokes").sphere_added_mass(1e-4).any()      # overdamped: no added mass


# ---------------------------------------------------------------------------------------
# inputs
def test_constants_take_units_and_design_file_tables():
    fm = FluidModel.from_dict({"model": "quasi-steady", "viscosity": "1 cP", "density": "1.05 g/cm^3"})
    assert fm.model == "quasi-steady"
    assert fm.viscosity == pytest.approx(1e-3, rel=1e-14)
    assert fm.density == pytest.approx(1050.0, rel=1e-14)
    assert fm.kinematic_viscosity == pytest.approx(1e-3 / 1050, rel=1e-14)
    assert FluidModel.from_dict({"model": "none"}).viscosity == pytest.approx(1e-3, rel=1e-14)
    # per-node scalars may carry units too
    t, ds = straight_arm(n=5)
    v = np.tile([0.0, 0.01], (5, 1))
    F_si = fm.arm_forces(v, t, ds, W_ARM, H_ARM, L_ARM)[0]
    F_u = fm.arm_forces(v, t, ds, "0.6 mm", "500 um", "3 mm")[0]
    np.testing.assert_allclose(F_u, F_si, rtol=1e-14)
    np.testing.assert_allclose(fm.sphere_added_mass("0.1 mm"), fm.sphere_added_mass(1e-4), rtol=1e-14)


@pytest.mark.parametrize("call,name", [
    (lambda: FluidModel("navier-stokes"), "fluid.model"),
    (lambda: FluidModel(None), "fluid.model"),
    (lambda: FluidModel("stokes", viscosity=-1e-3), "fluid.viscosity"),
    (lambda: FluidModel("stokes", viscosity=None), "fluid.viscosity"),
    (lambda: FluidModel("stokes", viscosity="1000 kg/m^3"), "fluid.viscosity"),
    (lambda: FluidModel("stokes", density="-1 kg/m^3"), "fluid.density"),
    (lambda: FluidModel("stokes", density=0), "fluid.density"),
    (lambda: FluidModel("stokes", drag_coefficient=-2), "fluid.drag_coefficient"),
    (lambda: FluidModel.from_dict({"model": "stokes", "viscocity": "1 mPa s"}), "fluid.viscocity"),
    (lambda: FluidModel.from_dict({"viscosity": "1 mPa s"}), "fluid.model"),
    (lambda: FluidModel.from_dict("stokes"), "fluid"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0], [1, 0]], 1e-4, W_ARM, H_ARM, 1e-4),
     "arm_length"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[0, 0], [1, 0]], 1e-4, W_ARM, H_ARM, L_ARM),
     "tangents"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0, 0]] * 2, 1e-4, W_ARM, H_ARM, L_ARM),
     "tangents"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 3)), [[0, 0, 1]] * 2, 1e-4, W_ARM, H_ARM, L_ARM),
     "tangents"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0]] * 2, -1e-4, W_ARM, H_ARM, L_ARM), "ds"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0]] * 2, 1e-4, ["a", "b"], H_ARM, L_ARM),
     "width"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0]] * 2, 1e-4, W_ARM, "1 T", L_ARM),
     "thickness"),
    (lambda: FluidModel().arm_forces(np.zeros((2, 2)), [[1, 0]] * 3, 1e-4, W_ARM, H_ARM, L_ARM),
     "tangents"),
    (lambda: FluidModel().sphere_added_mass(None), "radius"),
    (lambda: FluidModel().sphere_forces(np.zeros((2, 4)), 1e-4), "v"),
    (lambda: FluidModel().sphere_forces(np.zeros((2, 3)), [1e-4, 0]), "radius"),
    (lambda: reynolds("1 mm/s", "-3 mm", 1000, 1e-3), "length"),
    (lambda: reynolds("1 mm", "3 mm", 1000, 1e-3), "speed"),
])
def test_bad_inputs_name_the_input(call, name):
    with pytest.raises(MagflexInputError, match=rf"^Input {name} must"):
        call()


# ---------------------------------------------------------------------------------------
# dimensionless numbers, hand-computed
def test_reynolds_frequency_reynolds_and_sperm_number_by_hand():
    # 1000 kg/m^3 * 0.01 m/s * 0.003 m / 0.001 Pa s = 30
    assert reynolds("1 cm/s", "3 mm", "1000 kg/m^3", "1 mPa s") == pytest.approx(30.0, rel=1e-14)
    # GUIDE sec. 4: a 3 mm body at 1-5 Hz in water, f L^2 / nu = 9 ... 45
    assert frequency_reynolds("1 Hz", "3 mm", 1000, 1e-3) == pytest.approx(9.0, rel=1e-14)
    assert frequency_reynolds(5, 3e-3, "1 g/cm^3", "1 cP") == pytest.approx(45.0, rel=1e-14)
    # Sp = 3e-3 * (1e-2 * 2 pi * 2 Hz / 1e-9)^(1/4) = 3e-3 * 105.8780 = 0.317634
    assert sperm_number(3e-3, 1e-2, 2.0, 1e-9) == pytest.approx(0.317634, rel=1e-5)
    assert sperm_number("3 mm", "10 mPa s", "2 Hz", "1 nN m^2") == pytest.approx(0.317634, rel=1e-5)
    # the model's own xi_perp for the default arm: 5.25878e-3 Pa s (a = 0.275 mm)
    EI = 1e-9
    assert FluidModel().sperm_number(L_ARM, W_ARM, H_ARM, EI, "2 Hz") == pytest.approx(
        3e-3 * (5.25878e-3 * 4 * math.pi / EI) ** 0.25, rel=1e-5)
