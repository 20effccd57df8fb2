"""Finite-strain FEM matrix model (magflex.mechanics.fem) against independent truths."""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import magflex as mf
from magflex.design.materials import MooneyRivlin

fem = pytest.importorskip("magflex.mechanics.fem")
pytest.importorskip("ngsolve")

R = 180e-6
SILICONE = MooneyRivlin(0.0308e6, -0.0201e6, nu=0.49)


def compressible_uniaxial(lam, mat):
    """Independent numpy truth: nearly incompressible MR bar in uniaxial stress.

    Lateral stretch mu from dW/dmu = 0 (traction-free sides), P = dW/dlam, both by
    central differences of W(lam, mu) written from the definition of the law."""
    c10, c01, K = mat.C10, mat.C01, mat.K

    def W(l, m):
        J = l * m * m
        I1 = l * l + 2 * m * m
        I2 = 2 * l * l * m * m + m ** 4
        return c10 * (J ** (-2 / 3) * I1 - 3) + c01 * (J ** (-4 / 3) * I2 - 3) + 0.5 * K * (J - 1) ** 2

    h = 1e-6
    out = []
    for l in np.atleast_1d(lam):
        dWdm = lambda m: (W(l, m + h) - W(l, m - h)) / (2 * h)
        m = brentq(dWdm, 0.5 * l ** -0.5, 1.5 * l ** -0.5, xtol=1e-14)
        # P = dW/dl at fixed m (m is stationary, so the total derivative is the same)
        out.append(((W(l + h, m) - W(l - h, m)) / (2 * h), m))
    return np.array(out).T


def test_uniaxial_mooney_rivlin_homogeneous_bar():
    lam = np.array([0.8, 0.9, 1.2, 1.5])
    P_true, mu_true = compressible_uniaxial(lam, SILICONE)
    P3, mu3 = fem.uniaxial_test(lam, SILICONE, dim=3)           # mixed Taylor-Hood
    # the homogeneous state lies in the FE space: FE = exact compressible answer up to the
    # Newton tolerance and the central differences of the truth (~1e-7 relative)
    np.testing.assert_allclose(P3, P_true, rtol=1e-5)
    np.testing.assert_allclose(mu3, mu_true, rtol=1e-6)
    # same state through the plane-stress energy (sigma33 = 0 solved for lambda3)
    P2, _ = fem.uniaxial_test(lam, SILICONE, dim=2)
    np.testing.assert_allclose(P2, P_true, rtol=1e-5)
    # closed form P = 2(l - l^-2)(C10 + C01/l) is the incompressible limit: at nu = 0.49
    # (K/G = 50) the compressible bar differs by a few % at 50% strain ...
    closed = SILICONE.uniaxial_nominal_stress(lam)
    assert np.max(np.abs(P3 / closed - 1)) < 0.03
    # ... and at nu = 0.4999 (K/G = 5000) by O(G/K) = 2e-4
    near = MooneyRivlin(SILICONE.C10, SILICONE.C01, nu=0.4999)
    P4, mu4 = fem.uniaxial_test(lam, near, dim=3)
    np.testing.assert_allclose(P4, closed, rtol=1e-3)
    np.testing.assert_allclose(mu4, lam ** -0.5, rtol=1e-3)
    # incompressible plane-stress reduction (lambda3 = 1/det F2) reproduces it exactly
    P5, _ = fem.uniaxial_test(lam, SILICONE, dim=2, variant="incompressible")
    np.testing.assert_allclose(P5, closed, rtol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_patch_affine_displacement_reproduced(dim):
    # an irregular outline: the unstructured mesh must still reproduce u = (F - I) X exactly
    poly = np.array([[0, 0], [3.0, -0.4], [3.4, 1.5], [1.2, 2.2], [-0.3, 1.1]]) * R
    geo = fem.Outline(poly, thickness=1.5 * R)
    m = fem.FEMMechanics(geo, None, SILICONE, dim=dim, bc="clamped-all", maxh=0.8 * R)
    Fm = np.array([[1.15, 0.08], [-0.05, 0.92]]) if dim == 2 else \
        np.array([[1.1, 0.05, 0.0], [0.02, 0.95, 0.03], [0.0, -0.04, 1.02]])
    m.set_outer_motion(Fm)   # also sets the affine field as initial guess
    # perturb the free dofs so that Newton has to find the affine state itself
    v = m.gf.vec.FV().NumPy()
    v[m._free] += 0.01 * np.random.default_rng(0).standard_normal(int(m._free.sum()))
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(0.5, 2.5, 40) * R, rng.uniform(0.3, 1.2, 40) * R,
                           rng.uniform(-0.5, 0.5, 40) * R])
    u = m.displacement(np.zeros(0), pts)
    exact = pts[:, :dim] @ (Fm - np.eye(dim)).T
    # Newton tolerance 1e-10 (units of the length scale) -> 1e-9 relative with margin
    assert np.max(np.abs(u - exact)) < 1e-8 * np.max(np.abs(exact))


def test_mesh_convergence_rate_of_particle_reaction():
    # two particles in a free sheet (no corner singularities: the clamp-free corners are
    # absent), particle 1 pushed 0.01R along the row; error of the reaction vs a 4x finer
    # mesh.  P2 on P2-curved holes: the reaction (an energy-type functional) converges like
    # h^(2p) = h^4 for smooth solutions, limited to ~h^3 by the quadratic geometry; we see
    # ~3.1 and require > 2.5 (P1 would give ~2).
    p = mf.Particles.row(2, "1 R", radius=R)
    geo = fem.Strip(8 * R, 4 * R, 3 * R)
    q = np.zeros(3)
    q[0] = 0.01 * R
    hs = np.array([1 / 2, 1 / 4, 1 / 8])
    vals = []
    for h in list(hs) + [1 / 32]:
        m = fem.FEMMechanics(geo, p, SILICONE, dim=2, bc="free", h_particle=h * R, maxh=3 * h * R)
        vals.append(m.internal(q)[0][0])
    err = np.abs(np.array(vals[:-1]) - vals[-1])
    slope = np.polyfit(np.log(hs), np.log(err), 1)[0]
    assert slope > 2.5, (err, slope)


def _block_stiffness(L, mat, h=0.5, formulation="mixed", order=2):
    p = mf.Particles([[0.0, 0.0, 0.0]], radius=R)
    m = fem.FEMMechanics(fem.Strip(L * R, L * R, L * R), p, mat, dim=3, bc="clamped-all",
                         h_particle=h * R, maxh=L * R / 5, formulation=formulation, order=order)
    f, K = m.internal(m.q0)        # linear stiffness of the reference state
    return K


@pytest.mark.parametrize("nu", [0.49, 0.4999])
def test_rigid_sphere_in_large_block_3d(nu):
    # F = 24 pi G R (1 - nu)/(5 - 6 nu) u for an infinite matrix (-> 6 pi G R u, Stokes, at
    # nu -> 1/2).  The clamped cube of side L stiffens it by 1 + c R/L (the wall reflection
    # of the Stokeslet; measured at nu = 0.49: 23% at L = 20R, 11% at 40R, 5.4% at 80R, the
    # O(R/L) law).  Richardson with L = 40R, 80R removes it, leaving O((R/L)^2) ~ 0.3% and a
    # mesh error ~0.4% (h = R/2 vs R/3): 2% tolerance.  At nu = 0.4999 this is also the
    # no-locking check at the incompressible limit.
    mat = MooneyRivlin(SILICONE.C10, SILICONE.C01, nu=nu)
    G = mat.G
    Finf = 24 * math.pi * G * R * (1 - nu) / (5 - 6 * nu)
    K40 = _block_stiffness(40, mat)
    K80 = _block_stiffness(80, mat)
    assert K40[0, 0] > K80[0, 0] > Finf               # walls stiffen, less when farther
    extrap = 2 * K80[0, 0] - K40[0, 0]
    assert abs(extrap / Finf - 1) < 0.02, extrap / Finf
    # rotation: torque = 8 pi G R^3 theta for any nu (wall effect ~ (R/L)^3: < 0.1%);
    # mesh error ~1% at h = R/2
    assert abs(K80[3, 3] / (8 * math.pi * G * R ** 3) - 1) < 0.02
    # isotropy of the condensed stiffness (cube symmetry)
    np.testing.assert_allclose(np.diag(K80)[:3], K80[0, 0], rtol=0.02)


def test_no_volumetric_locking_3d():
    # nu = 0.49 vs 0.4999 in a small (12R) clamped block: in an infinite medium the stiffness
    # changes by +1% ((1-nu)/(5-6nu): 0.2476 -> 0.2500); the clamped walls confine the nearly
    # incompressible matrix a little more (measured +3.6% here; the large-block test above
    # checks both nu against the exact formula).  The mixed result must stay close to the
    # nu = 0.49 one and be stable under refinement, while the P1 displacement-only element
    # locks (its stiffness is far too high).
    near = MooneyRivlin(SILICONE.C10, SILICONE.C01, nu=0.4999)
    k49 = _block_stiffness(12, SILICONE, h=1.0)[0, 0]
    k_inc = _block_stiffness(12, near, h=1.0)[0, 0]
    k_inc_fine = _block_stiffness(12, near, h=0.5)[0, 0]
    assert 1.0 < k_inc / k49 < 1.06
    assert abs(k_inc / k_inc_fine - 1) < 0.02   # stable under refinement
    k_p1 = _block_stiffness(12, near, h=1.0, formulation="displacement", order=1)[0, 0]
    assert k_p1 > 1.5 * k_inc_fine              # the locking element is far too stiff


@pytest.mark.parametrize("theta", [0.02, 0.5])
def test_cantilever_end_moment_vs_elastica(theta):
    # pure end moment M: the elastica is a circular arc, rotation theta(x) = M x/(E I) exactly
    # at any rotation.  The moment enters through a rigid particle 10R from the free end of a
    # 60R x 4R strip (rotation measured at the particle, arm 50R from the clamp).  Errors:
    # the rigid inclusion's neighbourhood (~R/arm = 2%), the thickness/curvature coupling at
    # 0.5 rad (kappa W ~ 0.04: < 0.2%).  Observed +0.75% (small) and +0.8% (0.5 rad): 2%.
    L, W, T = 60 * R, 4 * R, 3 * R
    xp = L / 2 - 10 * R
    m = fem.FEMMechanics(fem.Strip(L, W, T), mf.Particles([[xp, 0, 0]], radius=R), SILICONE,
                         dim=2, bc="clamped", maxh=R, h_particle=R / 3)
    E = 2 * SILICONE.G * (1 + SILICONE.nu)      # plane stress with sigma33 = 0 solved
    EI = E * T * W ** 3 / 12
    arm = xp + L / 2
    M = theta * EI / arm
    q = fem.equilibrium(m, T=[[0.0, 0.0, M]], steps=1 if theta < 0.1 else 2)
    assert abs(q[2] / theta - 1) < 0.02
    # the end face beyond the particle is unloaded: it rotates with the particle (ccw +)
    obs = m.observables(q)
    assert abs(math.radians(obs["bending_angle"]) / theta - 1) < 0.02
    assert obs["min_stretch"] < 1.0 < obs["max_stretch"]


def test_condensed_stiffness_matches_finite_differences():
    # 2D, free bc (particle 0 fixed), a deformed state with finite rotations (stretches
    # 0.87..1.16, inside the law's stable range)
    p = mf.Particles.row(3, "0.5 R", radius=R)
    m = fem.FEMMechanics(fem.Strip(10 * R, 4 * R, 3 * R), p, SILICONE, dim=2, bc="free")
    q = 0.5 * np.array([-0.05 * R, 0.02 * R, 0.1, 0.03 * R, -0.04 * R, -0.05])
    f, K = m.internal(q)
    s = np.array([R, R, 1.0] * 2)
    Kfd = np.zeros_like(K)
    for k in range(m.n):
        h = 1e-4 * s[k]
        e = np.zeros(m.n)
        e[k] = h
        Kfd[:, k] = (m.internal(q + e)[0] - m.internal(q - e)[0]) / (2 * h)
    # central differences: truncation ~h^2 ~ 1e-8, Newton noise 1e-10/h ~ 1e-6 relative
    scale = np.abs(K).max(axis=0)
    assert np.max(np.abs(Kfd - K) / scale) < 1e-4
    # the energy is frame-indifferent: the condensed stiffness is symmetric and positive
    assert np.all(np.linalg.eigvalsh(K) > 0)


def test_condensed_stiffness_3d_rotation_vector():
    p = mf.Particles.row(2, "0.6 R", radius=R)
    m = fem.FEMMechanics(fem.Strip(6 * R, 3 * R, 3 * R), p, SILICONE, dim=3, bc="clamped",
                         maxh=2 * R, h_particle=R)
    q = np.zeros(12)
    q[[0, 4, 9, 10]] = [0.02 * R, -0.01 * R, 0.05, -0.03]
    f, K = m.internal(q)
    for k in (0, 10):   # a translation and a rotation-vector component at phi != 0
        h = 1e-4 * (R if k % 6 < 3 else 1.0)
        e = np.zeros(12)
        e[k] = h
        col = (m.internal(q + e)[0] - m.internal(q - e)[0]) / (2 * h)
        assert np.max(np.abs(col - K[:, k])) < 1e-4 * np.abs(K[:, k]).max()


def test_generalized_load_and_kinematics():
    p = mf.Particles.row(2, "0.5 R", radius=R)
    m = fem.FEMMechanics(fem.Strip(8 * R, 4 * R, 3 * R), p, SILICONE, dim=2, bc="clamped")
    assert m.n == 6
    q = np.array([1e-6, 2e-6, 0.1, -1e-6, 0.0, 0.0])
    X = m.particle_positions(q)
    np.testing.assert_allclose(X - p.positions, [[1e-6, 2e-6, 0], [-1e-6, 0, 0]])
    P = m.particle_jacobian(q)
    F = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    T = np.array([[0, 0, 7.0], [0, 0, 8.0]])
    np.testing.assert_allclose(m.generalized_load(q, F, T), [1, 2, 7, 4, 5, 8])
    np.testing.assert_allclose(P.T @ F.ravel(), [1, 2, 0, 4, 5, 0])


def test_compression_observables_and_instability_event(tmp_path):
    # two particles pushed together in a strip whose x_max end slides: the strip shortens
    # and the matrix in the gap is compressed
    p = mf.Particles.row(2, "0.5 R", radius=R)
    m = fem.FEMMechanics(fem.Strip(8 * R, 4 * R, 3 * R), p, SILICONE, dim=2, bc="sliding")
    q = np.zeros(6)
    q[0], q[3] = 0.03 * R, -0.03 * R      # centre distance -0.06R
    obs = m.observables(q)
    # the free end follows a part of the particle approach: 0 > dL > -0.06R
    assert -0.06 * R < obs["length_change"] < 0
    assert 0.787 < obs["min_stretch"] < 0.95 and obs["max_stretch"] > 1.0
    assert m.check(q) == []                  # still inside the stable range (> 0.787)
    q2 = np.zeros(6)
    q2[0], q2[3] = 0.045 * R, -0.045 * R  # the gap layer is squeezed below lambda_c = 0.787
    obs2 = m.observables(q2)
    ev = m.check(q2)
    lc = fem.stable_range(SILICONE.C10, SILICONE.C01)[0]
    assert obs2["min_stretch"] < lc and ev and ev[0]["kind"] == "stretch_instability"
    assert ev[0]["min_stretch"] == obs2["min_stretch"]
    # exports
    out = m.export_vtu(q2, tmp_path / "state.vtu")
    assert out.exists() and out.stat().st_size > 1000
    pic = m.deformed_outline(q2)
    assert pic["outer"].shape[1:] == (2, 2) and len(pic["particles"]) == 2
    np.testing.assert_allclose(pic["particles"][0][:-1].mean(axis=0), m.particle_positions(q2)[0, :2],
                               atol=1e-3 * R)


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(pos=[[20 * R, 0, 0]]), ValueError, "inside the matrix"),                 # outside
    (dict(pos=[[0, 0.98 * R, 0]]), ValueError, "from the matrix surface"),          # too close
    (dict(pos=[[0, 1.05 * R, 0]]), ValueError, "inside the matrix"),                # crosses
    (dict(bc="glued"), ValueError, "Input bc must be one of"),
    (dict(dim=4), ValueError, "Input dim"),
    (dict(pos=[[0, 0, 0.3 * R]]), ValueError, "mid-plane"),                         # 2D off-plane
    (dict(material=MooneyRivlin(-0.01e6, 0.03e6)), ValueError, "C10"),
    (dict(pos=[[0, 0, 0], [2.02 * R, 0, 0]]), ValueError, "at least 0.05 R"),       # gap 0.02R
])
def test_bad_inputs(kwargs, err, match):
    pos = kwargs.pop("pos", [[0, 0, 0]])
    geo = fem.Strip(8 * R, 4 * R, 3 * R)
    with pytest.raises(err, match=match):
        fem.FEMMechanics(geo, mf.Particles(pos, radius=R), dim=kwargs.pop("dim", 2), **kwargs)


def test_bad_geometry_inputs():
    with pytest.raises(ValueError, match="simple"):
        fem.Outline([[0, 0], [2, 1], [2, 0], [0, 1.5]], thickness=1.0)
    with pytest.raises(ValueError, match="positive length"):
        fem.Strip("-1 mm", "1 mm", "1 mm")
    # a triangle has no x_max end face: a cantilever clamp there is impossible
    tri = fem.Outline(np.array([[-5, -2], [5, 0], [-5, 2]]) * R, thickness=3 * R)
    with pytest.raises(ValueError, match="x_max"):
        fem.FEMMechanics(tri, mf.Particles([[-2 * R, 0, 0]], radius=R), bc="clamped-both")
