"""Staggered (segregated) coupled solve against the continuation solver and closed forms."""
import numpy as np
import pytest
from scipy.optimize import brentq

import magflex as mf
from magflex.coupled import MagneticLoad, trace
from magflex.validation.staggered import staggered
from magflex.errors import MagflexInputError
from magflex.mechanics.spring import SpringModel

from conftest import R

C_LAW = 1e-9          # N m^4 / T^2: attraction C B^2 / d^4 between the two particles
K_SPRING = 50.0       # N/m
D0 = 3 * R            # centre distance at gap R
B_PI = np.sqrt(4 ** 4 * K_SPRING * D0 ** 5 / (5 ** 5 * C_LAW))   # pull-in field


def dipole_law(X, B):
    r = X[1] - X[0]
    d = np.linalg.norm(r)
    e = r / d
    F1 = -C_LAW * B ** 2 / d ** 4 * e
    return np.array([-F1, F1]), np.zeros((2, 3)), None


def spring_pair(k=K_SPRING, gap="1.0 R"):
    p = mf.Particles.row(2, gap, radius=R, material={"mu_r": 1000})
    return p, SpringModel(p, k, fixed=[0], axes=[[1, 0, 0]])


def exact_distance(B):
    """Stable root of k (d0 - d) = C B^2 / d^4 (d in (4 d0 / 5, d0])."""
    if B == 0:
        return D0
    return brentq(lambda d: K_SPRING * (D0 - d) - C_LAW * B ** 2 / d ** 4, 0.8 * D0, D0, xtol=1e-16)


def test_matches_closed_form_below_pull_in():
    p, model = spring_pair()
    Bs = np.array([0.0, 0.3, 0.6, 0.9]) * B_PI
    res = staggered(model, MagneticLoad(p, force_law=dipole_law), Bs, rtol=1e-8)
    assert res.converged and all(res.converged_flags)
    for st, B in zip(res.states, Bs):
        d = np.linalg.norm(st.positions[1] - st.positions[0])
        # positions converged to 1e-8 of the displacement: the equilibrium to ~1e-8 too
        assert abs(d - exact_distance(B)) <= 1e-7 * max(D0 - d, 1e-30) + 1e-15
    # the fixed-point iteration slows down towards the fold (rate K^-1 K_mag grows)
    assert res.states[3].iterations > res.states[1].iterations
    assert res.info["magnetic_solves"] == sum(res.iterations) - 1   # B = 0 needs no solve


def test_zero_field_gives_zero_displacement():
    p, model = spring_pair()
    res = staggered(model, MagneticLoad(p, force_law=dipole_law), [0.0])
    st = res.states[0]
    assert st.converged and st.iterations == 1
    assert np.array_equal(st.q, model.q0)
    assert np.allclose(st.forces, 0.0) and res.info["magnetic_solves"] == 0


def test_agrees_with_trace_using_the_multipole_forces():
    # real magnetics (multipole, mu_r 1000) on a spring pair: the segregated iteration and
    # the monolithic continuation solve the same equations, so they must agree to their
    # tolerances (positions rtol 1e-7 here, Newton rtol 1e-8 there)
    p, model = spring_pair(k=200.0, gap="0.5 R")
    Bs = [0.0, 0.04, 0.08]
    path = trace(model, MagneticLoad(p, options={"rtol": 1e-9}), B_max=0.08, B_targets=Bs,
                 gap_floor="0.05 R", newton_rtol=1e-8)
    assert path.converged and path.hysteresis is None
    res = staggered(model, MagneticLoad(p, method="multipole", options={"rtol": 1e-9}), Bs,
                    rtol=1e-7)
    assert res.converged
    for a, b in zip(path.loading, res.states):
        assert np.isclose(a.B, b.B)
        scale = np.max(np.abs(a.q)) + 1e-30
        assert np.max(np.abs(a.q - b.q)) <= 1e-5 * scale, (a.q, b.q)
    assert res.states[-1].q[0] < -1e-3 * R      # it did move (towards the fixed particle)


def test_aitken_beats_plain_iteration_near_pull_in():
    p, model = spring_pair()
    load = MagneticLoad(p, force_law=dipole_law)
    B = [0.97 * B_PI]
    plain = staggered(model, load, B, rtol=1e-8, relaxation="none", max_iter=200)
    aitken = staggered(model, load, B, rtol=1e-8, relaxation="aitken")
    assert plain.converged and aitken.converged
    assert aitken.states[0].iterations < plain.states[0].iterations / 2
    d = np.linalg.norm(aitken.states[0].positions[1] - aitken.states[0].positions[0])
    assert abs(d - exact_distance(B[0])) < 1e-6 * (D0 - d)


def test_non_convergence_is_reported_with_the_last_good_state():
    p, model = spring_pair()
    load = MagneticLoad(p, force_law=dipole_law)
    res = staggered(model, load, [0.3 * B_PI, 0.97 * B_PI, 0.99 * B_PI], rtol=1e-6,
                    relaxation="none", max_iter=5)
    assert not res.converged
    assert len(res.states) == 2                 # the sweep stops at the failing field
    assert res.states[0].converged
    bad = res.states[-1]
    assert not bad.converged and bad.iterations == 5
    assert "max_iter" in bad.message and "not attempted" in res.message
    assert res.converged_flags == [True, False]
    assert np.all(np.isfinite(bad.q)) and bad.change > 1e-6
    # the last good state is the mechanics response to the last magnetic forces
    f, _ = model.internal(bad.q)
    assert np.allclose(f, model.generalized_load(bad.q, bad.forces, bad.torques), rtol=1e-9)
    # and it is closer to the true equilibrium than the starting state
    d = np.linalg.norm(bad.positions[1] - bad.positions[0])
    d_prev = np.linalg.norm(res.states[0].positions[1] - res.states[0].positions[0])
    assert abs(d - exact_distance(0.97 * B_PI)) < abs(d_prev - exact_distance(0.97 * B_PI))


def test_beyond_pull_in_no_equilibrium_is_reported():
    p, model = spring_pair()
    res = staggered(model, MagneticLoad(p, force_law=dipole_law), [0.5 * B_PI, 1.3 * B_PI])
    assert res.states[0].converged
    assert not res.converged and not res.states[1].converged
    assert "pull-in" in res.states[1].message
    assert res.states[1].min_gap > 0 and np.all(np.isfinite(res.states[1].q))


@pytest.mark.parametrize("kwargs, match", [
    ({"B_values": [-0.1]}, "B_values"),
    ({"B_values": []}, "B_values"),
    ({"rtol": 0.0}, "rtol"),
    ({"relaxation": "newton"}, "relaxation"),
    ({"predictor": "cubic"}, "predictor"),
    ({"max_iter": 0}, "max_iter"),
    ({"omega": 3.0}, "omega"),
])
def test_bad_input_raises(kwargs, match):
    p, model = spring_pair()
    args = {"B_values": [0.01]}
    args.update(kwargs)
    with pytest.raises(MagflexInputError, match=match):
        staggered(model, MagneticLoad(p, force_law=dipole_law), **args)


def test_mismatched_load_or_model_raises():
    p, model = spring_pair()
    other = mf.Particles.row(2, "0.5 R", radius=R, material={"mu_r": 1000})
    with pytest.raises(ValueError, match="load.particles"):
        staggered(model, MagneticLoad(other, force_law=dipole_law), [0.01])
    with pytest.raises(ValueError, match="load"):
        staggered(model, dipole_law, [0.01])
    with pytest.raises(ValueError, match="model"):
        staggered(object(), MagneticLoad(p, force_law=dipole_law), [0.01])
    # an option the magnetic method does not know is an input error, not a silent failure
    with pytest.raises(MagflexInputError, match="options"):
        staggered(model, MagneticLoad(p, options={"bogus": 1}), [0.01])


def test_agrees_with_trace_on_a_2d_fem_matrix():
    # the FEM mechanics interface (rigid particles with rotations, condensed tangent) with
    # the multipole forces on saturating iron: segregated == monolithic solution
    fem = pytest.importorskip("magflex.mechanics.fem")
    pytest.importorskip("ngsolve")
    p = mf.Particles.row(2, "0.5 R", radius=R, material="iron")
    model = fem.FEMMechanics(fem.Strip("1.2 mm", "0.6 mm", "0.5 mm"), p, dim=2, bc="free",
                             maxh="150 um", h_particle="90 um")
    Bs = [0.0, 0.05, 0.1]          # below this strip's pull-in field (~0.119 T)
    path = trace(model, MagneticLoad(p, options={"rtol": 1e-8}), B_max=0.1, B_targets=Bs,
                 gap_floor="0.05 R", newton_rtol=1e-7)
    res = staggered(model, MagneticLoad(p, options={"rtol": 1e-8}), Bs, rtol=1e-6)
    assert path.converged and res.converged
    # (at B = 0 both are round-off about zero: the tolerance is on the path's motion scale)
    qscale = max(float(np.max(np.abs(a.q))) for a in path.loading)
    for a, b in zip(path.loading, res.states):
        la, lb = a.observables["length_change"], b.observables["length_change"]
        assert abs(la - lb) <= 1e-5 * abs(la) + 1e-15
        np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-5 * float(np.max(np.abs(a.q))) + 1e-12 * qscale)
    assert res.states[-1].observables["length_change"] < -0.04 * R   # the strip shortened


class BentSpring(SpringModel):
    """Particle 1 on a spring to the fixed particle 0 with a weak bending stiffness kb on the
    angle of the pair axis: E = k/2 (d - d0)^2 + kb d0^2/2 phi^2 (q = displacement of 1 in x-y).
    Under axial compression its dead-load tangent loses definiteness transversely."""

    def __init__(self, particles, k, kb):
        super().__init__(particles, k, fixed=[0], axes=[[1, 0, 0], [0, 1, 0]])
        self.kb = kb

    def _grad(self, q):
        r = (self.particle_positions(q)[1] - self.X0[0])[:2]
        d = np.linalg.norm(r)
        phi = np.arctan2(r[1], r[0])
        return self.k[0] * (d - self.d0[0]) * r / d + self.kb * self.d0[0] ** 2 * phi * \
            np.array([-r[1], r[0]]) / d ** 2

    def internal(self, q):
        q = np.asarray(q, float)
        h = 1e-10
        K = np.column_stack([(self._grad(q + h * e) - self._grad(q - h * e)) / (2 * h)
                             for e in np.eye(2)])
        return self._grad(q), 0.5 * (K + K.T)


def test_coupling_stiffness_makes_the_dead_load_instability_harmless():
    # point dipoles (aligning, non-central force) on a bent spring, field tilted by 3 deg.
    # Under the compressive magnetic *dead* load the spring's transverse tangent turns
    # negative (kb below k (d0 - d) / d): the dead-load mechanics step is a buckling problem,
    # and only the magnetic stiffness (which turns the pair back to the field) keeps the
    # coupled state stable -- the situation of the compressed 3D strip.  The pure segregated
    # iteration fails (reported, not raised); with an approximate coupling stiffness in the
    # mechanics step (70% of the true one) Anderson converges to the coupled equilibrium of
    # an independent root solve: the answer does not depend on the approximation.
    beta = np.radians(3.0)
    b = np.array([np.cos(beta), np.sin(beta), 0.0])

    def dipoles(X, B):
        r = X[1] - X[0]
        d = np.linalg.norm(r)
        e = r / d
        c = e @ b
        F1 = C_LAW * B ** 2 / d ** 4 * ((1 - 5 * c * c) * e + 2 * c * b)
        return np.array([-F1, F1]), np.zeros((2, 3)), None

    def approx_stiffness(X, B):
        K = np.zeros((6, 6))
        for col in range(6):
            e = np.zeros(6)
            e[col] = 1e-6 * R
            K[:, col] = (dipoles(X + e.reshape(2, 3), B)[0] -
                         dipoles(X - e.reshape(2, 3), B)[0]).ravel() / 2e-6 / R
        return 0.7 * K

    p = mf.Particles.row(2, "1.0 R", radius=R, material={"mu_r": 1000})
    B = 0.55 * B_PI
    d_ax = brentq(lambda d: K_SPRING * (D0 - d) - 2 * C_LAW * B ** 2 / d ** 4, 0.8 * D0, D0)
    model = BentSpring(p, K_SPRING, kb=0.3 * K_SPRING * (D0 - d_ax) / d_ax)
    load = MagneticLoad(p, force_law=dipoles)
    Bs = [0.25 * B_PI, 0.4 * B_PI, B]
    plain = staggered(model, load, Bs, rtol=1e-8, max_iter=15)
    assert not plain.converged and not plain.states[-1].converged
    res = staggered(model, load, Bs, rtol=1e-9, coupling_stiffness=approx_stiffness)
    assert res.converged and max(res.iterations) <= 15
    assert res.info["coupling_stiffness_evaluations"] == len(Bs)   # frozen per field

    # the coupled equations hold at the reported state (independent of the iteration)
    q = res.states[-1].q
    F, T, _ = dipoles(model.particle_positions(q), B)
    f, K = model.internal(q)
    assert np.linalg.norm(f - model.generalized_load(q, F, T)) < 1e-7 * np.linalg.norm(f)
    # the dead-load tangent there is indefinite, the coupled tangent is not
    Kc = K - model.particle_jacobian(q).T @ (approx_stiffness(model.particle_positions(q), B) / 0.7) \
        @ model.particle_jacobian(q)
    assert np.min(np.linalg.eigvalsh(K)) < 0 < np.min(np.linalg.eigvalsh(0.5 * (Kc + Kc.T)))
    # the state is turned towards the field but held back by the bending stiffness
    r = res.states[-1].positions[1] - res.states[-1].positions[0]
    assert 0.1 * beta < np.arctan2(r[1], r[0]) < beta


def test_moving_air_mesh_forces_are_smooth_and_match_the_fem_solver():
    pytest.importorskip("ngsolve")
    from magflex.validation.staggered import MovingMeshMagnetics

    p = mf.Particles.row(2, "0.5 R", radius=R, material={"mu_r": 1000})
    # coarse (order 2 on R/2: forces within ~5% of the multipole): this checks consistency,
    # not accuracy.  (At order 1 the force error is ~20% and sensitive to the cutoff width,
    # so the 2%-narrower cutoff alone moved the forces by 4%; at order 2 by 0.3%.)
    kw = dict(order=2, maxh=R / 2, box=5)
    mm = MovingMeshMagnetics(p, (1, 0, 0), **kw)
    B = 0.1
    X = p.positions
    F0, T0, ok, _, info = mm(X, B)
    assert ok and info["ndof"] > 0
    # undeformed: the same mesh and potential as magflex.magnetics.fem (cutoff 2% narrower)
    ref = mf.solve_magnetics(p, mf.UniformField(B=B), method="fem", geometry="3d", **kw)
    assert np.max(np.abs(F0 - ref.forces)) < 0.02 * np.max(np.abs(ref.forces))
    assert F0[1, 0] < 0 < F0[0, 0]                       # attraction along the field
    # fixed topology: the force is a smooth function of the positions (second differences
    # ~ h/R of the first ones: measured 3e-3 at h = 1e-3 R, 3e-2 at 1e-2 R; remeshing, or a
    # kink of the cutoff at the symmetric state, makes them 0.1-1 of the first ones)
    e = np.array([[0, 0, 0], [1e-3 * R, 0, 0]])
    Fp, Fm = mm(X + e, B)[0], mm(X - e, B)[0]
    first, second = Fp - Fm, Fp + Fm - 2 * F0
    assert abs(first[1, 0]) > 1e-4 * abs(F0[1, 0])       # it does respond
    assert np.max(np.abs(second)) < 1e-2 * np.max(np.abs(first))
    assert first[1, 0] > 0                  # opening the gap (+x) weakens the pull (F_1x < 0)
    # a move that would crush the gap elements is refused, not silently solved
    with pytest.raises(RuntimeError, match="inverted"):
        mm(X + np.array([[0, 0, 0], [-0.48 * R, 0, 0]]), B)
