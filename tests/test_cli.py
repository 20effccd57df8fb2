"""The `magflex` command: JSON keys and units, figure files, exit codes."""
import json
from pathlib import Path

import numpy as np

from magflex.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_forces_json_has_required_keys(capsys):
    assert main(["forces", str(EXAMPLES / "pair.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("forces", "moments", "torque", "method", "converged"):
        assert k in out
    F = np.array(out["forces"])
    assert F.shape == (2, 3) and out["units"]["forces"] == "N"
    # equal and opposite, attractive along the field (sphere 1 at +x is pulled to -x)
    assert np.allclose(F[0], -F[1]) and F[1, 0] < 0


def test_forces_field_override_changes_sign_of_axial_force(capsys):
    # field perpendicular to the pair: repulsion
    assert main(["forces", str(EXAMPLES / "pair.toml"), "--direction", "0,1,0", "--json"]) == 0
    F = np.array(json.loads(capsys.readouterr().out)["forces"])
    assert F[1, 0] > 0


def test_bad_design_is_a_clear_error_exit_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('[particles]\nradius = "180 um"\npositions = [[0,0,0]]\n[field]\nB = "100 mm"\n')
    assert main(["forces", str(f)]) == 2
    err = capsys.readouterr().err
    assert "field" in err and "100 mm" in err


def test_figures_magnetics_writes_csv_png_json(tmp_path):
    assert main(["figures", "magnetics", "--out", str(tmp_path), "--points", "3"]) == 0
    for name in ("fig09_force_vs_gap", "fig10_force_vs_field", "fig11_torque_vs_angle_gap",
                 "fig12_torque_vs_angle_field"):
        assert (tmp_path / f"{name}.csv").stat().st_size > 100
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    s = json.loads((tmp_path / "magnetics_summary.json").read_text())
    assert all(v["all_converged"] for k, v in s["summary"].items() if k.startswith("fig"))
    f = s["summary"]["findings"]
    assert f["fig9_force_decreases_with_gap"] and f["fig9_F4_over_F3_at_0.2R"] > 1
