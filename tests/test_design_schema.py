"""The design-file schema (magflex.design.schema): every kind of value, every message names
its key path and says what was expected and what was received; cross-field checks."""
import copy
import math
import re
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from magflex.cli import main
from magflex.design import designfile, schema
from magflex.design.designfile import design_from_dict, load_design
from magflex.errors import DesignFileError, MagflexInputError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def raw_of(name):
    return tomllib.loads((EXAMPLES / name).read_text())


ROW4 = raw_of("row4.toml")                  # particles (layout), field, solver
COMPRESSION = raw_of("compression.toml")    # + matrix, deform
PAIR = raw_of("pair.toml")                  # particles (positions)


def edited(base, path, value=None, delete=False):
    """A deep copy of ``base`` with the entry at dotted ``path`` set (or deleted)."""
    d = copy.deepcopy(base)
    *parents, last = path.split(".")
    t = d
    for p in parents:
        t = t.setdefault(p, {})
    if delete:
        t.pop(last, None)
    else:
        t[last] = value
    return d


def error_of(raw, **kw) -> DesignFileError:
    with pytest.raises(DesignFileError) as exc:
        design_from_dict(raw, **kw)
    return exc.value


def assert_error(raw, key_path, *fragments, **kw):
    e = error_of(raw, **kw)
    assert e.key_path == key_path, str(e)
    msg = str(e)
    assert msg.startswith(f"design file entry '{key_path}': "), msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


# -- the examples -----------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_examples_load_and_pass_the_schema(path):
    raw = tomllib.loads(path.read_text())
    t = time.perf_counter()
    if "study" in raw:                    # a study file (`magflex sweep`), not a design
        from magflex.study import load_study

        assert len(load_study(path).parameters) >= 1
        return
    if "goal" in raw:                     # a goal file (`magflex optimize`), not a design
        from magflex.study.goal import load_goal

        assert len(load_goal(path).bounds) >= 1
        return
    if "robot" in raw:                    # a robot design file (`magflex robot`)
        from magflex.robots.designfile import load_robot

        d = load_robot(path)
        assert time.perf_counter() - t < 1.0
        assert len(d.robot.arms) >= 1 and d.sweep.max() > 0
        return
    d = load_design(path)
    assert time.perf_counter() - t < 1.0
    assert len(d.particles) >= 1
    schema.check_raw(raw, base=path.parent)


def test_key_sets_come_from_the_schema_and_keep_their_meaning():
    assert designfile.TOP_KEYS == {"name", "description", "particles", "field", "solver", "matrix", "deform"}
    assert designfile.PARTICLE_KEYS == {"radius", "material", "unit", "positions", "layout", "csv"}
    assert designfile.LAYOUT_KEYS == {"kind", "count", "gap", "direction", "center"}
    assert designfile.FIELD_KEYS == {"B", "H", "direction", "gradient", "origin"}
    assert designfile.SOLVER_KEYS == {"method", "rtol", "degree", "max_degree", "order", "maxh"}
    assert designfile.MATRIX_KEYS == {"material", "shape", "length", "width", "thickness", "bc", "model",
                                      "n_elements", "maxh", "order", "outline", "unit"}
    assert designfile.DEFORM_KEYS == {"field", "gap_floor", "method", "rtol"}
    assert designfile.MATRIX_KEYS == schema.keys_of("matrix")


def test_reference_lists_every_key():
    ref = schema.reference()
    for sec, keys in (("", designfile.TOP_KEYS), ("particles", designfile.PARTICLE_KEYS),
                      ("particles.layout", designfile.LAYOUT_KEYS), ("field", designfile.FIELD_KEYS),
                      ("solver", designfile.SOLVER_KEYS), ("matrix", designfile.MATRIX_KEYS),
                      ("deform", designfile.DEFORM_KEYS)):
        for k in keys:
            assert f"`{sec + '.' if sec else ''}{k}`" in ref
    assert "`particles.material.Ms  { chi0, Ms }`" in ref
    assert "`matrix.material.alpha  { mu, alpha, nu, density }`" in ref


def test_errors_are_value_errors():
    e = error_of(edited(ROW4, "solver.rtol", "abc"))
    assert isinstance(e, MagflexInputError) and isinstance(e, ValueError)


# -- the issue's tracebacks (TypeError before) ------------------------------------------

@pytest.mark.parametrize("path, value", [
    ("solver.rtol", "abc"), ("solver.rtol", True), ("matrix.width", [1, 2]), ("matrix.width", "abc"),
    ("matrix.thickness", {"a": 1}), ("matrix.thickness", "abc"), ("deform.gap_floor", [1]),
    ("deform.gap_floor", {"a": 1}), ("deform.gap_floor", True)])
def test_issue_tracebacks_are_design_file_errors(path, value):
    base = COMPRESSION if not path.startswith("solver") else ROW4
    e = error_of(edited(base, path, value))
    assert e.key_path == path


def test_cli_exit_2_with_the_key_path(tmp_path, capsys):
    f = tmp_path / "d.toml"
    f.write_text((EXAMPLES / "row4.toml").read_text().replace("rtol = 1e-6", "rtol = true"))
    assert main(["forces", str(f), "--json"]) == 2
    err = capsys.readouterr().err
    assert "design file entry 'solver.rtol': must be a number in (0, 1); instead received true" in err


# -- quantities ------------------------------------------------------------------------

def test_quantity_accepts_strings_with_units_and_si_numbers():
    d = design_from_dict(edited(COMPRESSION, "matrix.width", 0.0006))
    assert d.matrix["width"] == pytest.approx(6e-4)
    d = design_from_dict(edited(COMPRESSION, "matrix.width", "600 um"))
    assert d.matrix["width"] == pytest.approx(6e-4)
    d = design_from_dict(edited(ROW4, "field.B", "-100 mT"))      # a negative field reverses
    assert d.field.B0 == pytest.approx(0.1) and d.field.direction[0] == -1
    d = design_from_dict(edited(edited(ROW4, "field.B", delete=True), "field.H", "79.577 kA/m"))
    assert d.field.B0 == pytest.approx(0.1, rel=1e-4)


@pytest.mark.parametrize("value, note", [
    ("3 T", '"3 T" (a magnetic flux density)'), ("100 mT", '"100 mT" (a magnetic flux density)'),
    ("1 kg", '"1 kg" (a mass)'), ("1 kg m", "(units 'kilogram * meter')"),
    (math.nan, "nan (not a finite number)"), (math.inf, "inf (not a finite number)"),
    ("nan mm", '"nan mm" (not a finite number)'), ("1e400 mm", "(not a finite number)"),
    (True, "true (a boolean)"), ([1, 2], "[1, 2]"), ({"a": 1}, "{ a = 1 }"), (-1, "-1"), (0, "0"),
    ("-0.6 mm", '"-0.6 mm"'), ("abc", '"abc" (not a number with units)'), ("", '"" (an empty string)'),
    ([], "[]")])
def test_quantity_errors(value, note):
    assert_error(edited(COMPRESSION, "matrix.width", value), "matrix.width",
                 'must be a positive length (e.g. "0.6 mm" or a number in m); instead received', note)


def test_wrong_unit_for_a_field():
    assert_error(edited(ROW4, "field.B", "100 mm"), "field.B",
                 'must be a magnetic flux density (e.g. "100 mT" or a number in T)',
                 'instead received "100 mm" (a length)')
    assert_error(edited(edited(ROW4, "field.B", delete=True), "field.H", "100 mT"), "field.H",
                 "magnetic field strength", "(a magnetic flux density)")


def test_numeric_power_towers_are_refused_without_evaluating_them():
    t = time.perf_counter()
    for s in ("10**10**10 mm", "9^9^9 um", "m**9**9**9", "2**64 mm"):
        assert_error(edited(COMPRESSION, "matrix.length", s), "matrix.length", "powers of numbers")
    assert time.perf_counter() - t < 1.0
    # units with powers are fine
    design_from_dict(edited(COMPRESSION, "matrix.material", {"C10": "30.8 kg/m/s^2", "C01": "-20.1 kg m**-1 s**-2",
                                                             "density": "1030 kg/m^3"}))


def test_huge_integers_are_not_a_traceback():
    assert_error(edited(COMPRESSION, "matrix.width", 10 ** 400), "matrix.width", "(not a finite number)")
    assert_error(edited(ROW4, "solver.rtol", 10 ** 400), "solver.rtol")
    assert_error(edited(ROW4, "particles.layout.count", 10 ** 400), "particles.layout.count")


# -- numbers, integers, enums, booleans, text ----------------------------------------------

@pytest.mark.parametrize("value, note", [(0, "0"), (1, "1"), (-1e-6, "-1e-06"), (True, "true (a boolean)"),
                                         ("1e-6", '"1e-6"'), (math.nan, "nan (not a finite number)"),
                                         ([1e-6], "[1e-06]")])
def test_number_in_open_unit_interval(value, note):
    assert_error(edited(ROW4, "solver.rtol", value), "solver.rtol",
                 "must be a number in (0, 1); instead received " + note)


@pytest.mark.parametrize("value, note", [(0, "0"), (-1, "-1"), (4.0, "4.0 (not an integer)"),
                                         (True, "true (a boolean)"), ("4", '"4"'), (math.inf, "inf")])
def test_integer_count(value, note):
    assert_error(edited(ROW4, "particles.layout.count", value), "particles.layout.count",
                 "must be an integer from 1 to", "instead received " + note)


@pytest.mark.parametrize("path, value, expected", [
    ("matrix.n_elements", 3, "an integer from 4 to"), ("matrix.order", 7, "an integer from 1 to 6"),
    ("matrix.order", 0, "an integer from 1 to 6"), ("solver.degree", 0, "an integer from 1 to 400")])
def test_integer_ranges(path, value, expected):
    base = ROW4 if path.startswith("solver") else COMPRESSION
    assert_error(edited(base, path, value), path, expected)


@pytest.mark.parametrize("path, value, expected", [
    ("solver.method", "bem", 'one of "multipole", "dipole", "fem"; instead received "bem"'),
    ("solver.method", 3, "instead received 3"),
    ("matrix.model", "fem2d", 'one of "rod", "fem", "fem3d"'),
    ("matrix.bc", "clamped-all", 'one of "free", "clamped", "clamped-both", "sliding"'),
    ("matrix.shape", "disc", 'one of "strip", "outline"'),
    ("particles.layout.kind", "grid", 'one of "row"'),
    ("deform.method", True, "instead received true")])
def test_enums(path, value, expected):
    base = ROW4 if path.startswith(("solver", "particles")) else COMPRESSION
    assert_error(edited(base, path, value), path, expected)


def test_bool_kind():
    ctx = schema.Ctx()
    assert schema.Bool().check(True, "x.flag", ctx) is True
    for bad in (1, "true", 0.0, None):
        with pytest.raises(DesignFileError, match=r"'x\.flag': must be true or false; instead received"):
            schema.Bool().check(bad, "x.flag", ctx)


def test_name_and_description():
    assert_error(edited(ROW4, "name", 3), "name", "a name usable as a folder name")
    assert_error(edited(ROW4, "name", "../elsewhere"), "name", "no / or \\")
    assert_error(edited(ROW4, "description", ["a"]), "description", "must be a string")
    assert design_from_dict(edited(ROW4, "description", "four spheres")).name == "row4"


# -- vectors, matrices, points ----------------------------------------------------------------

@pytest.mark.parametrize("value, path, expected", [
    ([0, 0, 0], "field.direction", "a non-zero 3-vector of numbers (e.g. [1, 0, 0]); instead received "
                                   "[0, 0, 0] (a zero vector has no direction)"),
    ([1, 0], "field.direction", "instead received [1, 0] (2 components)"),
    ([], "field.direction", "instead received [] (0 components)"),
    ("x", "field.direction", 'instead received "x"'),
    ([1, "abc", 0], "field.direction[1]", 'must be a number; instead received "abc"'),
    ([1, math.nan, 0], "field.direction[1]", "instead received nan (not a finite number)"),
    ([1, True, 0], "field.direction[1]", "instead received true (a boolean)"),
    ([1, [0], 0], "field.direction[1]", "instead received [0]")])
def test_vectors(value, path, expected):
    assert_error(edited(ROW4, "field.direction", value), path, expected)


def test_layout_direction_and_center():
    assert_error(edited(ROW4, "particles.layout.direction", [0, 0, 0]), "particles.layout.direction",
                 "non-zero")
    assert_error(edited(ROW4, "particles.layout.center", [0, 0, math.inf]), "particles.layout.center[2]",
                 "inf")


def test_gradient_matrix():
    G = [[0, 0, 0], [0, 1, 0], [0, 0, -1]]
    d = design_from_dict(edited(ROW4, "field.gradient", G))
    assert not d.field.uniform
    d = design_from_dict(edited(ROW4, "field.gradient", [["0 T/m", 0, 0], [0, "1 T/m", 0], [0, 0, "-1000 mT/m"]]))
    assert np.allclose(d.field.G, G)
    assert_error(edited(ROW4, "field.gradient", [[0, 0], [0, 0]]), "field.gradient", "a 3x3 field gradient")
    assert_error(edited(ROW4, "field.gradient", [[0, 0, 0], [0, 0], [0, 0, 0]]), "field.gradient[1]",
                 "a row of 3 entries")
    assert_error(edited(ROW4, "field.gradient", [[0, 0, 0], [0, "1 T", 0], [0, 0, 0]]), "field.gradient[1][1]",
                 "field gradient", "(a magnetic flux density)")
    assert_error(edited(ROW4, "field.gradient", [[0, 1, 0], [0, 0, 0], [0, 0, 0]]), "field.gradient", "symmetric")
    assert_error(edited(ROW4, "field.gradient", [[1, 0, 0], [0, 0, 0], [0, 0, 0]]), "field.gradient", "traceless")


def test_positions_points():
    assert design_from_dict(PAIR).particles.positions.shape == (2, 3)
    assert_error(edited(PAIR, "particles.positions", []), "particles.positions", "a non-empty list of points")
    assert_error(edited(PAIR, "particles.positions", [[0, 0, 0], [396, 0]]), "particles.positions[1]",
                 "a point [x, y, z] of numbers (in particles.unit)", "(2 components)")
    assert_error(edited(PAIR, "particles.positions", [[0, 0, 0], [396, 0, "1 mm"]]), "particles.positions[1][2]",
                 'instead received "1 mm"')
    assert_error(edited(PAIR, "particles.positions", [0, 0, 0]), "particles.positions[0]", "instead received 0")


# -- gaps, sweeps, files, units ----------------------------------------------------------------

@pytest.mark.parametrize("value, ok", [("0.5 R", True), ("0.5R", True), ("R", True), ("36 um", True), (3.6e-5, True),
                                       (0, False), ("0 R", False), ("-0.5 R", False), ("nan R", False),
                                       ("abc R", False), ("3 T", False), ([0.5], False), (True, False),
                                       ("inf R", False), ("-36 um", False)])
def test_layout_gap(value, ok):
    raw = edited(ROW4, "particles.layout.gap", value)
    if ok:
        assert len(design_from_dict(raw).particles) == 4
    else:
        assert_error(raw, "particles.layout.gap", "must be a positive surface gap: a length", '"0.5 R"')


@pytest.mark.parametrize("value, ok", [("0.05 R", True), ("0 R", True), (0, True), ("5 um", True),
                                       ("-0.05 R", False), ([1], False), ("5 mT", False), (math.nan, False)])
def test_gap_floor(value, ok):
    raw = edited(COMPRESSION, "deform.gap_floor", value)
    if ok:
        design_from_dict(raw)
    else:
        assert_error(raw, "deform.gap_floor", "must be a non-negative surface gap")


@pytest.mark.parametrize("value, note", [
    ("0:250 mm:26", "(a length)"), ("0:250 mT:1", "(point count '1')"), ("0:250 mT:x", "(point count 'x')"),
    ("0:250 mT:99999999999", "(point count"), ("250:0 mT:26", "(start > stop)"), ("0:250:mT:26", '"0:250:mT:26"'),
    ("abc", "(not a number with units)"), (True, "true"), (["0:250 mT:26"], "["), ("0:inf mT:3", "(not a finite"),
    (math.nan, "nan"), (0.1, "0.1"), ("0.1", '"0.1" (a number without units)')])
def test_sweep_errors(value, note):
    assert_error(edited(COMPRESSION, "deform.field", value), "deform.field",
                 'must be a sweep "start:stop unit:count"', note)


@pytest.mark.parametrize("value", ["0:250 mT:26", "100 mT", "0 T", "-10:10 mT:3", " 0 : 0.25 T : 3 "])
def test_sweeps_accepted_parse_like_the_cli(value):
    from magflex.units import parse_sweep

    d = design_from_dict(edited(COMPRESSION, "deform.field", value))
    assert np.all(np.isfinite(parse_sweep(d.deform["field"])))


def test_csv_and_bh_table_paths(tmp_path):
    (tmp_path / "c.csv").write_text("x,y,z\n0,0,0\n396,0,0\n")
    (tmp_path / "bh.csv").write_text("H,B\n0,0\n1000,1.0\n100000,2.0\n")
    raw = {"particles": {"csv": "c.csv", "unit": "um", "material": {"bh_table": "bh.csv"}},
           "field": {"B": "100 mT"}}
    assert len(design_from_dict(raw, base=tmp_path).particles) == 2
    assert_error(edited(raw, "particles.csv", "none.csv"), "particles.csv", "an existing", "no such file",
                 base=tmp_path)
    assert_error(edited(raw, "particles.csv", 3), "particles.csv", "instead received 3", base=tmp_path)
    assert_error(edited(raw, "particles.material", {"bh_table": "none.csv"}), "particles.material.bh_table",
                 "no such file", base=tmp_path)


@pytest.mark.parametrize("value, note", [("abc", "(not a number with units)"), ("T", "(a magnetic flux density)"),
                                         (3, "instead received 3"), ("-1 mm", '"-1 mm"')])
def test_unit_names(value, note):
    assert_error(edited(PAIR, "particles.unit", value), "particles.unit", "the name of a length unit", note)


# -- materials ----------------------------------------------------------------------------

@pytest.mark.parametrize("material", ["iron", "iron-linear", {"mu_r": 1000}, {"chi0": 1000, "Ms": "1.71 MA/m"},
                                      {"preset": "iron"}, {"mu_r": 1, "density": "7.8 g/cm^3"}])
def test_particle_materials_accepted(material):
    design_from_dict(edited(ROW4, "particles.material", material))


@pytest.mark.parametrize("material, path, expected", [
    ("steel", "particles.material", '"steel" (an unknown preset)'),
    ({"mu": 1000}, "particles.material", "(a table with keys ['mu'])"),
    ({}, "particles.material", "(a table with keys [])"),
    ({"mu_r": 1000, "chi0": 5}, "particles.material", "{ mu_r }, { chi0, Ms }, { bh_table }, { preset }"),
    ({"mu_r": 0.5}, "particles.material.mu_r", "a number >= 1"),
    ({"mu_r": "1000"}, "particles.material.mu_r", 'instead received "1000"'),
    ({"chi0": 1000}, "particles.material.Ms", "missing (the material form { chi0, Ms } needs it)"),
    ({"chi0": 1000, "Ms": "1.71 T"}, "particles.material.Ms", ("magnetization", "(a magnetic flux density)")),
    ({"chi0": -1, "Ms": "1.71 MA/m"}, "particles.material.chi0", "a positive number"),
    ({"preset": "gold"}, "particles.material.preset", 'one of "iron", "iron-linear"'),
    ({"mu_r": 1000, "density": -1}, "particles.material.density", "a positive density"),
    (1000, "particles.material", "instead received 1000"),
    (True, "particles.material", "instead received true")])
def test_particle_material_errors(material, path, expected):
    expected = (expected,) if isinstance(expected, str) else expected
    assert_error(edited(ROW4, "particles.material", material), path, *expected)


def test_existing_material_message_still_lists_the_keys():
    # tests/test_inputs.py matches r"'particles\.material'.*\['mu'\]"
    e = error_of(edited(ROW4, "particles.material", {"mu": 1000}))
    assert re.search(r"'particles\.material'.*\['mu'\]", str(e))


@pytest.mark.parametrize("material, path, expected", [
    ({"C10": "1 kPa"}, "matrix.material.C01", "missing (the material form { C10, C01, nu, density } needs it)"),
    ({"C10": "1 kPa", "C01": "-2 kPa"}, "matrix.material", ("C10 + C01 > 0", "(C10 + C01 = -1000 Pa)")),
    ({"C10": "1 kPa", "C01": 0, "nu": 0.5}, "matrix.material.nu", "a number in [0, 0.5)"),
    ({"C10": "1 kPa", "C01": 0, "nu": -0.1}, "matrix.material.nu", "a number in [0, 0.5)"),
    ({"C10": "1 mm", "C01": 0}, "matrix.material.C10", ("must be a pressure", "(a length)")),
    ({"C10": "1 kPa", "C01": 0, "density": "1 kPa"}, "matrix.material.density", "a positive density"),
    ({"mu": ["2 kPa"], "alpha": [2, 4]}, "matrix.material.alpha", ("as long as matrix.material.mu (1 term)",
                                                                   "(2 terms)")),
    ({"mu": [], "alpha": []}, "matrix.material.mu", "(an empty list)"),
    ({"mu": ["2 kPa"], "alpha": [0]}, "matrix.material.alpha[0]", "a non-zero number"),
    ({"mu": ["2 T"], "alpha": [2]}, "matrix.material.mu[0]", ("pressure", "(a magnetic flux density)")),
    ({"mu": ["2 kPa"]}, "matrix.material.alpha", "missing"),
    ({"nu": 0.49}, "matrix.material", "(a table with keys ['nu'])"),
    ({"C10": "1 kPa", "C01": 0, "mu": ["1 kPa"]}, "matrix.material", "{ C10, C01, nu, density }, { mu, alpha, nu, density }"),
    ("rubber", "matrix.material", 'a preset name ("silicone'),
    (0.5, "matrix.material", "instead received 0.5")])
def test_matrix_material_errors(material, path, expected):
    expected = (expected,) if isinstance(expected, str) else expected
    assert_error(edited(COMPRESSION, "matrix.material", material), path, *expected)


def test_ogden_form_passes_the_schema():
    # the coming Ogden law: the schema accepts it (the material module builds it once it exists)
    raw = edited(COMPRESSION, "matrix.material", {"mu": ["2.0 kPa", "-0.1 kPa"], "alpha": [2, -4],
                                                  "nu": 0.49, "density": "1030 kg/m^3"})
    schema.check_raw(raw)


def test_matrix_presets_follow_the_registry(monkeypatch):
    from magflex.design import materials

    raw = edited(COMPRESSION, "matrix.material", "silicone-stable")
    if "silicone-stable" not in materials.MATRIX_PRESETS:
        assert_error(raw, "matrix.material", '"silicone-stable" (an unknown preset)')
        monkeypatch.setitem(materials.MATRIX_PRESETS, "silicone-stable", materials.MATRIX_PRESETS["silicone"])
    schema.check_raw(raw)
    design_from_dict(raw)


# -- tables and their rules --------------------------------------------------------------------

@pytest.mark.parametrize("path", ["colour", "particles.colour", "particles.layout.colour", "field.colour",
                                  "solver.colour", "matrix.colour", "deform.colour"])
def test_unknown_keys_name_their_path(path):
    assert_error(edited(COMPRESSION, path, "red"), path, "unknown key; expected one of [")


@pytest.mark.parametrize("section", ["particles", "field", "solver", "matrix", "deform", "particles.layout"])
def test_sections_must_be_tables(section):
    assert_error(edited(COMPRESSION, section, "100 mT"), section, 'must be a table', 'instead received "100 mT"')


def test_missing_sections_and_keys():
    assert_error(edited(ROW4, "particles", delete=True), "particles", "missing table [particles]")
    assert_error(edited(ROW4, "field", delete=True), "field", "missing table [field]")
    assert_error(edited(ROW4, "particles.layout.count", delete=True), "particles.layout.count", "missing")
    assert_error(edited(ROW4, "field.B", delete=True), "field.B", "missing: give the applied field as B")
    assert_error(edited(COMPRESSION, "matrix.thickness", delete=True), "matrix.thickness",
                 "missing (a strip needs length, width and thickness)")
    with pytest.raises(DesignFileError, match="'<file>'"):
        schema.check_raw([1, 2])


def test_particle_sources():
    both = edited(ROW4, "particles.positions", [[0, 0, 0]])
    assert_error(both, "particles", "give exactly one of positions, layout or csv; found ['positions', 'layout']")
    assert_error(edited(ROW4, "particles.layout", delete=True), "particles", "found none")
    assert_error(edited(ROW4, "particles.radius", ["180 um"] * 4), "particles.radius", "one length with a layout")
    d = design_from_dict(edited(PAIR, "particles.radius", ["180 um", "0.1 mm"]))
    assert np.allclose(d.particles.radii, [1.8e-4, 1e-4])
    assert_error(edited(PAIR, "particles.radius", ["180 um"]), "particles.radius", "one length or 2 lengths",
                 "(1 values)")
    assert_error(edited(PAIR, "particles.radius", ["180 um", -1]), "particles.radius[1]", "a positive length")


def test_field_rules():
    assert_error(edited(ROW4, "field.H", "80 kA/m"), "field.H", "give B or H, not both")
    assert_error(edited(ROW4, "field.origin", [0, 0, 0]), "field.origin", "only meaningful with a gradient")
    g = edited(ROW4, "field.gradient", [[0, 0, 0], [0, 1, 0], [0, 0, -1]])
    assert_error(edited(g, "field.H", "1 A/m"), "field.H", "with a gradient give B, not H")
    assert design_from_dict(edited(g, "field.origin", [1e-3, 0, 0])).field.origin[0] == 1e-3


@pytest.mark.parametrize("method, key, value, ok", [
    ("multipole", "rtol", 1e-8, True), ("multipole", "degree", 10, True), ("multipole", "max_degree", 50, True),
    ("dipole", "rtol", 1e-8, True), ("fem", "order", 2, True), ("fem", "maxh", "40 um", True),
    ("fem", "rtol", 1e-8, True), ("dipole", "degree", 10, False), ("multipole", "order", 2, False),
    ("fem", "degree", 4, False)])
def test_solver_options_belong_to_the_method(method, key, value, ok):
    raw = {"particles": ROW4["particles"], "field": ROW4["field"], "solver": {"method": method, key: value}}
    if ok:
        design_from_dict(raw)
    else:
        assert_error(raw, f"solver.{key}", "is an option of method", f"solver.method is '{method}'")


def test_matrix_rules():
    outline = edited(COMPRESSION, "matrix.shape", "outline")
    assert_error(outline, "matrix.outline", 'missing (shape = "outline" needs outline and thickness)')
    poly = [[-1.5, -0.3], [1.5, -0.3], [1.5, 0.3], [-1.5, 0.3]]
    outline = edited(edited(outline, "matrix.outline", poly), "matrix.unit", "mm")
    assert_error(outline, "matrix.model", 'model "rod" needs shape = "strip"')
    d = design_from_dict(edited(outline, "matrix.model", "fem"))
    assert np.allclose(d.matrix["outline"][1], [1.5e-3, -0.3e-3])
    assert_error(edited(outline, "matrix.outline", poly[:2]), "matrix.outline", "at least 3 points")
    assert_error(edited(outline, "matrix.outline", [[0, 0, 0]] * 3), "matrix.outline[0]", "(3 components)")
    assert_error(edited(edited(COMPRESSION, "matrix.model", "fem3d"), "matrix.order", 1), "matrix.order",
                 'at least 2 with model "fem3d"')
    design_from_dict(edited(edited(COMPRESSION, "matrix.model", "fem"), "matrix.order", 1))


# -- cross-field checks on the built design ---------------------------------------------------

def test_particles_inside_the_strip():
    msg = assert_error(edited(COMPRESSION, "particles.layout.center", [-1, 0, 0]), "particles.layout",
                       "particle 0 at (-1.81 mm, 0 mm, 0 mm)", "is not inside the strip",
                       "|x| + R = 1.99 mm > matrix.length/2 = 1.5 mm")
    assert "particles.radius" in msg
    assert_error(edited(COMPRESSION, "particles.layout.center", [0, 0.2, 0]), "particles.layout",
                 "|y| + R = 0.38 mm > matrix.width/2 = 0.3 mm")
    assert_error(edited(COMPRESSION, "matrix.thickness", "0.3 mm"), "particles.layout",
                 "|z| + R = 0.18 mm > matrix.thickness/2 = 0.15 mm")
    msg = assert_error(edited(COMPRESSION, "particles.radius", "100 mm"), "particles.layout", "not inside")
    assert "particles.radius = 100 mm" in msg


def test_clearance_and_gaps_of_the_fem_mesh():
    # 0.37 mm thick: the spheres (R = 0.18 mm) are 0.005 mm = 0.028 R from the faces
    assert_error(edited(COMPRESSION, "matrix.thickness", "0.37 mm"), "particles.layout", "0.0278 R",
                 "needs at least 0.05 R")
    design_from_dict(edited(COMPRESSION, "matrix.thickness", "0.38 mm"))   # 0.056 R
    assert_error(edited(COMPRESSION, "particles.layout.gap", "0.02 R"), "particles.layout.gap",
                 "surface gap of 0.0036 mm (0.02 R)", "needs at least 0.05 R")
    design_from_dict(edited(ROW4, "particles.layout.gap", "0.02 R"))       # no [matrix]: forces only
    pos = edited(PAIR, "particles.positions", [[0, 0, 0], [370, 0, 0]])    # gap 10 um = 0.056 R
    mat = {"length": "2 mm", "width": "0.6 mm", "thickness": "0.5 mm"}
    design_from_dict(edited(edited(pos, "particles.positions", [[-185, 0, 0], [185, 0, 0]]), "matrix", mat))
    assert_error(edited(edited(pos, "particles.positions", [[-182, 0, 0], [182, 0, 0]]), "matrix", mat),
                 "particles.positions[1]", "particles 0 and 1 have a surface gap")


def test_mesh_estimate_matches_the_compression_calibration():
    d = load_design(EXAMPLES / "compression.toml")
    m = d.matrix
    est = schema.estimate_3d_unknowns(m["length"], m["width"], m["thickness"], d.particles.radii)
    assert est["unknowns"] == pytest.approx(19965, rel=0.1)    # measured: FEMMechanics dim=3 ndof
    assert est["maxh"] == pytest.approx(2.5e-4) and est["h_particle"] == pytest.approx(9e-5)
    order3 = schema.estimate_3d_unknowns(m["length"], m["width"], m["thickness"], d.particles.radii, order=3)
    assert order3["unknowns"] == pytest.approx(65150, rel=0.1)


def test_huge_strip_refused_at_load_naming_the_dimension():
    t = time.perf_counter()
    msg = assert_error(edited(COMPRESSION, "matrix.width", "100 mm"), "matrix.width",
                       "the rod model calibrates with a linear 3D FEM of the whole strip",
                       "unknowns (matrix.width = 100 mm is 400 elements", "more than the 200,000 allowed",
                       'matrix.model = "fem"')
    assert time.perf_counter() - t < 1.0
    assert re.search(r"about 2\d\d,\d{3} unknowns", msg)
    assert_error(edited(COMPRESSION, "matrix.length", "1 m"), "matrix.length", "unknowns")
    thick = edited(edited(COMPRESSION, "matrix.thickness", "50 mm"), "matrix.width", "50 mm")
    assert_error(thick, "matrix.width", "unknowns")
    fem2d = edited(edited(COMPRESSION, "matrix.width", "100 mm"), "matrix.model", "fem")
    design_from_dict(fem2d)                 # a 2D mesh: no 3D guard


def test_fem3d_guard_uses_the_files_maxh_and_order():
    f3 = edited(COMPRESSION, "matrix.model", "fem3d")
    design_from_dict(f3)
    msg = assert_error(edited(f3, "matrix.maxh", "20 um"), "matrix.length", 'model "fem3d"',
                       "a coarser matrix.maxh (now 0.02 mm)")
    assert "lower matrix.order" in msg
    assert_error(edited(edited(f3, "matrix.order", 6), "matrix.width", "10 mm"), "matrix.width", "unknowns")
    assert_error(edited(f3, "matrix.order", 6), "particles.layout", "4 particles, each meshed at 0.09 mm")
    design_from_dict(edited(edited(f3, "matrix.width", "3 mm"), "matrix.maxh", "0.5 mm"))


def test_many_particles_name_the_particles():
    raw = edited(edited(COMPRESSION, "particles.layout.count", 60), "matrix.length", "40 mm")
    assert_error(raw, "particles.layout", "60 particles, each meshed at 0.09 mm")


def test_estimate_against_real_meshes():
    pytest.importorskip("ngsolve")
    from magflex.mechanics.fem import FEMMechanics, Strip

    for width in ("0.6 mm", "5 mm"):
        d = design_from_dict(edited(COMPRESSION, "matrix.width", width))
        m = d.matrix
        fem = FEMMechanics(Strip(m["length"], m["width"], m["thickness"]), d.particles, dim=3, bc="clamped")
        est = schema.estimate_3d_unknowns(m["length"], m["width"], m["thickness"], d.particles.radii)
        assert est["maxh"] == pytest.approx(fem.maxh) and est["h_particle"] == pytest.approx(fem.h_particle)
        assert est["unknowns"] == pytest.approx(fem.fes.ndof, rel=0.25)


def test_show_writes_values_as_toml():
    assert schema.show(True) == "true"
    assert schema.show("a\"b") == '"a\\"b"'
    assert schema.show([1, 2.5, math.nan, -math.inf]) == "[1, 2.5, nan, -inf]"
    assert schema.show({"a": 1, "b": [True]}) == "{ a = 1, b = [true] }"
    assert schema.show(list(range(100))).endswith(", ...]")
