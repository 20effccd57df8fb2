"""The point-dipole model's exact magnetic stiffness (magflex.magnetics.dipole_stiffness)
against central differences of its converged forces, and the laws it must obey: symmetric
(the forces derive from a co-energy), zero row sums in a uniform field (a rigid translation
changes nothing), the requested columns only; the coupled load uses it."""
import numpy as np
import pytest

import magflex as mf
from magflex.coupled.load import MagneticLoad
from magflex.fields import AppliedField
from magflex.magnetics import solve

from oracles import dipole_field_gradient

R = 180e-6
# five spheres in 3D, surface gaps 0.2-1.3 R
X = np.array([[0, 0, 0], [2.4, 0.3, 0], [1.0, 2.3, 0.4], [3.5, 2.0, -0.5], [-1.5, 2.5, 1.0]]) * R
TIGHT = {"rtol": 1e-13, "saturation_rtol": 1e-13}


class SourceDipoleField(AppliedField):
    """The field of a point dipole source m0 at x0 (exact H and grad H): a field with curvature."""

    def __init__(self, m0, x0):
        self.m0, self.x0 = np.asarray(m0, float), np.asarray(x0, float)

    def H(self, points):
        r = np.atleast_2d(points) - self.x0
        d = np.linalg.norm(r, axis=1)[:, None]
        return (3 * r * (r @ self.m0)[:, None] / d ** 5 - self.m0 / d ** 3) / (4 * np.pi)

    def grad_H(self, points):
        r = np.atleast_2d(points) - self.x0
        return dipole_field_gradient(r, np.broadcast_to(self.m0, r.shape))


def fd_stiffness(p, field, h=1e-6 * R):
    x = p.positions
    K = np.zeros((x.size, x.size))
    for c in range(x.size):
        e = np.zeros(x.size)
        e[c] = h
        Fp = solve(p.moved(x + e.reshape(-1, 3)), field, method="dipole", **TIGHT).forces
        Fm = solve(p.moved(x - e.reshape(-1, 3)), field, method="dipole", **TIGHT).forces
        K[:, c] = ((Fp - Fm) / (2 * h)).ravel()
    return K


FIELDS = {
    "uniform": mf.UniformField("100 mT", [1, 0.3, 0.2]),
    "gradient": mf.GradientField("100 mT", [1, 0, 0],
                                 gradient=[[1, 0.2, 0], [0.2, -0.5, 0], [0, 0, -0.5]]),
    "source": SourceDipoleField([0, 0, 2e-2], [1e-3, -0.5e-3, -3e-3]),   # ~0.1-1 T at the spheres
}


@pytest.mark.parametrize("material", [{"mu_r": 1000}, "iron"])
@pytest.mark.parametrize("kind", list(FIELDS))
def test_stiffness_equals_central_differences_of_the_forces(material, kind):
    p = mf.Particles(X, radius=R, material=material)
    f = FIELDS[kind]
    r = solve(p, f, method="dipole", stiffness=True, **TIGHT)
    K, Kfd = r.stiffness, fd_stiffness(p, f)
    # measured 3.6e-10 to 1.0e-9 (the differences' round-off); the applied field's own
    # curvature (kind "source") by differences of its gradient, step 0.05 R: 2e-6 of it
    scale = np.abs(Kfd).max()
    assert scale > 1.0                                          # N/m: a real coupling
    assert np.abs(K - Kfd).max() < (1e-5 if kind == "source" else 1e-8) * scale


def test_saturated_iron_stiffness_carries_the_permeabilities_response():
    # at 1 T iron is deep in saturation (mu_eff ~ 4): the stiffness at the converged secant
    # permeabilities held fixed misses their response to the spheres' motion
    p = mf.Particles(X, radius=R, material="iron")
    f = mf.UniformField("1 T", [1, 0.3, 0.2])
    r = solve(p, f, method="dipole", stiffness=True, **TIGHT)
    Kfd = fd_stiffness(p, f)
    scale = np.abs(Kfd).max()
    assert np.abs(r.stiffness - Kfd).max() < 1e-8 * scale
    mu = r.info["mu_effective"]
    assert 1.5 < mu.min() and mu.max() < 20
    frozen = solve(mf.Particles(X, radius=R, material=[{"mu_r": float(u)} for u in mu]), f,
                   method="dipole", stiffness=True).stiffness
    assert np.abs(frozen - Kfd).max() > 0.05 * scale


@pytest.mark.parametrize("material", [{"mu_r": 30}, "iron"])
def test_stiffness_is_symmetric_with_zero_row_sums_in_a_uniform_field(material):
    p = mf.Particles(X, radius=R, material=material)
    K = solve(p, mf.UniformField("300 mT", [0.2, 1, 0.4]), method="dipole", stiffness=True).stiffness
    s = np.abs(K).max()
    assert np.abs(K - K.T).max() < 1e-10 * s                    # a co-energy's Hessian
    rows = K.reshape(15, 5, 3).sum(axis=1)                     # translate every sphere by e_c
    assert np.abs(rows).max() < 1e-10 * s


def test_requested_columns_only_and_the_load_uses_the_exact_stiffness():
    p = mf.Particles(X, radius=R, material="iron")
    f = mf.UniformField("100 mT")
    full = solve(p, f, method="dipole", stiffness=True).stiffness
    part = solve(p, f, method="dipole", stiffness=[0, 7]).stiffness
    assert np.array_equal(part[:, [0, 7]], full[:, [0, 7]]) and not np.any(np.delete(part, [0, 7], 1))
    load = MagneticLoad(p, direction=[1, 0, 0], method="dipole")
    F, _, K = load(X, 0.1)
    np.testing.assert_allclose(K, full, rtol=0, atol=1e-12 * np.abs(full).max())
    np.testing.assert_allclose(F, solve(p, f, method="dipole").forces, rtol=1e-12)


def test_too_many_spheres_for_the_dense_stiffness_is_an_input_error():
    from magflex.errors import MagflexInputError
    from magflex.magnetics.dipole_stiffness import MAX_N

    g = np.arange(MAX_N + 1)
    p = mf.Particles(np.stack([g * 3.0 * R, 0 * g, 0 * g], 1), radius=R, material={"mu_r": 10})
    with pytest.raises(MagflexInputError, match=f"at most {MAX_N} spheres"):
        solve(p, mf.UniformField("10 mT"), method="dipole", stiffness=True)
