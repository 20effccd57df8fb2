"""Bad input gets a clear error naming the input, never a wrong answer."""
import numpy as np
import pytest

import magflex as mf
from magflex.design.designfile import design_from_dict, load_design

from conftest import R


def test_overlapping_particles_name_the_pair():
    with pytest.raises(mf.OverlapError, match=r"particles 0 and 2 overlap.*gap -"):
        mf.Particles([[0, 0, 0], [1, 0, 0], [300e-6, 0, 0]], radius=R)


def test_touching_particles_rejected():
    with pytest.raises(mf.OverlapError, match="touch"):
        mf.Particles([[0, 0, 0], [2 * R, 0, 0]], radius=R)


def test_overlap_detected_for_large_sets():
    pos = np.stack([np.arange(3000) * 3 * R, np.zeros(3000), np.zeros(3000)], 1)
    pos[2500, 0] = pos[2499, 0] + 1.5 * R
    with pytest.raises(mf.OverlapError, match="2499 and 2500"):
        mf.Particles(pos, radius=R)


@pytest.mark.parametrize("radius", [0.0, -1e-6, "-3 um"])
def test_nonpositive_radius(radius):
    with pytest.raises(ValueError, match="radius must be a positive length"):
        mf.Particles([[0, 0, 0]], radius=radius)


def test_mu_below_one():
    with pytest.raises(ValueError, match=r"mu_r must be .*>= 1"):
        mf.LinearMaterial(0.5)


def test_nan_position():
    with pytest.raises(ValueError, match="positions must be finite"):
        mf.Particles([[0, np.nan, 0]], radius=R)


def test_wrong_dimension_for_field():
    with pytest.raises(ValueError, match=r"Input B must have dimension of magnetic flux density.*100 mm"):
        mf.UniformField("100 mm")


def test_unparseable_quantity():
    with pytest.raises(ValueError, match="Input B must be a quantity"):
        mf.UniformField("a lot of tesla")


def test_zero_direction():
    with pytest.raises(ValueError, match="direction must be a non-zero 3-vector"):
        mf.UniformField("100 mT", direction=[0, 0, 0])


def test_unknown_preset():
    with pytest.raises(ValueError, match=r"a preset name \(iron, iron-linear\).*unobtainium"):
        mf.Particles([[0, 0, 0]], radius=R, material="unobtainium")


def test_unknown_method_and_option():
    p = mf.Particles([[0, 0, 0]], radius=R)
    with pytest.raises(ValueError, match="method must be one of multipole, dipole, fem"):
        mf.solve_magnetics(p, "100 mT", method="bem")
    with pytest.raises(ValueError, match=r"options \['tolerance'\] are not understood"):
        mf.solve_magnetics(p, "100 mT", tolerance=1e-3)


def test_gradient_must_be_physical():
    with pytest.raises(ValueError, match="traceless"):
        mf.GradientField("10 mT", gradient=np.eye(3))
    with pytest.raises(ValueError, match="symmetric"):
        mf.GradientField("10 mT", gradient=[[0, 1, 0], [0, 0, 0], [0, 0, 0]])


def test_bh_table_must_be_monotone():
    with pytest.raises(ValueError, match="strictly increasing"):
        mf.BHTable([0, 100, 50], [0, 0.5, 0.6])


BASE = {"particles": {"radius": "180 um", "material": {"mu_r": 1000}, "unit": "um",
                      "positions": [[0, 0, 0], [396, 0, 0]]},
        "field": {"B": "100 mT", "direction": [1, 0, 0]}}


def _with(section, key, value):
    import copy

    d = copy.deepcopy(BASE)
    d[section][key] = value
    return d


def test_design_unknown_key_has_path():
    with pytest.raises(mf.DesignFileError, match=r"'particles\.colour': unknown key"):
        design_from_dict(_with("particles", "colour", "red"))


def test_design_unknown_material_key_has_path():
    with pytest.raises(mf.DesignFileError, match=r"'particles\.material'.*\['mu'\]"):
        design_from_dict(_with("particles", "material", {"mu": 1000}))


def test_design_wrong_unit_has_path():
    with pytest.raises(mf.DesignFileError, match=r"'field\.B'.*100 mm"):
        design_from_dict(_with("field", "B", "100 mm"))


def test_design_gap_multiple_of_R(tmp_path):
    f = tmp_path / "d.toml"
    f.write_text('[particles]\nradius = "180 um"\nlayout = { kind = "row", count = 4, gap = "0.5 R" }\n'
                 '[field]\nB = "100 mT"\n')
    d = load_design(f)
    x = np.sort(d.particles.positions[:, 0])
    assert np.allclose(np.diff(x), 2.5 * R)   # centre spacing 2R + 0.5R
    assert np.isclose(d.field.B0, 0.1)


def test_design_positions_in_um_and_csv(tmp_path):
    d = design_from_dict(BASE)
    assert np.allclose(d.particles.positions[1], [396e-6, 0, 0])
    (tmp_path / "c.csv").write_text("x,y,z\n0,0,0\n396,0,0\n")
    d2 = design_from_dict({"particles": {"csv": "c.csv", "unit": "um"}, "field": BASE["field"]},
                          base=tmp_path)
    assert np.allclose(d2.particles.positions, d.particles.positions)


def test_units_accepted_everywhere():
    p = mf.Particles.row(2, gap="36 um", radius="0.18 mm")
    assert np.isclose(p.min_gap(), 36e-6)
    f = mf.UniformField(H="79.577 kA/m")
    assert np.isclose(f.B0, 0.1, rtol=1e-5)
    assert np.isclose(mf.FrohlichKennelly(1000, mf.to_si("1.71 MA/m", "magnetization")).Ms, 1.71e6)
