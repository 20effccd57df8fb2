"""Coupled equilibrium and continuation on model problems with known answers."""
import numpy as np
import pytest

import magflex as mf
from magflex.coupled import MagneticLoad, trace
from magflex.mechanics.spring import SpringModel
from magflex.units import MU0

from conftest import C_LAW, R, dipole_law



def spring_pair(k=50.0, gap="1.0 R"):
    p = mf.Particles.row(2, gap, radius=R, material={"mu_r": 1000})
    return p, SpringModel(p, k, fixed=[0], axes=[[1, 0, 0]])


def test_pull_in_field_matches_closed_form():
    k = 50.0
    p, model = spring_pair(k)
    d0 = 3 * R
    # k (d0 - d) = c B^2/d^4 has its fold at d = 4 d0/5: B_pi^2 = 4^4 k d0^5 / (5^5 c)
    B_pi = np.sqrt(4 ** 4 * k * d0 ** 5 / (5 ** 5 * C_LAW))
    path = trace(model, MagneticLoad(p, force_law=dipole_law), B_max=1.5 * B_pi, gap_floor="0.05 R")
    folds = [e for e in path.events if e["kind"] == "limit_point"]
    assert path.converged
    assert folds and folds[0]["direction"] == "max"
    # fold located by a secant search for t_B = 0 within the step (Newton rtol 1e-5)
    assert np.isclose(folds[0]["B"], B_pi, rtol=1e-4)
    # after the snap the pair sits on the contact branch; unloading releases lower: hysteresis
    lo, hi = path.hysteresis
    assert lo < hi and np.isclose(hi, B_pi, rtol=1e-4)
    assert any(e["kind"] == "contact" for e in path.events)
    loaded = [pt for pt in path.loading if pt.B > B_pi * 1.01]
    unloaded = [pt for pt in path.unloading if lo * 1.01 < pt.B < B_pi * 0.99]
    assert all(pt.min_gap < 0.05 * R for pt in loaded)        # snapped into contact
    assert all(pt.min_gap < 0.05 * R for pt in unloaded)      # still in contact while unloading
    # load control: the first field past the fold snaps (settling from the last state
    # finds the contact state), the first one below the release snaps back onto the free
    # branch, where unloading retraces loading; every reported state is a stable one
    first = next(pt for pt in path.loading if pt.B > B_pi)
    assert any(e["kind"] == "snap" for e in first.events)
    back = next(pt for pt in path.unloading[::-1] if pt.B < lo)
    assert any(e["kind"] == "snap" for e in back.events) and back.min_gap > 0.5 * R
    for a, b in zip(path.loading, path.unloading):
        assert a.converged and b.converged and a.stable and b.stable
        if a.B < lo:
            # both converged to the Newton residual tolerance 1e-5, which near the fold (the
            # tangent stiffness falls towards zero there) is ~1e-5 of the displacement
            # (measured 1.2e-5): 1e-4 relative; the other (contact) branch is 0.4 R away
            assert np.allclose(a.q, b.q, rtol=1e-4, atol=1e-9 * R)


def test_stable_branch_matches_equilibrium_equation():
    k = 50.0
    p, model = spring_pair(k)
    path = trace(model, MagneticLoad(p, force_law=dipole_law), B_max=3e-4, gap_floor="0.05 R")
    assert path.hysteresis is None   # below pull-in: no fold, loading == unloading
    for pt in path.loading[1:]:
        d = np.linalg.norm(pt.positions[1] - pt.positions[0])
        assert np.isclose(k * (3 * R - d), C_LAW * pt.B ** 2 / d ** 4, rtol=1e-8)
    for a, b in zip(path.loading, path.unloading):
        assert np.allclose(a.q, b.q, atol=1e-9 * R)


def test_zero_field_gives_zero_deformation():
    p, model = spring_pair()
    path = trace(model, MagneticLoad(p), B_max=0.05, B_targets=[0.0], gap_floor="0.05 R")
    assert np.allclose(path.loading[0].q, 0.0)
    assert path.loading[0].converged


def test_reversed_field_gives_same_deformation_with_real_magnetics():
    # soft iron: F(-B) = F(B), so the equilibrium is the same for either field direction
    p, model = spring_pair(k=200.0)
    out = []
    for d in ([1, 0, 0], [-1, 0, 0]):
        path = trace(model, MagneticLoad(p, direction=d), B_max=0.1,
                     B_targets=[0.05, 0.1], gap_floor="0.05 R")
        out.append(np.array([pt.q for pt in path.loading]))
    assert np.allclose(out[0], out[1], atol=1e-9 * R)
    assert np.all(out[0][:, 0] < 0)  # particle 1 moves towards the fixed particle 0


def test_multipole_pull_in_of_two_spheres_on_a_spring():
    # the real multipole force on a spring: the traced fold must satisfy both
    # G = 0 and dG/dd = 0, i.e. k = dF/dd at the fold (checked with the exact stiffness)
    k = 20.0
    p, model = spring_pair(k, gap="0.5 R")
    load = MagneticLoad(p, options={"rtol": 1e-7})
    path = trace(model, load, B_max=0.075, B_targets=[0.03, 0.06, 0.075], gap_floor="0.1 R")
    folds = [e for e in path.events if e["kind"] == "limit_point" and e["direction"] == "max"]
    assert folds, "a spring this soft must pull in below 0.075 T"
    Bf = folds[0]["B"]
    # independent check: maximise B^2(d) = k (d0 - d) / f(d), f = |F|/B^2 at 1 T (linear
    # iron: F ~ B^2), by a bounded scalar search over the centre distance d
    from scipy.optimize import minimize_scalar
    d0 = 2.5 * R

    def negB2(d):
        r = mf.solve_magnetics(mf.Particles([[0, 0, 0], [d, 0, 0]], radius=R, material={"mu_r": 1000}),
                               mf.UniformField("1 T"), rtol=1e-9)
        return -k * (d0 - d) / (-r.forces[1, 0])
    opt = minimize_scalar(negB2, bounds=(2.05 * R, d0 - 1e-3 * R), method="bounded",
                          options={"xatol": 1e-5 * R})
    assert 2.05 * R < opt.x < d0
    # the fold is located by a secant search within the step; multipole rtol 1e-7
    assert np.isclose(Bf, np.sqrt(-opt.fun), rtol=2e-4)
    # and the load-controlled loading path snaps into contact there
    assert path.hysteresis is not None and np.isclose(path.hysteresis[1], Bf)
