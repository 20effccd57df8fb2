"""Material characterisation (magflex.mechanics.fit): fits recover the constants of
synthetic data (exactly without noise, within the linearised standard error with noise),
the uniaxial tangent is the derivative of the stress, and the stable range is bounded by
the roots of the quartic C10 l^4 + 2 C10 l + 3 C01 = 0."""
import numpy as np
import pytest

from magflex.errors import MagflexInputError
from magflex.mechanics.fit import (fit_frohlich_kennelly, fit_mooney_rivlin, read_uniaxial_csv,
                                   stable_range, uniaxial_stress, uniaxial_tangent)
from magflex.units import MU0

H = np.geomspace(10.0, 1e7, 60)
CHI0, MS = 1000.0, 1.71e6


def fk_B(H, chi0=CHI0, Ms=MS):
    return MU0 * (H + chi0 * Ms * H / (Ms + chi0 * H))


def test_fit_frohlich_kennelly_exact_data():
    f = fit_frohlich_kennelly(H, fk_B(H))
    assert f.chi0 == pytest.approx(CHI0, rel=1e-9) and f.Ms == pytest.approx(MS, rel=1e-9)
    assert f.rms_residual_T < 1e-12
    d = f.to_dict()
    assert d["mu0_Ms_T"] == pytest.approx(MU0 * MS, rel=1e-9) and d["chi0"] == f.chi0
    assert f.material.chi0 == f.chi0 and f.material.Ms == f.Ms


def test_fit_frohlich_kennelly_with_noise_within_the_standard_error():
    # 0.1% relative noise on B: the least-squares estimate of (log chi0, log Ms) has the
    # linearised covariance A Sigma A^T, A = (J^T J)^-1 J^T, J = dB/d(log chi0, log Ms)
    # (sigma = 1.1e-3 and 4.9e-4 here; a Monte Carlo of 200 fits gives 1.16e-3, 5.3e-4)
    sig = 1e-3
    B = fk_B(H)
    th = np.log([CHI0, MS])

    def model(t):
        return fk_B(H, *np.exp(t))

    J = np.stack([(model(th + 1e-6 * e) - model(th - 1e-6 * e)) / 2e-6 for e in np.eye(2)], axis=1)
    A = np.linalg.solve(J.T @ J, J.T)
    std = np.sqrt(np.diag(A @ np.diag((B * sig) ** 2) @ A.T))
    rng = np.random.default_rng(0)
    for _ in range(3):
        noise = sig * rng.normal(size=H.size)
        f = fit_frohlich_kennelly(H, B * (1 + noise))
        z = np.log([f.chi0 / CHI0, f.Ms / MS]) / std
        assert np.all(np.abs(z) < 3.5), z
        # the residual is the noise, less the two fitted degrees of freedom
        assert f.rms_residual_T == pytest.approx(np.sqrt(np.mean((B * noise) ** 2)), rel=0.1)


def test_fit_frohlich_kennelly_rejects():
    with pytest.raises(MagflexInputError, match=">= 3 points"):
        fit_frohlich_kennelly([1.0, 2.0], [1.0, 2.0])
    with pytest.raises(MagflexInputError, match="B >= mu0 H"):
        fit_frohlich_kennelly(H, 0.5 * MU0 * H)      # B below the vacuum line: wrong units


def test_uniaxial_stress_and_tangent():
    C10, C01 = 30800.0, -20100.0
    lam = np.array([0.6, 0.787, 0.9, 1.0, 1.2, 2.5])
    np.testing.assert_allclose(uniaxial_stress(lam, C10, C01), 2 * (lam - lam ** -2) * (C10 + C01 / lam),
                               rtol=1e-15, atol=1e-12)
    h = 1e-6
    fd = (uniaxial_stress(lam + h, C10, C01) - uniaxial_stress(lam - h, C10, C01)) / (2 * h)
    # central difference O(h^2) ~ 1e-12, round-off 1e-16 P/h ~ 1e-11 (measured 4.9e-11 of
    # the largest tangent)
    np.testing.assert_allclose(uniaxial_tangent(lam, C10, C01), fd, rtol=0,
                               atol=1.5e-10 * np.abs(fd).max())
    assert uniaxial_tangent(1.0, C10, C01) == pytest.approx(6 * (C10 + C01), rel=1e-15)   # 3G


@pytest.mark.parametrize("C10,C01", [(30800.0, -20100.0), (5e4, -1e4), (-2e4, 3e4), (1e4, 2e3), (1e4, 0.0)])
def test_stable_range_roots_of_the_quartic(C10, C01):
    # dP/dl = 2 (C10 + 2 C10 l^-3 + 3 C01 l^-4) = 0  <=>  C10 l^4 + 2 C10 l + 3 C01 = 0:
    # the positive real roots below and above 1 bound the stable range (None: unbounded)
    lo, hi = stable_range(C10, C01)
    roots = np.roots([C10, 0.0, 0.0, 2 * C10, 3 * C01])
    real = np.sort(roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0.05)].real)
    below, above = real[real < 1], real[real > 1]
    # (brentq to 2e-12; measured <= 3.3e-16)
    if below.size:
        assert lo == pytest.approx(below.max(), rel=1e-11)
    else:
        assert lo is None
    if above.size:
        assert hi == pytest.approx(above.min(), rel=1e-11)
    else:
        assert hi is None
    # inside: positive tangent; just outside a finite limit: negative
    for lim, side in ((lo, 0.999), (hi, 1.001)):
        if lim is not None:
            assert uniaxial_tangent(lim * side, C10, C01) < 0 < uniaxial_tangent(lim / side, C10, C01)


def test_stable_range_of_the_paper_silicone():
    lo, hi = stable_range(30800.0, -20100.0)
    assert lo == pytest.approx(0.787, abs=5e-4) and hi is None   # README: 0.787, stable in tension


def test_fit_mooney_rivlin_exact_and_noisy():
    C10, C01 = 30800.0, -20100.0
    lam = np.linspace(0.8, 1.5, 15)
    r = fit_mooney_rivlin(lam, uniaxial_stress(lam, C10, C01))
    assert r.C10 == pytest.approx(C10, rel=1e-12) and r.C01 == pytest.approx(C01, rel=1e-12)
    assert r.G == pytest.approx(21400.0, rel=1e-12) and r.r2 == pytest.approx(1.0, abs=1e-14)
    assert r.zero_stress_stretch == pytest.approx(-C01 / C10, rel=1e-12)
    assert r.stable_stretch[0] == pytest.approx(stable_range(C10, C01)[0], rel=1e-10)
    assert r.data_stretch_range == (0.8, 1.5)
    assert r.material.C10 == r.C10 and r.to_dict()["G_Pa"] == r.G
    # with noise: ordinary least squares, linear in (C10, C01): the estimate's covariance is
    # s^2 (A^T A)^-1 with A the design matrix written here
    s = 100.0   # Pa
    A = np.stack([2 * (lam - lam ** -2), 2 * (lam - lam ** -2) / lam], axis=1)
    std = s * np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
    noise = s * np.random.default_rng(3).normal(size=lam.size)
    r = fit_mooney_rivlin(lam, uniaxial_stress(lam, C10, C01) + noise)
    z = (np.array([r.C10, r.C01]) - [C10, C01]) / std
    assert np.all(np.abs(z) < 3.5), z
    coef = np.linalg.lstsq(A, uniaxial_stress(lam, C10, C01) + noise, rcond=None)[0]
    np.testing.assert_allclose([r.C10, r.C01], coef, rtol=1e-12)
    assert 0.99 < r.r2 < 1.0


@pytest.mark.parametrize("lam,P,match", [
    ([1.0, 1.1], [0.0, 1.0], "at least 3"),
    ([1.0, 1.1, 1.2], [0.0, 1.0], "equal 1-D"),
    ([1.0, -1.1, 1.2], [0.0, 1.0, 2.0], "positive and finite"),
    ([1.0, np.nan, 1.2], [0.0, 1.0, 2.0], "positive and finite"),
])
def test_fit_mooney_rivlin_rejects(lam, P, match):
    with pytest.raises(MagflexInputError, match=match):
        fit_mooney_rivlin(lam, P)


@pytest.mark.parametrize("header,col,scale,kw", [
    ("strain,stress_kPa", lambda l: l - 1, 1e-3, {}),
    ("stretch,stress_MPa", lambda l: l, 1e-6, {}),
    ("Strain,Stress", lambda l: l - 1, 1.0, {}),
    ("strain,stress", lambda l: l - 1, 1e-3, {"stress_unit": "kPa"}),
])
def test_read_uniaxial_csv_units(tmp_path, header, col, scale, kw):
    lam = np.array([0.8, 1.0, 1.25])
    P = uniaxial_stress(lam, 30800.0, -20100.0)
    f = tmp_path / "u.csv"
    f.write_text(header + "\n" + "".join(f"{float(col(l))!r},{float(p * scale)!r}\n" for l, p in zip(lam, P)))
    lam2, P2 = read_uniaxial_csv(f, **kw)
    np.testing.assert_allclose(lam2, lam, rtol=1e-15, atol=0)
    np.testing.assert_allclose(P2, P, rtol=1e-14, atol=1e-9)


def test_read_uniaxial_csv_errors(tmp_path):
    with pytest.raises(MagflexInputError, match="exist"):
        read_uniaxial_csv(tmp_path / "none.csv")
    f = tmp_path / "bad.csv"
    f.write_text("x,stress\n1,2\n")
    with pytest.raises(MagflexInputError, match="'strain' or 'stretch'"):
        read_uniaxial_csv(f)
    f.write_text("strain,force\n0.1,2\n")
    with pytest.raises(MagflexInputError, match="stress column"):
        read_uniaxial_csv(f)
