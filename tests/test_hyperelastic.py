"""Matrix laws: the paper's Mooney-Rivlin fit, the stable Ogden preset, the Ogden fit, and the
same laws through the FEM's energy code (homogeneous uniaxial test: exact solution)."""
import json

import numpy as np
import pytest

import magflex as mf
from magflex.cli import main
from magflex.design.hyperelastic import SILICONE_STABLE_MU, MooneyRivlin, Ogden, matrix_material
from magflex.mechanics.fit import fit_ogden

PAPER = MooneyRivlin(30800.0, -20100.0)
TENSILE = np.linspace(1.0, 2.0, 401)[1:]        # the paper's tensile range: strain 0-100%


def test_ogden_uniaxial_closed_forms():
    law = Ogden(mu=(1000.0, 500.0), alpha=(2.0, 4.0))
    lam = np.linspace(0.3, 3.0, 40)
    P = 1000 * (lam - lam ** -2) + 500 * (lam ** 3 - lam ** -3)      # sum mu (l^(a-1) - l^(-a/2-1))
    np.testing.assert_allclose(law.uniaxial_nominal_stress(lam), P, rtol=1e-13)
    # P = dW/dl and P' = dP/dl (central differences of the closed forms)
    h = 1e-6
    np.testing.assert_allclose((law.uniaxial_energy(lam + h) - law.uniaxial_energy(lam - h)) / (2 * h),
                               P, rtol=1e-7)
    np.testing.assert_allclose((law.uniaxial_nominal_stress(lam + h) - law.uniaxial_nominal_stress(lam - h))
                               / (2 * h), law.uniaxial_tangent(lam), rtol=1e-7)
    assert law.G == pytest.approx(0.5 * (1000 * 2 + 500 * 4), rel=1e-15)
    assert law.uniaxial_energy(1.0) == 0.0 and law.uniaxial_nominal_stress(1.0) == 0.0


def test_silicone_stable_is_stable_for_every_stretch_and_has_the_papers_G():
    law = matrix_material("silicone-stable")
    assert isinstance(law, Ogden) and law.even
    assert law.G == pytest.approx(PAPER.G, rel=1e-6)           # 0.0214 MPa: identical small strain
    assert law.stable_range() == (None, None)
    assert law.zero_stress_stretch is None
    lam = np.geomspace(0.05, 20, 2000)
    assert np.all(law.uniaxial_tangent(lam) > 0)
    # the paper's law is stable only above 0.787 and its stress returns to zero at 0.653
    lo, hi = PAPER.stable_range()
    assert lo == pytest.approx(0.787, abs=1e-3) and hi is None
    assert PAPER.zero_stress_stretch == pytest.approx(20100 / 30800, rel=1e-12)


def test_silicone_stable_is_the_fit_of_the_papers_curve_and_agrees_within_the_stated_tolerance():
    P = PAPER.uniaxial_nominal_stress(TENSILE)
    r = fit_ogden(TENSILE, P, alpha=(2, 4), G=PAPER.G)
    assert r.converged
    np.testing.assert_allclose(r.mu, SILICONE_STABLE_MU, rtol=2e-6)      # the preset is this fit
    law = matrix_material("silicone-stable")
    rel = np.abs(law.uniaxial_nominal_stress(TENSILE) / P - 1)
    # README: within 16% of the paper's stress over 0-100% strain (10.7% rms), at most 9.9%
    # of the largest stress; the two agree exactly as strain -> 0 (same G)
    assert 0.155 < rel.max() < 0.16 and 0.105 < np.sqrt(np.mean(rel ** 2)) < 0.108
    assert 0.098 < np.abs(law.uniaxial_nominal_stress(TENSILE) - P).max() / P.max() < 0.100
    assert rel[0] < 0.01
    # in compression the stable law is the stiffer one: +22% at 10% compression
    assert law.uniaxial_nominal_stress(0.9) / PAPER.uniaxial_nominal_stress(0.9) == pytest.approx(1.219, abs=0.002)


def test_ogden_fit_recovers_exact_ogden_data_and_refuses_unstable_constraints():
    true = Ogden(mu=(3000.0, 700.0), alpha=(2.0, 6.0))
    lam = np.linspace(0.7, 1.8, 30)
    r = fit_ogden(lam, true.uniaxial_nominal_stress(lam), alpha=(2, 6))
    np.testing.assert_allclose(r.mu, true.mu, rtol=1e-9)
    assert r.G == pytest.approx(true.G, rel=1e-9) and r.max_rel_error < 1e-9
    # a fixed G the data cannot give with positive moduli: not converged, said why
    bad = fit_ogden(lam, true.uniaxial_nominal_stress(lam), alpha=(2, 6), G=100.0)
    assert not bad.converged and "negative modulus" in bad.message


def test_fit_ogden_command(tmp_path, capsys):
    f = tmp_path / "tensile.csv"
    f.write_text("strain,stress_kPa\n" + "\n".join(
        f"{l - 1:.8f},{p / 1e3:.10f}" for l, p in zip(TENSILE, PAPER.uniaxial_nominal_stress(TENSILE))))
    assert main(["fit", "ogden", str(f), "--shear-modulus", "21.4 kPa", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["converged"] and r["law"] == "ogden" and r["alpha"] == [2.0, 4.0]
    np.testing.assert_allclose(r["mu_Pa"], SILICONE_STABLE_MU, rtol=1e-5)
    assert r["G_Pa"] == pytest.approx(21400, rel=1e-9)


@pytest.mark.parametrize("bad, match", [
    (dict(mu=(1000.0,), alpha=(-2.0,)), "mu \\* alpha > 0"),
    (dict(mu=(1000.0, 2.0), alpha=(2.0,)), "same length"),
    (dict(mu=(1000.0,), alpha=(0.0,)), "non-zero alpha"),
])
def test_ogden_rejects_unstable_or_malformed_terms(bad, match):
    with pytest.raises(mf.MagflexInputError, match=match):
        Ogden(**bad)


def test_ogden_from_a_table_with_units_and_the_fem_needs_even_exponents():
    law = matrix_material({"mu": ["2 kPa", 9680.0], "alpha": [2, 4], "density": "1.03 g/cm^3"})
    assert law.mu == (2000.0, 9680.0) and law.density == pytest.approx(1030.0)
    from magflex.mechanics.fem.laws import law_constants

    with pytest.raises(mf.MagflexInputError, match="even integers"):
        law_constants(Ogden(mu=(1000.0,), alpha=(3.0,)))


@pytest.mark.parametrize("dim, variant", [(3, "mixed"), (2, "incompressible")])
def test_fem_energy_code_reproduces_the_ogden_uniaxial_stress(dim, variant):
    from magflex.validation.mechanics import uniaxial_test

    lam = np.array([0.6, 0.85, 1.2, 1.8])
    law = matrix_material("silicone-stable")
    near = Ogden(mu=law.mu, alpha=law.alpha, nu=0.4999)      # nearly incompressible
    mat = near if dim == 3 else law
    P, _ = uniaxial_test(lam, mat, dim=dim, variant=variant)
    # incompressible closed form; nu = 0.4999 leaves a compressibility error ~1e-4
    np.testing.assert_allclose(P, law.uniaxial_nominal_stress(lam), rtol=5e-4 if dim == 3 else 1e-9)
