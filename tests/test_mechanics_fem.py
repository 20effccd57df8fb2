"""Finite-strain FEM matrix model (magflex.mechanics.fem) against independent truths."""
import math

import ngsolve  # noqa: F401  (a hard dependency of `make test`: fail, do not skip)
import numpy as np
import pytest
from scipy.optimize import brentq

import magflex as mf
from magflex.design.materials import MooneyRivlin
from magflex.mechanics import fem
from magflex.mechanics.fit import stable_range
from magflex.validation.mechanics import equilibrium, uniaxial_test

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
    P3, mu3 = uniaxial_test(lam, SILICONE, dim=3)           # mixed Taylor-Hood
    # the homogeneous state lies in the FE space: FE = exact compressible answer up to the
    # Newton tolerance and the central differences of the truth (measured 3.3e-10 for P,
    # 1.2e-12 for the lateral stretch)
    np.testing.assert_allclose(P3, P_true, rtol=1e-9, atol=0)
    np.testing.assert_allclose(mu3, mu_true, rtol=4e-12, atol=0)
    # same state through the plane-stress energy (sigma33 = 0 solved for lambda3; 3.3e-10)
    P2, _ = uniaxial_test(lam, SILICONE, dim=2)
    np.testing.assert_allclose(P2, P_true, rtol=1e-9, atol=0)
    # closed form P = 2(l - l^-2)(C10 + C01/l) is the incompressible limit: at nu = 0.49
    # (K/G = 50) the compressible bar differs by a few % at 50% strain (measured 0.019%,
    # 0.34%, 1.27%, 2.20% at 0.8, 0.9, 1.2, 1.5) ...
    closed = SILICONE.uniaxial_nominal_stress(lam)
    assert np.max(np.abs(P3 / closed - 1)) < 0.03
    # ... and at nu = 0.4999 (K/G = 5000) by O(G/K) = 2e-4 (measured 2.3e-4, 8.6e-5)
    near = MooneyRivlin(SILICONE.C10, SILICONE.C01, nu=0.4999)
    P4, mu4 = uniaxial_test(lam, near, dim=3)
    np.testing.assert_allclose(P4, closed, rtol=6e-4, atol=0)
    np.testing.assert_allclose(mu4, lam ** -0.5, rtol=2.5e-4, atol=0)
    # incompressible plane-stress reduction (lambda3 = 1/det F2) reproduces it exactly
    # (measured 1e-15)
    P5, _ = uniaxial_test(lam, SILICONE, dim=2, variant="incompressible")
    np.testing.assert_allclose(P5, closed, rtol=1e-12, atol=0)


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
    # Newton tolerance 1e-10 (units of the length scale; measured 5e-12 in 2D, 2.4e-11 in 3D)
    assert np.max(np.abs(u - exact)) < 1e-10 * np.max(np.abs(exact))


def test_mesh_convergence_rate_of_particle_reaction():
    # two particles in a free sheet (no corner singularities: the clamp-free corners are
    # absent), particle 1 pushed 0.01R along the row; error of the reaction vs a 4x finer
    # mesh.  P2 on P2-curved holes: the reaction (an energy-type functional) converges like
    # h^(2p) = h^4 for smooth solutions, limited to ~h^3 by the quadratic geometry: we see
    # 3.14 (pairwise 3.40, 2.87) and require 3 +- 0.3 (P1 would give ~2, an exact geometry
    # ~4).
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
    assert abs(slope - 3.0) < 0.3, (err, slope)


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
    # mesh error ~0.4% (h = R/2 vs R/3); measured -0.026% (nu 0.49) and -0.074% (0.4999):
    # 0.2% tolerance.  At nu = 0.4999 this is also the no-locking check at the
    # incompressible limit.
    mat = MooneyRivlin(SILICONE.C10, SILICONE.C01, nu=nu)
    G = mat.G
    Finf = 24 * math.pi * G * R * (1 - nu) / (5 - 6 * nu)
    K40 = _block_stiffness(40, mat)
    K80 = _block_stiffness(80, mat)
    assert K40[0, 0] > K80[0, 0] > Finf               # walls stiffen, less when farther
    extrap = 2 * K80[0, 0] - K40[0, 0]
    assert abs(extrap / Finf - 1) < 0.002, extrap / Finf
    # rotation: torque = 8 pi G R^3 theta for any nu (wall effect ~ (R/L)^3: < 0.1%);
    # mesh error ~1% at h = R/2 (measured +0.99% both)
    assert abs(K80[3, 3] / (8 * math.pi * G * R ** 3) - 1) < 0.015
    # isotropy of the condensed stiffness (cube symmetry; measured 1.8e-4 translation, 3.2e-4
    # rotation)
    np.testing.assert_allclose(np.diag(K80)[:3], K80[0, 0], rtol=5e-4, atol=0)
    np.testing.assert_allclose(np.diag(K80)[3:6], K80[3, 3], rtol=1e-3, atol=0)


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
    assert 1.0 < k_inc / k49 < 1.06             # (measured 1.036)
    assert abs(k_inc / k_inc_fine - 1) < 7e-4   # stable under refinement (measured 2.3e-4)
    k_p1 = _block_stiffness(12, near, h=1.0, formulation="displacement", order=1)[0, 0]
    assert k_p1 > 30 * k_inc_fine               # the locking element is far too stiff (x112)


@pytest.mark.parametrize("theta", [0.02, 0.5])
def test_cantilever_end_moment_vs_elastica(theta):
    # pure end moment M: the elastica is a circular arc, rotation theta(x) = M x/(E I) exactly
    # at any rotation.  The moment enters through a rigid particle 10R from the free end of a
    # 60R x 4R strip (rotation measured at the particle, arm 50R from the clamp).  Errors:
    # the rigid inclusion's neighbourhood (~R/arm = 2%), the thickness/curvature coupling at
    # 0.5 rad (kappa W ~ 0.04: < 0.2%).  Observed +0.75% (small) and +0.83% (0.5 rad): 2%;
    # the end face -0.47% and -0.39%: 1%.
    L, W, T = 60 * R, 4 * R, 3 * R
    xp = L / 2 - 10 * R
    m = fem.FEMMechanics(fem.Strip(L, W, T), mf.Particles([[xp, 0, 0]], radius=R), SILICONE,
                         dim=2, bc="clamped", maxh=R, h_particle=R / 3)
    E = 2 * SILICONE.G * (1 + SILICONE.nu)      # plane stress with sigma33 = 0 solved
    EI = E * T * W ** 3 / 12
    arm = xp + L / 2
    M = theta * EI / arm
    q = equilibrium(m, T=[[0.0, 0.0, M]], steps=1 if theta < 0.1 else 2)
    assert abs(q[2] / theta - 1) < 0.02
    # the end face beyond the particle is unloaded: it rotates with the particle (ccw +)
    obs = m.observables(q)
    assert abs(math.radians(obs["bending_angle"]) / theta - 1) < 0.01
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
    # (measured 1.5e-7)
    scale = np.abs(K).max(axis=0)
    assert np.max(np.abs(Kfd - K) / scale) < 4e-7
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
        # (measured 1.3e-8 and 1.1e-8)
        assert np.max(np.abs(col - K[:, k])) < 4e-8 * np.abs(K[:, k]).max()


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
    lc = stable_range(SILICONE.C10, SILICONE.C01)[0]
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


# ---------------------------------------------------------------------------------------
# solver machinery: static condensation, chord Newton, predictor, caching, symmetry
# ---------------------------------------------------------------------------------------
def _row_model(**kw):
    p = mf.Particles.row(3, "0.5 R", radius=R)
    return fem.FEMMechanics(fem.Strip(10 * R, 4 * R, 3 * R), p, SILICONE, dim=2, bc="free", **kw)


def test_condensed_extension_fields_are_the_derivative_of_the_solution():
    # 2D sigma33: the discontinuous lambda3 dofs are condensed out of the factorised system
    # (they are ~40% of the unknowns) and recovered element by element.  The extension
    # fields Z (the Newton predictor u(q + dq) ~ u(q) + Z dq), including their lambda3
    # part, must be du/dq: central differences with h = 1e-4 R agree to O(h^2) ~ 1e-8 plus
    # Newton noise 1e-10/h ~ 1e-6 of the largest entry (measured 9.6e-7; a Z without the
    # local part, or from a stale tangent, is off by O(1)).
    m = _row_model()
    assert m.info["condensed_local_dofs"] > 0.3 * m.info["ndof"]
    q = 0.5 * np.array([-0.05 * R, 0.02 * R, 0.1, 0.03 * R, -0.04 * R, -0.05])
    m.internal(q)
    Z = m._last["Z"]
    s = m._scale
    for k in (0, 2, 4):
        h = 1e-4 * s[k]
        e = np.zeros(m.n)
        e[k] = h
        m.internal(q + e)
        up = m._vec().copy()
        m.internal(q - e)
        um = m._vec().copy()
        dudq = (up - um) / (2 * h / s[k])
        assert np.max(np.abs(dudq - Z[:, k])) < 3e-6 * np.max(np.abs(Z[:, k]))
        assert np.max(np.abs(dudq[~m._cfree & m._free])) > 0      # lambda3 part is there


def test_solvers_and_history_give_the_same_answer():
    # UMFPACK (the "auto" choice for small systems) and NGSolve's sparse Cholesky factorise
    # the same condensed tangent: f and K agree to the Newton tolerance (1e-10 R: 1e-8
    # relative with margin).  A warm model that reached q through a sequence of states
    # (chord steps on the factorisation of the previous state, then one factorisation at
    # the solution for K) gives the same f and K as a fresh one.
    q = 0.5 * np.array([-0.05 * R, 0.02 * R, 0.1, 0.03 * R, -0.04 * R, -0.05])
    a = _row_model(solver="umfpack")
    b = _row_model(solver="sparsecholesky")
    assert a.info["solver"] == "umfpack" and _row_model().info["solver"] == "umfpack"
    for k in range(1, 6):
        fa, Ka = a.internal(q * k / 5)
    f0 = a.stats["factorizations"]
    a.internal(q * 1.01)      # a small step: chord steps + one factorisation at the solution
    assert a.stats["factorizations"] - f0 <= 2
    fb, Kb = b.internal(q)
    np.testing.assert_allclose(fa, fb, rtol=0, atol=1e-8 * np.abs(fb).max())
    np.testing.assert_allclose(Ka, Kb, rtol=0, atol=1e-8 * np.abs(Kb).max())
    # the lazy variant skips the condensation; asking for K later computes it there
    c = _row_model()
    f_lazy, K_lazy = c.internal(q, tangent=False)
    assert K_lazy is None
    np.testing.assert_allclose(f_lazy, fb, rtol=0, atol=1e-8 * np.abs(fb).max())
    fc, Kc = c.internal(q)
    np.testing.assert_allclose(Kc, Kb, rtol=0, atol=1e-8 * np.abs(Kb).max())
    assert c.stats["cache_hits"] >= 1


def test_recovers_after_a_failed_solve():
    # a jump that inverts elements (particle 1 pushed 0.6 R into a 0.5 R gap) must fail
    # cleanly: first from the last state, then from the nearest solved one (q1, not the
    # last, q2).  The next small step must start again from a good state with that state's
    # own predictor (before the fix the restart condensed with a tangent of the failed
    # attempt: every later predictor inverted elements).  Compared with a fresh model at
    # the Newton tolerance (1e-10 R: 1e-8 relative with margin).
    m = _row_model()
    q1 = np.zeros(m.n)
    q1[0] = -0.01 * R
    m.internal(q1)
    q2 = q1.copy()
    q2[4] = 0.05 * R
    m.internal(q2)
    bad = q1.copy()
    bad[0] = -0.6 * R
    with pytest.raises(fem.MechanicsConvergenceError):
        m.internal(bad)
    q3 = q1.copy()
    q3[3] = 0.01 * R
    f, K = m.internal(q3)
    f_ref, K_ref = _row_model().internal(q3)
    np.testing.assert_allclose(f, f_ref, rtol=0, atol=1e-8 * np.abs(f_ref).max())
    np.testing.assert_allclose(K, K_ref, rtol=0, atol=1e-8 * np.abs(K_ref).max())
    # its predictor is the derivative at q3: a tiny further step converges at once
    q4 = q3.copy()
    q4[3] += 1e-4 * R
    m.internal(q4)
    assert m.stats["last_newton"] <= 3


@pytest.mark.parametrize("floor", [None, "auto"])
def test_branch_guard_rejects_a_collapsed_solution(floor):
    # a Newton "solution" with a locally collapsed element (smallest stretch far below the
    # predictor's while the correction is as large as the step) is rejected, by the branch
    # guard, and first by the law's floor (the stretch 0.653 where the paper's law's
    # uniaxial stress returns to zero) when that is on; an ordinary solve passes
    m = _row_model(stretch_floor=floor)
    q = np.zeros(m.n)
    q[0] = -0.01 * R
    m.internal(q)
    newton = m._newton

    def collapsing_newton():
        its = newton()
        v = m._vec()
        # move the displacement dofs of one vertex next to particle 1 by 0.4 R: the
        # elements around it are squeezed far below the stable range
        X1 = m.X0[1] / m.ell
        best = min(range(m.mesh.nv), key=lambda i: abs(np.linalg.norm(
            np.array(m.mesh.vertices[i].point[:2]) - X1[:2]) - 1.15))
        dofs = m.fes.GetDofNrs(m._ngs.NodeId(m._ngs.VERTEX, best))
        v[dofs[0]] += 0.4
        return its

    m._newton = collapsing_newton
    q2 = q.copy()
    q2[0] = -0.02 * R
    assert (m.stretch_floor is None) == (floor is None)
    msg = "left the solution branch" if floor is None else "below the law's floor 0.653"
    with pytest.raises(fem.MechanicsConvergenceError, match=msg):
        m._solve_at(q2 / m._scale)
    del m._newton
    m.internal(q2)                       # the genuine solution passes
    assert m.observables(q2)["min_stretch"] > 0.9


def test_symmetric_model_matches_the_full_model():
    # mirror symmetry about y = 0 (2D) / y = 0 and z = 0 (3D) for a row on the axis under
    # axial loads: the meshed half (quarter) with one DOF (U_x) per particle.  Its f and K
    # are those of the full model in the U_x DOFs up to the mesh difference (measured:
    # 0.06-0.3% at these sizes; 1% tolerance); the kinematics and observables follow the
    # mirror images.
    p = mf.Particles.row(3, "1 R", radius=R)
    geo = fem.Strip(12 * R, 4 * R, 3 * R)
    for dim, kw in ((2, {}), (3, dict(maxh=3 * R, h_particle=R))):
        full = fem.FEMMechanics(geo, p, SILICONE, dim=dim, bc="clamped", **kw)
        sym = fem.FEMMechanics(geo, p, SILICONE, dim=dim, bc="clamped", symmetric=True, **kw)
        assert sym.n == 3 and sym.info["ndof"] < 0.6 * full.info["ndof"] / (dim - 1)
        qs = np.array([0.03, -0.05, 0.02]) * R
        qf = np.zeros(full.n)
        idx = [full.ndof_p * a for a in range(3)]
        qf[idx] = qs
        ff, Kf = full.internal(qf)
        fs, Ks = sym.internal(qs)
        np.testing.assert_allclose(fs, ff[idx], rtol=0, atol=0.01 * np.abs(ff).max())
        np.testing.assert_allclose(Ks, Kf[np.ix_(idx, idx)], rtol=0, atol=0.01 * np.abs(Kf).max())
        np.testing.assert_allclose(sym.particle_positions(qs), full.particle_positions(qf))
        os_, of = sym.observables(qs), full.observables(qf)
        assert os_["bending_angle"] == 0.0
        assert abs(os_["length_change"] / of["length_change"] - 1) < 0.01
        assert abs(os_["end_distance_change"] / of["end_distance_change"] - 1) < 0.01
        pts = np.array([[2 * R, 1.5 * R, 0.5 * R], [2 * R, -1.5 * R, -0.5 * R]])
        us = sym.displacement(qs, pts)
        np.testing.assert_allclose(us[1, 1:], -us[0, 1:])                 # mirror image
        # the full 3D mesh is itself not mirror symmetric: its values at the two mirror
        # points differ by 1.5% of the largest component here, hence 3%
        np.testing.assert_allclose(us, full.displacement(qf, pts), rtol=0,
                                   atol=0.03 * np.abs(us).max())
    F = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    np.testing.assert_allclose(sym.generalized_load(qs, F, None), [1, 2, 3])
    with pytest.warns(RuntimeWarning, match="symmetry"):
        sym.generalized_load(qs, F + [[0, 0.5, 0], [0, 0, 0], [0, 0, 0]], None)
    with pytest.raises(ValueError, match="x axis"):
        fem.FEMMechanics(geo, mf.Particles([[0, 0.5 * R, 0]], radius=R), dim=2, symmetric=True)
    tri = fem.Outline(np.array([[-5, -2], [5, 0], [-5, 3]]) * R, thickness=3 * R)
    with pytest.raises(ValueError, match="symmetric about y = 0"):
        fem.FEMMechanics(tri, mf.Particles([[-2 * R, 0, 0]], radius=R), symmetric=True)
