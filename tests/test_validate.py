"""Shared input checks (magflex.validate): accepted values are returned converted, rejected
ones raise MagflexInputError (a ValueError) with the message pattern
``Input <name> must be <expected>; instead received <value>``."""
import re

import numpy as np
import pytest

from magflex import validate as v
from magflex.errors import MagflexInputError

PATTERN = re.compile(r"^Input (\S+) must be .+; instead received .+$", re.S)


def _message(fn, *args, **kw):
    with pytest.raises(MagflexInputError) as exc:
        fn(*args, **kw)
    assert isinstance(exc.value, ValueError)
    msg = str(exc.value)
    m = PATTERN.match(msg)
    assert m, msg
    return m.group(1), msg


def test_array_accepts_and_converts():
    a = v.array([1, 2, 3], "x", (3,))
    assert a.dtype == float and a.shape == (3,)
    np.testing.assert_array_equal(a, [1.0, 2.0, 3.0])
    b = v.array([[1, 2, 3], [4, 5, 6]], "x", (-1, 3))   # -1: any length
    assert b.shape == (2, 3)
    assert v.array(np.zeros((0, 3)), "x", (-1, 3)).shape == (0, 3)
    assert v.array([1, 2], "i", (2,), dtype=int).dtype.kind == "i"


@pytest.mark.parametrize("value,shape,expected", [
    ("abc", (3,), "an array of numbers with shape (3)"),
    ([1.5, "a"], (2,), "an array of numbers with shape (2)"),
    ([1, 2], (3,), "an array with shape (3)"),
    ([[1, 2]], (-1, 3), "an array with shape (N, 3)"),
    ([1, 2, 3], (-1, 3), "an array with shape (N, 3)"),
    ([1, np.nan, 3], (3,), "finite (no NaN or inf)"),
    ([[1, 2, np.inf]], (-1, 3), "finite (no NaN or inf)"),
])
def test_array_rejects(value, shape, expected):
    name, msg = _message(v.array, value, "positions", shape)
    assert name == "positions"
    assert f"must be {expected}; instead received" in msg


def test_array_error_reports_the_received_shape():
    _, msg = _message(v.array, np.zeros((4, 2)), "positions", (-1, 3))
    assert msg.endswith("'shape (4, 2)'")


def test_unit_vector():
    u = v.unit_vector([0, 3, 4], "direction")
    np.testing.assert_allclose(u, [0, 0.6, 0.8], rtol=0, atol=1e-16)
    rng = np.random.default_rng(0)
    for x in rng.normal(size=(20, 3)) * np.logspace(-100, 100, 20)[:, None]:
        u = v.unit_vector(x, "direction")
        assert abs(np.linalg.norm(u) - 1) < 4e-16
        np.testing.assert_allclose(np.cross(u, x), 0, atol=1e-15 * np.linalg.norm(x))   # parallel
        assert u @ x > 0                                                               # same sense
    name, msg = _message(v.unit_vector, [0, 0, 0], "direction")
    assert name == "direction" and "a non-zero 3-vector" in msg
    _message(v.unit_vector, [1, 2], "direction")
    _message(v.unit_vector, [1, np.nan, 0], "direction")


def test_unit_vector_of_huge_components():
    np.testing.assert_allclose(v.unit_vector([1e200, 0, 0], "direction"), [1, 0, 0])


@pytest.mark.parametrize("x", [1, 2.5, 1e-300, np.float32(3.0)])
def test_positive_accepts(x):
    out = v.positive(x, "k")
    assert isinstance(out, float) and out == float(x)


@pytest.mark.parametrize("x", [0, 0.0, -1, -1e-300, np.inf, -np.inf, np.nan])
def test_positive_rejects(x):
    name, msg = _message(v.positive, x, "stiffness")
    assert name == "stiffness" and "a positive finite number" in msg and repr(x) in msg


def test_fail_message():
    with pytest.raises(MagflexInputError, match=r"^Input gap must be >= 0; instead received -1\.0$"):
        v.fail("gap", ">= 0", -1.0)
