"""Magnetic and matrix materials (magflex.design.materials) against quadrature, finite
differences, limits and the closed forms of the laws; presets against the README."""
import numpy as np
import pytest
from scipy.integrate import quad

from magflex.design.materials import (BHTable, FrohlichKennelly, LinearMaterial, MooneyRivlin,
                                      magnetic_material, matrix_material)
from magflex.errors import MagflexInputError
from magflex.units import MU0

FK = FrohlichKennelly(chi0=1000.0, Ms=1.71e6)
H_TABLE = np.geomspace(100.0, 5e7, 40)
BH = BHTable(H_TABLE, FK.B(H_TABLE))
LIN = LinearMaterial(mu_r=250.0)
MATERIALS = {"frohlich-kennelly": FK, "bh-table": BH, "linear": LIN}
H_POINTS = [10.0, 1e3, 4.2e4, 1e6, 4.9e7]


@pytest.mark.parametrize("name", MATERIALS)
def test_M_integral_is_the_quadrature_of_M(name):
    mat = MATERIALS[name]
    assert float(mat.M_integral(0.0)) == 0.0
    for H in H_POINTS + [6e7]:   # 6e7: beyond the table's last point
        brk = [h for h in H_TABLE if h < H] if name == "bh-table" else None
        ref = quad(lambda h: float(mat.M(h)), 0.0, H, epsabs=0, epsrel=1e-12, limit=400, points=brk)[0]
        # measured 3.1e-14 (FK, log1p closed form), 3e-16 (PCHIP antiderivative, linear)
        assert float(mat.M_integral(H)) == pytest.approx(ref, rel=1e-13, abs=0), H
    # vectorised
    np.testing.assert_allclose(mat.M_integral(np.array(H_POINTS)), [mat.M_integral(h) for h in H_POINTS],
                               rtol=1e-15, atol=0)


@pytest.mark.parametrize("name", MATERIALS)
def test_dM_dH_is_the_derivative_of_M(name):
    mat = MATERIALS[name]
    for H in H_POINTS:
        h = 1e-4 * H
        fd = (float(mat.M(H + h)) - float(mat.M(H - h))) / (2 * h)
        # central difference O(h^2 M'''/M') ~ 1e-8 relative (PCHIP: piecewise cubic, the same
        # order inside an interval; no table point within +-h of these H); measured 1.3e-8
        # (FK), 1.9e-8 (table), 1e-12 (linear)
        assert float(mat.dM_dH(H)) == pytest.approx(fd, rel=5e-8, abs=0), H


def test_frohlich_kennelly_closed_form_and_limits():
    chi0, Ms = FK.chi0, FK.Ms
    H = np.geomspace(1e-2, 1e12, 50)
    np.testing.assert_allclose(FK.M(H), chi0 * Ms * H / (Ms + chi0 * H), rtol=1e-15, atol=0)
    # small H: M = chi0 H (1 - chi0 H/Ms + ...); large H: M = Ms (1 - Ms/(chi0 H) + ...)
    assert float(FK.M(1e-3)) / 1e-3 == pytest.approx(chi0 * (1 - chi0 * 1e-3 / Ms), rel=1e-12)
    assert float(FK.M(1e12)) == pytest.approx(Ms * (1 - Ms / (chi0 * 1e12)), rel=1e-12)
    assert np.all(np.diff(FK.M(H)) > 0) and np.all(FK.M(H) < Ms)
    assert FK.mu_r_initial == 1.0 + chi0
    np.testing.assert_allclose(FK.mu_secant(np.array([0.0, 1e3])),
                               [1 + chi0, 1 + chi0 * Ms / (Ms + chi0 * 1e3)], rtol=1e-15, atol=0)
    np.testing.assert_allclose(FK.B(H), MU0 * (H + FK.M(H)), rtol=1e-15, atol=0)
    # co-energy density integral for large H: Ms (H - (Ms/chi0) ln(1 + chi0 H/Ms))
    assert float(FK.M_integral(1e9)) == pytest.approx(Ms * 1e9 - Ms ** 2 / chi0 * np.log1p(chi0 * 1e9 / Ms),
                                                      rel=1e-14)


def test_frohlich_kennelly_sphere_interior_field_closed_form_solves_the_sphere_balance():
    # h + M(h)/3 = H_loc: the closed-form root against the balance itself and against the
    # dipole solver's generic safeguarded Newton (a table of the same law has no closed form)
    from magflex.magnetics.dipole import interior_field

    H = np.geomspace(1e-3, 1e10, 60)
    h = FK.sphere_interior_field(H)
    np.testing.assert_allclose(h + FK.M(h) / 3.0, H, rtol=1e-13, atol=0)   # measured 2e-16
    assert np.all(h > 0) and np.all(np.diff(h) > 0)
    # limits: h = 3 H / (mu + 2) for small H (linear sphere); h = H - Ms/3 for large H
    assert float(h[0]) == pytest.approx(3 * 1e-3 / (FK.chi0 + 3), rel=1e-9)
    assert float(h[-1]) == pytest.approx(1e10 - FK.Ms / 3, rel=1e-9)

    class Generic:                                   # the law without its closed form
        linear, mu_r_initial = False, FK.mu_r_initial
        M, dM_dH = FK.M, FK.dM_dH

    np.testing.assert_allclose(interior_field(Generic(), H), h, rtol=1e-12, atol=0)
    assert float(FK.sphere_interior_field(0.0)) == 0.0


def test_linear_material():
    H = np.array([0.0, 3.0, 1e5])
    np.testing.assert_array_equal(LIN.M(H), 249.0 * H)
    np.testing.assert_array_equal(LIN.dM_dH(H), 249.0)
    np.testing.assert_allclose(LIN.M_integral(H), 0.5 * 249.0 * H ** 2, rtol=1e-15, atol=0)
    assert LIN.mu_r_initial == 250.0 and LIN.linear and not FK.linear
    np.testing.assert_allclose(LIN.mu_secant(H), 250.0, rtol=1e-15, atol=0)
    assert float(LinearMaterial(1.0).M(1e6)) == 0.0   # non-magnetic


def test_bh_table_interpolation_and_saturation():
    # through its points exactly (measured 1.2e-15 of Ms), between them within the PCHIP
    # error of a 40-point log-spaced table of the FK law (measured 2.1e-4 of Ms)
    np.testing.assert_allclose(BH.M(H_TABLE), FK.M(H_TABLE), rtol=0, atol=1e-12 * FK.Ms)
    np.testing.assert_allclose(BH.B(H_TABLE), FK.B(H_TABLE), rtol=1e-13, atol=0)
    hh = np.geomspace(1.0, 5e7, 5000)
    err = np.max(np.abs(BH.M(hh) - FK.M(hh))) / FK.Ms
    assert 1e-5 < err < 5e-4, err
    assert float(BH.M(0.0)) == 0.0
    assert np.all(np.diff(BH.M(hh)) >= 0)              # PCHIP keeps the data monotone
    # beyond the last point: M constant, dM/dH = 0, B grows with slope mu0
    M_last = float(FK.M(H_TABLE[-1]))
    for H in (5e7, 6e7, 1e9):
        assert float(BH.M(H)) == pytest.approx(M_last, rel=1e-14)
        assert float(BH.dM_dH(H)) == 0.0
    assert float(BH.B(1e9) - BH.B(6e7)) == pytest.approx(MU0 * (1e9 - 6e7), rel=1e-12)
    assert float(BH.M_integral(1e9) - BH.M_integral(6e7)) == pytest.approx(M_last * (1e9 - 6e7), rel=1e-12)


def test_bh_table_from_csv_and_design_dict(tmp_path):
    csv = tmp_path / "bh.csv"
    csv.write_text("H,B\n" + "".join(f"{float(h)!r},{float(b)!r}\n" for h, b in zip(H_TABLE, FK.B(H_TABLE))))
    for mat in (BHTable.from_csv(csv), magnetic_material({"bh_table": str(csv), "density": "7.8 g/cm^3"})):
        np.testing.assert_allclose(mat.M(H_TABLE), FK.M(H_TABLE), rtol=0, atol=1e-12 * FK.Ms)
    assert magnetic_material({"bh_table": str(csv), "density": "7.8 g/cm^3"}).density == pytest.approx(7800.0)
    with pytest.raises(MagflexInputError, match="existing CSV"):
        BHTable.from_csv(tmp_path / "missing.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("field,flux\n1,2\n")
    with pytest.raises(MagflexInputError, match=r"B-H table.*bad\.csv"):
        BHTable.from_csv(bad)


@pytest.mark.parametrize("H,B,match", [
    ([1e3], [1.0], "at least 2 rows"),
    ([1e3, 1e4], [1.0], "equal-length"),
    ([1e3, np.nan], [1.0, 1.5], "finite"),
    ([1e4, 1e3], [1.0, 1.5], "strictly increasing"),
    ([1e3, 1e4], [1.5, 1.0], "strictly increasing"),
    ([1e3, 1e4], [1.0, 1.001], "M = B/mu0 - H >= 0 and non-decreasing"),   # M decreasing
    ([1e3, 1e4], [1e-4, 2e-4], "M = B/mu0 - H >= 0"),                        # B < mu0 H: units?
])
def test_bh_table_rejects(H, B, match):
    with pytest.raises(MagflexInputError, match=match):
        BHTable(H, B)


def test_bh_table_density_with_units():
    assert BHTable(H_TABLE, FK.B(H_TABLE), density="7.87 g/cm^3").density == pytest.approx(7870.0)


def test_presets_match_the_readme():
    iron = magnetic_material("iron")
    assert isinstance(iron, FrohlichKennelly)
    assert iron.chi0 == 1000.0
    assert MU0 * iron.Ms == pytest.approx(2.15, rel=1e-15)          # mu0 Ms = 2.15 T
    assert iron.Ms == pytest.approx(1.711e6, rel=1e-3)               # "1.711 MA/m"
    lin = magnetic_material("iron-linear")
    assert isinstance(lin, LinearMaterial) and lin.mu_r == 1000.0
    s = matrix_material("silicone")
    assert (s.C10, s.C01, s.nu, s.density) == (0.0308e6, -0.0201e6, 0.49, 1030.0)
    assert s.G == pytest.approx(21400.0, rel=1e-14)                  # G = 2 (C10 + C01) = 0.0214 MPa
    assert magnetic_material({"preset": "iron"}) == iron
    assert magnetic_material(iron) is iron and matrix_material(s) is s


def test_moment_factor_values_quoted_in_the_readme():
    # beta = (mu - 1)/(mu + 2) for a sphere.  README/materials.py: 0.997 at mu_r 1001 and
    # "0.970" at 101; 100/103 = 0.9709 rounds to 0.971
    beta = lambda mu: (mu - 1) / (mu + 2)   # noqa: E731
    assert round(beta(1001.0), 3) == 0.997
    assert round(beta(101.0), 3) == 0.971


def test_mooney_rivlin_closed_forms():
    s = matrix_material("silicone")
    C10, C01, nu = s.C10, s.C01, s.nu
    G = 2 * (C10 + C01)
    # bulk modulus from G and nu: K = 2G(1 + nu)/(3(1 - 2 nu)) = 50 G at nu = 0.49
    assert s.K == pytest.approx(2 * G * (1 + nu) / (3 * (1 - 2 * nu)), rel=1e-14)
    assert s.K / G == pytest.approx(49.667, rel=1e-4)
    lam = np.array([0.7, 0.85, 1.0, 1.3, 2.0])
    np.testing.assert_allclose(s.uniaxial_nominal_stress(lam), 2 * (lam - lam ** -2) * (C10 + C01 / lam),
                               rtol=1e-15, atol=1e-12)
    # small strain: dP/dlambda = 6 (C10 + C01) = 3 G (incompressible Young's modulus)
    h = 1e-6
    slope = (s.uniaxial_nominal_stress(1 + h) - s.uniaxial_nominal_stress(1 - h)) / (2 * h)
    assert slope == pytest.approx(3 * G, rel=1e-9)
    # README: the compressed side softens, "-21% secant modulus at a stretch of 0.85"
    secant = s.uniaxial_nominal_stress(0.85) / (0.85 - 1.0)
    assert secant / (3 * G) - 1 == pytest.approx(-0.207, abs=0.001)
    # the nominal stress returns to zero at lambda = -C01/C10 = 0.653
    assert abs(s.uniaxial_nominal_stress(-C01 / C10)) < 1e-10 * C10


def test_unit_strings_in_constructors():
    fk = FrohlichKennelly(chi0=1000, Ms="1.71 MA/m", density="7.87 g/cm^3")
    assert fk.Ms == pytest.approx(1.71e6, rel=1e-15) and fk.density == pytest.approx(7870.0, rel=1e-14)
    assert FrohlichKennelly(1000, "1710 kA/m").Ms == pytest.approx(1.71e6, rel=1e-15)
    mr = MooneyRivlin(C10="0.0308 MPa", C01="-20.1 kPa", density="1.03 g/cm^3")
    assert (mr.C10, mr.C01) == (pytest.approx(30800.0, rel=1e-15), pytest.approx(-20100.0, rel=1e-15))
    assert mr.density == pytest.approx(1030.0, rel=1e-14)
    assert LinearMaterial(5.0, density="7.87 g/cm^3").density == pytest.approx(7870.0, rel=1e-14)
    mat = magnetic_material({"chi0": 500, "Ms": "1 MA/m", "density": "7.8 g/cm^3"})
    assert (mat.chi0, mat.Ms, mat.density) == (500.0, 1e6, pytest.approx(7800.0))
    m2 = matrix_material({"C10": "0.03 MPa", "C01": "-0.01 MPa", "nu": 0.45})
    assert (m2.C10, m2.C01, m2.nu) == (pytest.approx(3e4), pytest.approx(-1e4), 0.45)


@pytest.mark.parametrize("build,match", [
    (lambda: FrohlichKennelly(1000, "1.71 T"), "Ms must have dimension of magnetization"),
    (lambda: FrohlichKennelly(1000, [1e6, 2e6]), "Ms must be a scalar"),
    (lambda: FrohlichKennelly(-5, 1e6), "chi0"),
    (lambda: FrohlichKennelly(1000, -1e6), "Ms"),
    (lambda: FrohlichKennelly(1000, 1e6, density="3 mm"), "density must have dimension of density"),
    (lambda: MooneyRivlin(C10="0.0308 m", C01=0), "C10 must have dimension of pressure"),
    (lambda: MooneyRivlin(C10="0.0308 MPa", C01="1 T"), "C01 must have dimension of pressure"),
    (lambda: MooneyRivlin(C10=-1e4, C01=5e3), "C10 \\+ C01"),
    (lambda: MooneyRivlin(C10=1e4, C01=0, nu=0.5), "nu"),
    (lambda: LinearMaterial(0.5), "mu_r"),
    (lambda: LinearMaterial(True), "mu_r"),
    (lambda: magnetic_material("steel"), "preset name"),
    (lambda: magnetic_material({"mu_r": 200, "Ms": 1}), "one of"),
    (lambda: magnetic_material({"chi0": 500, "Ms": "1 T"}), "Ms must have dimension"),
    (lambda: matrix_material("rubber"), "preset name"),
    (lambda: matrix_material({"C10": 1e4, "C01": 0, "G": 1}), r"Input matrix\.material must be .*'G'"),
])
def test_bad_materials(build, match):
    with pytest.raises(MagflexInputError, match=match):
        build()
