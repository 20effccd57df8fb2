"""The magnetic result object (magflex.magnetics.result): its JSON form (keys, units, no
internals) and the assembly torque, whose change of reference point obeys
T(c1) = T(c0) + (c0 - c1) x sum F."""
import json

import numpy as np
import pytest

import magflex as mf
from magflex.magnetics.result import MagneticResult, assembly_torque

R = 180e-6
rng = np.random.default_rng(5)


def _gradient_result():
    # a net force needs a non-uniform field
    pos = np.array([[0, 0, 0], [2.4, 0.3, 0], [1.1, 2.3, 0.4]]) * R
    f = mf.GradientField.axial("80 mT", direction=[1, 0.2, 0], gradient="20 T/m", axis=[0.3, 1, 0])
    return pos, mf.solve_magnetics(mf.Particles(pos, radius=R, material={"mu_r": 1000}), f)


def test_assembly_torque_definition_and_change_of_centre():
    X = rng.normal(size=(5, 3))
    F = rng.normal(size=(5, 3))
    Ts = rng.normal(size=(5, 3))
    T0, c0 = assembly_torque(X, F, Ts)
    np.testing.assert_allclose(c0, X.mean(axis=0), rtol=1e-15, atol=1e-16)   # default: centroid
    brute = sum(np.cross(X[k] - c0, F[k]) for k in range(5)) + Ts.sum(axis=0)
    np.testing.assert_allclose(T0, brute, rtol=0, atol=1e-14 * np.abs(brute).max())
    for c1 in rng.normal(size=(3, 3)):
        T1, c1_out = assembly_torque(X, F, Ts, center=c1)
        np.testing.assert_array_equal(c1_out, c1)
        np.testing.assert_allclose(T1, T0 + np.cross(c0 - c1, F.sum(axis=0)), rtol=0,
                                   atol=1e-14 * np.abs(T1).max())


def test_solver_torque_about_another_centre():
    pos, r = _gradient_result()
    assert np.linalg.norm(r.forces.sum(axis=0)) > 1e-3 * np.abs(r.forces).max()   # net force
    np.testing.assert_allclose(r.center, pos.mean(axis=0), rtol=0, atol=1e-20)
    c1 = np.array([3e-4, -1e-4, 2e-4])
    T1, _ = assembly_torque(pos, r.forces, r.sphere_torques, center=c1)
    np.testing.assert_allclose(T1, r.torque + np.cross(r.center - c1, r.forces.sum(axis=0)), rtol=0,
                               atol=1e-13 * np.abs(T1).max())
    # about a particle's own centre its force has no arm
    T_p, _ = assembly_torque(pos, r.forces, r.sphere_torques, center=pos[0])
    expected = sum(np.cross(pos[k] - pos[0], r.forces[k]) for k in (1, 2)) + r.sphere_torques.sum(axis=0)
    np.testing.assert_allclose(T_p, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


def test_to_dict_is_json_with_si_units():
    _, r = _gradient_result()
    d = r.to_dict()
    s = json.dumps(d)                              # JSON-ready: plain types only
    back = json.loads(s)
    assert set(back) == {"method", "converged", "status", "message", "degree", "residual", "error_estimate",
                         "iterations", "moments", "forces", "sphere_torques", "torque", "center",
                         "coenergy", "counters", "units", "info"}
    assert back["units"] == {"moments": "A*m^2", "forces": "N", "sphere_torques": "N*m", "torque": "N*m",
                             "center": "m", "coenergy": "J"}
    assert back["method"] == "multipole" and back["converged"] is True and back["status"] == "converged"
    np.testing.assert_array_equal(np.array(back["forces"]), r.forces)      # exact round trip
    np.testing.assert_array_equal(np.array(back["moments"]), r.moments)
    np.testing.assert_array_equal(np.array(back["torque"]), r.torque)
    assert back["coenergy"] == r.coenergy and back["degree"] == r.degree
    # the solver's internals ("_a", "_A", ...) and non-JSON values stay out
    assert "_a" in r.info and not any(k.startswith("_") for k in back["info"])
    assert back["info"]["collinear"] is False
    assert back["counters"]["degree"] == r.degree and back["counters"]["iterations"] == r.iterations


def test_status_defaults_and_counters():
    z = np.zeros((1, 3))
    ok = MagneticResult("dipole", z, z, z, np.zeros(3), np.zeros(3), 0.0, True)
    bad = MagneticResult("dipole", z, z, z, np.zeros(3), np.zeros(3), 0.0, False,
                         info={"time_s": 0.5, "refinements": 2, "note": object()})
    assert ok.status == "converged" and bad.status == "not_converged"
    assert MagneticResult("multipole", z, z, z, np.zeros(3), np.zeros(3), 0.0, True,
                          status="unchecked").status == "unchecked"
    assert bad.counters == {"iterations": 0, "time_s": 0.5, "refinements": 2}
    d = bad.to_dict()
    assert "note" not in d["info"] and d["info"]["refinements"] == 2 and d["degree"] is None
    json.dumps(d)
    with pytest.raises(TypeError):
        json.dumps(bad.info)    # (the object itself is not JSON: to_dict filtered it)
