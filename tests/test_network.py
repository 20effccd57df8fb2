"""Rod networks and contact against independent truth: a one-arm network is the strip rod;
a turned network turns its answer; the gripper closes mirror-symmetrically; a cantilever
propped on a rigid disc and two arms pressed together carry the Euler-Bernoulli contact
forces; a flat jaw holds mu N."""
import numpy as np
import pytest

import magflex as mf
from magflex.coupled import MagneticLoad, trace
from magflex.coupled.load import program_field
from magflex.errors import MagflexInputError
from magflex.fields.program import FieldProgram
from magflex.mechanics.rod.network import Arm, RodNetwork
from magflex.robots import ContactModel, RigidObject

from conftest import R

BARE = dict(local_compliance="none", rigid_particles=False)   # no 3D calibration: fast


def newton(model, F, q=None, tol=1e-13, iters=40, increments=10):
    """Equilibrium f_int(q) = P(q)^T F at fixed particle forces F (N, 3), the load applied
    in ``increments`` steps (a contact that closes needs them: one linear step from the
    reference would put the arms far through each other)."""
    q = model.q0.copy() if q is None else q.copy()
    for s in np.linspace(0, 1, increments + 1)[1:]:
        for _ in range(iters):
            f, K = model.internal(q)
            r = f - model.generalized_load(q, s * F, None)
            dq = np.linalg.solve(K - model.load_geometric_stiffness(q, s * F), -r)
            q += dq
            if np.abs(dq).max() < tol:
                break
        else:
            raise AssertionError("Newton did not converge")
    return q


def test_one_arm_network_is_the_strip_rod():
    L, w, t = 3e-3, 0.8e-3, 0.5e-3
    p = mf.Particles.row(4, "1.0 R", radius=R, material="iron", center=[0.1e-3, 0.2e-3, 0])
    rod = mf.RodModel(p, L, w, t, bc="clamped", n_elements=40, local_compliance="stokes")
    arm = Arm(L, w, t, p.moved(p.positions + [L / 2, 0, 0]), root=(-L / 2, 0.0), n_elements=40)
    net = RodNetwork([arm], local_compliance="stokes")
    np.testing.assert_allclose(net.particles.positions, p.positions, atol=1e-18)
    load = lambda: MagneticLoad(p, direction=(1, 0, 0))
    B = np.linspace(0, 0.15, 4)
    a = trace(rod, load(), B_max=0.15, B_targets=B)
    b = trace(net, load(), B_max=0.15, B_targets=B)
    assert a.converged and b.converged
    for pa, pb in zip(a.loading, b.loading):
        np.testing.assert_allclose(pb.positions, pa.positions, rtol=0, atol=1e-10 * L)
        assert pb.observables["bending_angle"] == pytest.approx(pa.observables["bending_angle"], abs=1e-9)


def test_a_turned_network_turns_its_answer():
    L, w, t = 3e-3, 0.6e-3, 0.5e-3
    mk = lambda ang: Arm.with_row(L, w, t, 4, "1.0 R", R, side="center", angle=ang, root=(1e-3, -2e-3),
                                  n_elements=30)
    F = np.zeros((4, 3))
    F[3] = [2e-5, 1e-4, 0]                       # N: a tip-side force, arm frame
    q0 = newton(RodNetwork([mk(0.0)], **BARE), F)
    ang = np.radians(35.0)
    Q = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    n1 = RodNetwork([mk(ang)], **BARE)
    q1 = newton(n1, F @ Q.T)
    X0 = RodNetwork([mk(0.0)], **BARE).particle_positions(q0) - [1e-3, -2e-3, 0]
    X1 = n1.particle_positions(q1) - [1e-3, -2e-3, 0]
    np.testing.assert_allclose(X1, X0 @ Q.T, atol=1e-12 * L)
    # the Jacobian maps like the positions: finite differences
    h = 1e-9
    P = n1.particle_jacobian(q1)
    for c in (0, 7, 20):
        e = np.zeros(n1.n)
        e[c] = h
        fd = (n1.particle_positions(q1 + e) - n1.particle_positions(q1 - e)).ravel() / (2 * h)
        np.testing.assert_allclose(P[:, c], fd, atol=1e-6)


def test_gripper_closes_mirror_symmetrically():
    from magflex.robots import gripper

    rob = gripper(n_elements=24)
    net = rob.network(joints="rigid", **BARE)
    load = MagneticLoad(net.particles, field=program_field(rob.program, 0.0))
    path = trace(net, load, B_max=0.08, B_targets=[0.0, 0.04, 0.08])
    assert path.converged
    o = [p.observables for p in path.loading]
    assert o[0]["opening_change"] == pytest.approx(0.0, abs=1e-15)
    # the jaws close, more at the larger field (F ~ B^2 at small strains)
    assert o[2]["opening_change"] < o[1]["opening_change"] < 0
    X = path.loading[-1].positions
    np.testing.assert_allclose(X[4:, 0], X[:4, 0], atol=1e-9 * 3e-3)
    np.testing.assert_allclose(X[4:, 1], -X[:4, 1], atol=1e-9 * 3e-3)
    assert o[2]["upper.bending_angle"] == pytest.approx(-o[2]["lower.bending_angle"], abs=1e-9)


def _cantilever(L=3e-3, w=0.6e-3, t=0.5e-3, ne=60, r_p=20e-6):
    """A bare strip with one small particle near its tip (the load point) along +x."""
    p = mf.Particles([[L - r_p, 0, 0]], radius=r_p, material="iron")
    return Arm(L, w, t, p, n_elements=ne), L - r_p


def test_cantilever_propped_on_a_disc_carries_the_closed_form_reaction():
    # Euler-Bernoulli: a support at a (touching at rest) under a load P at b > a carries
    # N = P (3b - a) / (2a).  The rod is extensible and geometrically exact: at a tip
    # deflection of 1e-4 L the nonlinear terms are ~1e-8; the penalty (1e4 E per length)
    # sinks in ~1e-6 of the deflection; the rod's discretisation is O(h^2).
    arm, b = _cantilever()
    L, w = arm.length, arm.width
    a = 2e-3                                       # a node (h = 50 um)
    disc = RigidObject("disc", (a, -w / 2 - 40e-6), radius=40e-6)
    E = 2 * mf.matrix_material("silicone").G * 1.49
    # (the penalty's 1 um stiffness ramp would be deeper than this 0.3 um deflection: 1e-10 m)
    net = RodNetwork([arm], contact=ContactModel([disc], stiffness=1e4 * E, smoothing=1e-10), **BARE)
    EI = E * arm.thickness * w ** 3 / 12
    P = 3 * EI / b ** 3 * 1e-4 * L                 # ~1e-4 L of free tip deflection
    F = np.array([[0.0, -P, 0.0]])
    q = newton(net, F)
    rep = net.contact.report(q)
    N_ref = P * (3 * b - a) / (2 * a)
    assert rep["n_active"] == 1
    # measured -2.2e-4 (n = 60 elements; -1.6e-4 at 120; -1.1e-3 with the default penalty 100 E)
    assert rep["object_normal_force"] == pytest.approx(N_ref, rel=5e-4)
    # the disc carries that force, downwards
    np.testing.assert_allclose(rep["object_force"][0], [0.0, -N_ref], rtol=2e-3, atol=1e-6 * N_ref)


def test_two_arms_pressed_together_touch_at_the_tips():
    # two parallel arms, centrelines w + g apart, loads P towards each other at b: the tips
    # touch when each tip has moved g/2; linear superposition gives the contact force
    # N = 3EI/L^3 (P b^2 (3L - b)/(6EI) - g/2)
    arm, b = _cantilever(ne=60)
    L, w, t = arm.length, arm.width, arm.thickness
    g = 20e-6
    up = Arm(L, w, t, arm.particles, root=(0.0, (w + g) / 2), n_elements=60, name="up")
    lo = Arm(L, w, t, arm.particles, root=(0.0, -(w + g) / 2), n_elements=60, name="lo")
    E = 2 * mf.matrix_material("silicone").G * 1.49
    net = RodNetwork([up, lo], contact=ContactModel([], stiffness=1e4 * E, smoothing=1e-10), **BARE)
    EI = E * t * w ** 3 / 12
    P = 3 * EI / b ** 3 * g                        # twice the load that just closes the gap
    F = np.array([[0.0, -P, 0.0], [0.0, P, 0.0]])
    q = newton(net, F)
    rep = net.contact.report(q)
    N_ref = 3 * EI / L ** 3 * (P * b ** 2 * (3 * L - b) / (6 * EI) - g / 2)
    assert rep["n_active"] >= 1 and all(c["with"] in ("up", "lo") for c in rep["contacts"])
    assert rep["total_normal_force"] == pytest.approx(N_ref, rel=5e-4)     # measured 1.3e-4
    X = net.particle_positions(q)
    np.testing.assert_allclose(X[0, :2] * [1, -1], X[1, :2], atol=1e-12)   # mirror images
    tips = net.tips(q)
    assert tips[0, 1] - tips[1, 1] == pytest.approx(w, rel=1e-3)           # touching, not through


def test_flat_jaw_holds_mu_times_the_normal_force():
    arm, b = _cantilever()
    L, w = arm.length, arm.width
    box = RigidObject("box", (2.2e-3, -w / 2 - 0.1e-3, 0), size=(0.6e-3, 0.2e-3, 0.2e-3), friction=0.4)
    E = 2 * mf.matrix_material("silicone").G * 1.49
    net = RodNetwork([arm], contact=ContactModel([box], stiffness=1e4 * E, smoothing=1e-10), **BARE)
    P = 3 * E * arm.thickness * w ** 3 / 12 / b ** 3 * 1e-4 * L
    q = newton(net, np.array([[0.0, -P, 0.0]]))
    rep = net.contact.report(q)
    N = rep["object_normal_force"]
    assert N > 0 and all(c["normal"] == pytest.approx([0.0, 1.0], abs=1e-12) for c in rep["contacts"])
    for e in ([1, 0], [-1, 0]):
        assert net.contact.hold_force(q, e) == pytest.approx(0.4 * N, rel=1e-12)
    # pulling it away from the jaw (along its normal) takes nothing
    assert net.contact.hold_force(q, [0, -1]) == 0.0


def test_network_and_contact_reject_bad_input():
    arm, _ = _cantilever()
    with pytest.raises(MagflexInputError, match="object.center"):
        RodNetwork([arm], contact=ContactModel([RigidObject("disc", (1e-3, 0), radius=1e-4)]), **BARE)
    with pytest.raises(MagflexInputError, match="inside the arm"):
        Arm(1e-3, 0.3e-3, 0.3e-3, mf.Particles([[0.5e-3, 0.1e-3, 0]], radius=R))
    with pytest.raises(MagflexInputError, match="arms"):
        RodNetwork([])
    with pytest.raises(MagflexInputError, match="friction"):
        RigidObject("disc", (0, 0), radius=1e-4, friction=-1)


def test_program_field_scales_the_whole_program():
    prog = FieldProgram("50 mT", (1, 0, 0), gradient="2 T/m")
    f = program_field(prog, 0.0)(0.1)              # B = 100 mT: everything doubled
    np.testing.assert_allclose(f.B(np.zeros((1, 3)))[0], [0.1, 0, 0], rtol=1e-14)
    np.testing.assert_allclose(f.grad_H(np.zeros((1, 3)))[0] * mf.MU0, np.diag([4.0, -2, -2]), rtol=1e-14)


def test_mirror_image_arms_share_one_calibration_and_stay_mirrored():
    # the swimmer's tails carry their rows on opposite sides: one 3D calibration, mirrored
    # (two meshes would differ by their discretisation and break the body's symmetry)
    pytest.importorskip("ngsolve")
    from magflex.robots import swimmer

    rob = swimmer(n_elements=24)
    net = rob.network()                      # 3D-calibrated arms and joints
    assert net.calibration_keys[0] == net.calibration_keys[1]
    assert net.joint_compliances[0] == net.joint_compliances[1] > 0
    ca, cb = net.calibration["upper"], net.calibration["lower"]
    assert ca.get("mirrored") is True and "mirrored" not in cb
    assert ca["end_response_3d"]["Fx"][0] == -cb["end_response_3d"]["Fx"][0]
    load = MagneticLoad(net.particles, field=program_field(rob.program, 0.0))
    path = trace(net, load, B_max=0.12, B_targets=[0.0, 0.12])
    assert path.converged
    X = path.loading[-1].positions
    np.testing.assert_allclose(X[4:, 0], X[:4, 0], atol=1e-9 * 3e-3)
    np.testing.assert_allclose(X[4:, 1], -X[:4, 1], atol=1e-9 * 3e-3)
    o = path.loading[-1].observables
    assert o["opening_change"] < 0           # inner rows: the tail ends close


def test_elastic_root_adds_its_compliance_to_a_cantilever():
    # an end moment M on a bare strip with a root compliance c: tip rotation M (L/EI + c),
    # tip deflection M (L^2/(2 EI) + c L) at small M (the rod is exact for a uniform
    # moment: a circle); and the tangent is the energy's gradient's
    arm, _ = _cantilever(ne=40)
    L = arm.length
    rod0 = RodNetwork([arm], **BARE).rods[0]
    EI = rod0.EI0
    c = 0.3 * L / EI
    net = RodNetwork([arm], joints=[c], **BARE)
    rod = net.rods[0]
    M = 1e-3 * EI / L                      # a tip rotation of ~1e-3 rad
    q, _ = rod.solve(rod.end_moment_load(M))
    assert np.radians(rod.end_angle(q)) == pytest.approx(M * (L / EI + c), rel=1e-6)
    assert rod.nodes(q)[-1, 1] == pytest.approx(M * (L ** 2 / (2 * EI) + c * L), rel=2e-3)
    rng = np.random.default_rng(1)
    qq = np.zeros(rod.n)
    qq[:rod.nr] = np.cumsum(rng.normal(size=rod.nr)) * 1e-7
    f, _ = rod.internal(qq)
    h = 1e-9
    fd = np.array([(rod.energy(qq + h * e) - rod.energy(qq - h * e)) / (2 * h) for e in np.eye(rod.n)])
    assert np.abs(fd - f).max() < 1e-7 * np.abs(f).max()


def test_calibrated_joints_reproduce_the_body_fem_and_keep_the_mirror():
    pytest.importorskip("ngsolve")
    from magflex.robots import gripper

    net = gripper(n_elements=24).network(contact=False, joints="calibrated", local_compliance="stokes")
    c = net.joint_compliances
    info = net.calibration["joints"]
    assert c[0] == c[1] > 0                                  # mirror-image jaws: one value
    # with the root compliance the network moves the outermost particle under the unit torque
    # as the 3D FEM of the body did (mean of the two jaws: the mesh's asymmetry is averaged)
    N = len(net.particles)
    for k, i in enumerate((3, 7)):
        T = np.zeros((N, 3))
        T[i, 2] = 1.0
        _, K = net.elastic(net.q0)
        dq = np.linalg.solve(K, net.generalized_load(net.q0, np.zeros((N, 3)), T))
        a = net.arms[k]
        nrm = np.array([-np.sin(a.angle), np.cos(a.angle), 0.0])
        u = float(nrm @ (net.particle_jacobian(net.q0) @ dq).reshape(N, 3)[i])
        assert u == pytest.approx(np.mean(info["sideways_fem_m_per_Nm"]), rel=1e-6)


def test_fused_body_kinematics_is_the_arms_own_and_its_jacobian_differentiates_it():
    """The one-pass kinematics of every arm (the time integrator's) against the per-arm
    methods (nodes, particle centres, Jacobian) and against central differences of its own
    positions, on two turned arms with local offsets at a bent state."""
    L, w, t = 3e-3, 0.8e-3, 0.5e-3
    arms = [Arm.with_row(L, w, t, 3, "1.0 R", R, side=side, angle=ang, root=root, n_elements=20)
            for side, ang, root in (("left", 0.4, (0.0, 0.5e-3)), ("right", -0.7, (0.2e-3, -0.5e-3)))]
    net = RodNetwork(arms, local_compliance="stokes", rigid_particles=False)
    assert all(r.n > r.nr for r in net.rods)           # the offsets are coordinates
    q = np.random.default_rng(3).normal(size=net.n) * 3e-5
    nodes, X, J = net.body_kinematics(q)
    np.testing.assert_allclose(nodes, np.vstack(net.arm_nodes(q)), rtol=0, atol=1e-15 * L)
    np.testing.assert_allclose(X, net.particle_positions(q)[:, :2], rtol=0, atol=1e-15 * L)
    P = net.particle_jacobian(q).reshape(len(X), 3, net.n)
    np.testing.assert_allclose(J, P[:, :2], rtol=0, atol=1e-13)
    assert np.all(P[:, 2] == 0)
    h = 1e-10
    for c in (0, 11, net.rods[0].nr + 1, net.n - 1):
        e = np.zeros(net.n)
        e[c] = h
        fd = (net.body_kinematics(q + e)[1] - net.body_kinematics(q - e)[1]) / (2 * h)
        np.testing.assert_allclose(J[:, :, c], fd, rtol=0, atol=1e-6)
        if c in (net.rods[0].nr + 1, net.n - 1):    # an offset moves its particle along a unit vector
            assert np.linalg.norm(J[:, :, c], axis=1).max() == pytest.approx(1.0, abs=1e-12)
    # the load terms of the same pass: the torques' load and the geometric stiffness
    rng = np.random.default_rng(4)
    F = rng.normal(size=(len(X), 3)) * 1e-4
    Tz = rng.normal(size=len(X)) * 1e-7
    Q, K = net.stacked.load_terms(q, F, Tz)
    np.testing.assert_allclose(Q, net.torque_load(q, Tz), rtol=0, atol=1e-14 * np.abs(Q).max())
    K0 = net.load_geometric_stiffness(q, F)
    np.testing.assert_allclose(K, K0, rtol=0, atol=1e-14 * np.abs(K0).max())
    assert np.abs(K0).max() > 0 and np.abs(K[net.rods[0].nr]).max() > 0   # (offset rows too)
    assert net.stacked.load_terms(q, F, Tz, jacobian=False)[1] is None


def test_mirror_twin_arms_are_evaluated_together_with_the_same_numbers():
    """Arms that are mirror images in their own frames (rows on the left and right edges,
    any roots and angles) are found as twins and evaluated in one batch, the second
    mirrored: the same forces and tangent as arm by arm; a row shifted along one arm, or
    another count, is no twin."""
    L, w, t = 3e-3, 0.8e-3, 0.5e-3
    mk = lambda side, ang, root, at=None, count=3: Arm.with_row(L, w, t, count, "1.0 R", R, side=side, at=at,
                                                               angle=ang, root=root, n_elements=20)
    arms = [mk("left", 0.3, (0.0, 0.5e-3)), mk("right", -0.3, (0.0, -0.5e-3))]
    net = RodNetwork(arms, local_compliance="stokes", rigid_particles=False)
    (k0, k1, S), = net.twins()
    assert (k0, k1) == (0, 1) and set(np.unique(S)) == {-1.0, 1.0}
    q = np.random.default_rng(6).normal(size=net.n) * 3e-6
    f, K = net.elastic(q)
    net._twins = []                                      # arm by arm
    f0, K0 = net.elastic(q)
    np.testing.assert_allclose(f, f0, rtol=0, atol=1e-12 * np.abs(f0).max())
    np.testing.assert_allclose(K, K0, rtol=0, atol=1e-10 * np.abs(K0).max())
    for other in (mk("right", -0.3, (0.0, -0.5e-3), at=1.6e-3), mk("right", -0.3, (0.0, -0.5e-3), count=2)):
        assert RodNetwork([arms[0], other], local_compliance="stokes", rigid_particles=False).twins() == []
