"""`magflex deform` and `magflex fit`: outputs, JSON keys, resume, bad input."""
import json
from pathlib import Path

import numpy as np
import pytest

from magflex.cli import main
from magflex.design.materials import MATRIX_PRESETS
from magflex.mechanics import fit

EXAMPLES = Path(__file__).resolve().parents[1] / "src" / "magflex" / "examples"


def test_deform_json_steps_and_files(tmp_path, capsys):
    rc = main(["deform", str(EXAMPLES / "compression.toml"), "--field", "0:100 mT:3",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    steps = out["steps"]
    assert out["converged"] and out["status"] == "converged"
    assert [round(s["B"], 6) for s in steps] == [0.0, 0.05, 0.1]
    for k in ("B", "length_change", "bending_angle", "particle_positions", "converged", "stable", "events"):
        assert k in steps[0]
    assert steps[0]["length_change"] == pytest.approx(0.0, abs=1e-15)   # zero field: no deformation
    assert steps[2]["length_change"] < steps[1]["length_change"] < 0     # attraction compresses
    assert abs(steps[2]["bending_angle"]) < 1e-6                        # symmetric row: no bending
    folder = tmp_path / "compression"
    for f in ("run.json", "journal.jsonl", "calibration.json", "steps.json", "steps.csv", "deformation.png"):
        assert (folder / f).stat().st_size > 0
    vtu = sorted(folder.glob("deformed_*.vtu"))
    assert len(vtu) == 3
    import meshio

    m = meshio.read(vtu[-1])      # a valid VTU: the strip's quads with the displacement field
    assert m.cells[0].type == "quad" and m.point_data["displacement_m"].shape == (m.points.shape[0], 3)
    assert json.loads((folder / "run.json").read_text())["complete"] is True


def test_deform_rejects_a_bad_sweep(capsys):
    assert main(["deform", str(EXAMPLES / "compression.toml"), "--field", "0:100 mm:3"]) == 2
    assert "field sweep" in capsys.readouterr().err


def test_deform_needs_a_matrix(capsys):
    assert main(["deform", str(EXAMPLES / "pair.toml"), "--field", "0:10 mT:2"]) == 2
    assert "[matrix]" in capsys.readouterr().err


def test_fit_mooney_rivlin_recovers_paper_constants(tmp_path, capsys):
    mr = MATRIX_PRESETS["silicone"]()
    lam = np.linspace(1.0, 1.9, 12)
    P = mr.uniaxial_nominal_stress(lam)
    f = tmp_path / "tensile.csv"
    f.write_text("strain,stress_MPa\n" + "\n".join(f"{l - 1:.6f},{p / 1e6:.9f}" for l, p in zip(lam, P)))
    assert main(["fit", "mooney-rivlin", str(f), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    # exact data: least squares recovers the constants to the CSV's 9 printed digits
    assert r["C10_Pa"] == pytest.approx(30800, rel=1e-5)
    assert r["C01_Pa"] == pytest.approx(-20100, rel=1e-5)
    assert r["G_Pa"] == pytest.approx(21400, rel=1e-4)        # 2 (C10 + C01), not the paper's 0.0107 MPa
    # uniaxial compression loses monotonicity at the root of C10 l^4 + 2 C10 l + 3 C01 = 0
    l_c, c10, c01 = r["stable_stretch_min"], r["C10_Pa"], r["C01_Pa"]
    assert c10 * l_c ** 4 + 2 * c10 * l_c + 3 * c01 == pytest.approx(0, abs=1e-9 * c10)
    assert l_c == pytest.approx(0.787, abs=1e-3)
    assert r["zero_stress_stretch"] == pytest.approx(20100 / 30800, rel=1e-5)


def test_fit_bh_recovers_saturation_law(tmp_path, capsys):
    from magflex.design.materials import FrohlichKennelly
    from magflex.units import MU0

    m = FrohlichKennelly(800.0, 1.6e6)
    H = np.geomspace(10, 5e6, 40)
    f = tmp_path / "bh.csv"
    f.write_text("H,B\n" + "\n".join(f"{h:.9g},{b:.12g}" for h, b in zip(H, m.B(H))))
    assert main(["fit", "bh", str(f), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["chi0"] == pytest.approx(800, rel=1e-4) and r["Ms_A_per_m"] == pytest.approx(1.6e6, rel=1e-5)


def test_fig3b_curve_matches_closed_form_and_marks_stable_range(tmp_path):
    from magflex.figures.deformation import fig3b

    s = fig3b(tmp_path)
    import csv
    rows = list(csv.DictReader((tmp_path / "fig03b_mooney_rivlin.csv").open()))
    lam = np.array([float(r["stretch"]) for r in rows])
    P = np.array([float(r["nominal_stress_Pa"]) for r in rows])
    assert np.allclose(P, 2 * (lam - lam ** -2) * (30800 - 20100 / lam), rtol=1e-12)
    assert s["G_Pa"] == pytest.approx(21400)
    stable = np.array([r["stable"] == "True" for r in rows])
    assert not stable[lam < 0.78].any() and stable[lam > 0.8].all()
    assert (tmp_path / "fig03b_mooney_rivlin.png").stat().st_size > 10_000


def test_deform_with_the_fem_matrix(tmp_path, capsys):
    rc = main(["deform", str(EXAMPLES / "compression.toml"), "--model", "fem", "--field", "0:60 mT:3",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)["steps"]
    assert s[0]["length_change"] == pytest.approx(0.0, abs=1e-15)
    # small fields: forces ~ B^2 on a nearly fixed geometry and a nearly linear matrix, so the
    # length change quadruples from 30 to 60 mT (strains ~1%: a few % of nonlinearity)
    assert s[2]["length_change"] / s[1]["length_change"] == pytest.approx(4.0, rel=0.05)
    assert s[2]["length_change"] < 0 and abs(s[2]["bending_angle"]) < 1e-2
    vtu = sorted((tmp_path / "compression").glob("deformed_*.vtu"))
    assert vtu and b"UnstructuredGrid" in vtu[-1].read_bytes()[:400]


def test_every_figure_variant_is_a_valid_design():
    # the figure command sweeps variants of the example designs; each must build (a
    # narrower strip once cut the particles of the compressive-bending row).  The rod's
    # geometry checks run before its 3D-FEM calibration, which is skipped here
    # (local_compliance "none": ~2 min of FEM for nothing this test checks)
    from magflex.figures.deformation import EXAMPLES, SPECS, _variant
    from magflex.mechanics.rod import RodModel

    n = 0
    for fig, name, *_, variants in SPECS:
        for key, val in variants:
            d = _variant(EXAMPLES / f"{name}.toml", **{key: val})
            m = d.matrix
            rod = RodModel(d.particles, m["length"], m["width"], m["thickness"], m["material"],
                           bc=m.get("bc", "clamped"), local_compliance="none")
            n += rod.n > 0
    assert n >= 6


def test_deform_direction_overrides_the_designs_field(tmp_path, capsys):
    # the bending example's row along x in a field along x: compression, no bending
    rc = main(["deform", str(EXAMPLES / "bending.toml"), "--field", "0:40 mT:3", "--direction", "1,0,0",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)["steps"]
    assert abs(s[-1]["bending_angle"]) < 1e-6 and s[-1]["length_change"] < 0
    rc = main(["deform", str(EXAMPLES / "bending.toml"), "--field", "0:40 mT:3", "--out", str(tmp_path),
               "--json"])
    s45 = json.loads(capsys.readouterr().out)["steps"]
    assert rc == 0 and s45[-1]["bending_angle"] > 1.0          # at 45 deg it bends
