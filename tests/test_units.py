"""Units at the boundary (magflex.units): conversions against hand-written SI factors,
round trips, the sweep syntax and the error messages."""
import math

import numpy as np
import pytest

from magflex.errors import MagflexInputError
from magflex.units import DIMENSIONS, MU0, B_to_H, Q_, parse_sweep, to_si


def test_mu0_is_the_paper_value():
    # the classical 4 pi 1e-7 H/m exactly (not the SI 2019 value, which differs by ~1e-10)
    assert MU0 == 4e-7 * math.pi
    assert abs(MU0 / 1.25663706212e-6 - 1) < 1e-9


@pytest.mark.parametrize("text,dimension,si", [
    ("100 mT", "magnetic_flux_density", 0.1),
    ("1 T", "magnetic_flux_density", 1.0),
    ("1 kA/m", "magnetic_field_strength", 1e3),
    ("1.71 MA/m", "magnetization", 1.71e6),
    ("180 um", "length", 180e-6),
    ("3 mm", "length", 3e-3),
    ("0.0308 MPa", "pressure", 30800.0),
    ("21.4 kPa", "pressure", 21400.0),
    ("1 g/cm^3", "density", 1000.0),
    ("3 T/m", "field_gradient", 3.0),
    ("2 uN", "force", 2e-6),
    ("5 ms", "time", 5e-3),
    ("2 kHz", "frequency", 2e3),
    ("5 %", "dimensionless", 0.05),
])
def test_to_si_against_hand_written_factors(text, dimension, si):
    v = to_si(text, dimension)
    assert isinstance(v, float)
    assert v == pytest.approx(si, rel=1e-14, abs=0)


def test_round_trips_through_pint():
    # SI value -> pint quantity in another unit -> back: the same number
    for dimension, x, unit in (("magnetic_flux_density", 0.137, "mT"), ("length", 2.5e-4, "um"),
                               ("pressure", -20100.0, "MPa"), ("magnetic_field_strength", 8e4, "kA/m")):
        q = Q_(x, DIMENSIONS[dimension][1]).to(unit)
        assert to_si(q, dimension) == pytest.approx(x, rel=1e-14, abs=0)
        assert to_si(f"{q.magnitude!r} {unit}", dimension) == pytest.approx(x, rel=1e-14, abs=0)


def test_numbers_are_taken_as_si_and_arrays_keep_their_shape():
    assert to_si(0.25, "length") == 0.25 and isinstance(to_si(3, "length"), float)
    a = to_si([[1, 2], [3, 4]], "length")
    assert isinstance(a, np.ndarray) and a.dtype == float and a.shape == (2, 2)
    np.testing.assert_array_equal(a, [[1, 2], [3, 4]])
    np.testing.assert_allclose(to_si(Q_(np.array([1.0, 2.0]), "mT"), "magnetic_flux_density"),
                               [1e-3, 2e-3], rtol=1e-15, atol=0)


@pytest.mark.parametrize("value,dimension,match", [
    ("1 T", "length", "must have dimension of length"),
    ("2 mm", "magnetic_flux_density", "must have dimension of magnetic flux density"),
    ("1 kg", "pressure", "must have dimension of pressure"),
    (Q_(1.0, "s"), "length", "must have dimension of length"),
    ("bogus unit", "length", "must be a quantity in m units"),
    (float("nan"), "length", "must be finite"),
    ([1.0, np.inf], "length", "must be finite"),
    ("inf mT", "magnetic_flux_density", "must be finite"),
])
def test_to_si_rejects_wrong_dimension_and_non_finite_values(value, dimension, match):
    with pytest.raises(MagflexInputError, match=match) as exc:
        to_si(value, dimension, name="gap")
    assert "Input gap" in str(exc.value) and "instead received" in str(exc.value)


def test_to_si_unknown_dimension_name():
    with pytest.raises(KeyError):
        to_si("1 m/s", "speed")


def test_bare_number_in_a_string_is_si():
    assert to_si("5", "length") == 5.0
    np.testing.assert_allclose(parse_sweep("0.1:0.2:3"), [0.1, 0.15, 0.2])


def test_parse_sweep():
    np.testing.assert_allclose(parse_sweep("0:250 mT:26"), np.linspace(0, 0.25, 26), rtol=0, atol=1e-17)
    np.testing.assert_allclose(parse_sweep("20:100 mT:5"), [0.02, 0.04, 0.06, 0.08, 0.1], rtol=1e-14, atol=0)
    np.testing.assert_allclose(parse_sweep(" 1 : 3 kA/m : 3 ", "magnetic_field_strength"),
                               [1e3, 2e3, 3e3], rtol=1e-14, atol=0)
    single = parse_sweep("100 mT")
    assert single.shape == (1,) and single[0] == pytest.approx(0.1, rel=1e-15)
    # start and stop equal: a constant sweep
    np.testing.assert_allclose(parse_sweep("50:50 mT:3"), [0.05] * 3, rtol=1e-15, atol=0)


@pytest.mark.parametrize("text,match", [
    ("0:250 mT:1", "point count >= 2"),
    ("0:250 mT:x", "point count >= 2"),
    ("0:250 mT:2.5", "point count >= 2"),
    ("250:0 mT:5", "must increase"),
    ("0:250 mT", "start:stop unit:count"),
    ("0:1:2:3", "start:stop unit:count"),
    ("0:1 m:3", "dimension of magnetic flux density"),
])
def test_parse_sweep_errors(text, match):
    with pytest.raises(MagflexInputError, match=match):
        parse_sweep(text)


def test_B_to_H():
    assert B_to_H(1.0) == pytest.approx(1 / (4e-7 * math.pi), rel=1e-15)
    np.testing.assert_allclose(B_to_H([0.1, 0.2]) * MU0, [0.1, 0.2], rtol=1e-15, atol=0)
    assert to_si("1 T", "magnetic_flux_density") / MU0 == pytest.approx(795774.7154594767, rel=1e-14)
