"""Validation tools for the FEM matrix (used by tests and benchmarks; product code does not
import this module).

* :func:`equilibrium` -- the state of a mechanics model under *dead* particle forces and
  torques (Newton with load stepping): rigid-sphere and cantilever closed forms.
* :func:`uniaxial_test` -- homogeneous uniaxial stress of a unit bar through the FEM's
  own energy code, against the law's closed-form nominal stress.
"""
from __future__ import annotations

import numpy as np

from ..errors import MechanicsConvergenceError
from ..mechanics.fem.laws import energy_density, law_constants


def equilibrium(model, F=None, T=None, steps=1, tol=1e-8, max_iter=30, q_start=None):
    """q with f_int(q) = generalized_load(q, F, T) for fixed particle forces F (N, 3) and
    torques T (N, 3), by Newton on q with load stepping (``steps`` equal increments).
    Returns q (SI).  The torque's dependence on a 3D rotation vector is not linearised
    (exact in 2D)."""
    N = model.N
    F = np.zeros((N, 3)) if F is None else np.asarray(F, float).reshape(N, 3)
    T = np.zeros((N, 3)) if T is None else np.asarray(T, float).reshape(N, 3)
    q = model.q0.copy() if q_start is None else np.asarray(q_start, float).copy()
    s = model._scale
    for k in range(1, steps + 1):
        lam = k / steps
        for it in range(max_iter):
            f, K = model.internal(q)
            g = f - lam * model.generalized_load(q, F, T)
            dq = np.linalg.solve(K, -g)
            q = q + dq
            if np.max(np.abs(dq / s)) < tol:
                break
        else:
            raise MechanicsConvergenceError(f"dead-load equilibrium: no convergence in load step {k}")
    return q


def uniaxial_test(stretches, material="silicone", law="auto", dim=3, variant=None,
                  order=2, maxh=0.5):
    """Homogeneous uniaxial stress of a unit bar through the FEM energy code.

    Symmetry conditions u_x = 0 on x = 0, u_y = 0 on y = 0 (u_z = 0 on z = 0), prescribed u_x
    = (l - 1) on x = 1, all else traction-free: the exact solution is homogeneous and lies in
    the FE space.  Returns (nominal stress P (Pa) per stretch, lateral stretch per stretch);
    P = reaction / reference area (virtual work with the x-unit field on x = 1).
    Stretches are solved in order of |l - 1| (continuation from the reference).
    """
    import ngsolve as ngs
    from netgen.occ import Box, OCCGeometry, Pnt, WorkPlane, X, Y, Z

    mat = law_constants(material, law)
    G = mat.G
    k = mat.K / G
    if variant is None:
        variant = "mixed" if dim == 3 else "sigma33"
    if dim == 3:
        shape = Box(Pnt(0, 0, 0), Pnt(1, 1, 1))
        shape.faces.Min(X).name, shape.faces.Max(X).name = "x0", "x1"
        shape.faces.Min(Y).name, shape.faces.Min(Z).name = "y0", "z0"
        mesh = ngs.Mesh(OCCGeometry(shape).GenerateMesh(maxh=maxh))
        V = ngs.VectorH1(mesh, order=order, dirichletx="x0|x1", dirichlety="y0", dirichletz="z0")
    else:
        f = WorkPlane().Rectangle(1, 1).Face()
        f.edges.Min(X).name, f.edges.Max(X).name, f.edges.Min(Y).name = "x0", "x1", "y0"
        mesh = ngs.Mesh(OCCGeometry(f, dim=2).GenerateMesh(maxh=maxh))
        V = ngs.VectorH1(mesh, order=order, dirichletx="x0|x1", dirichlety="y0")
    compound = (dim == 3 and variant == "mixed") or (dim == 2 and variant == "sigma33")
    if compound:
        fes = V * (ngs.H1(mesh, order=order - 1) if dim == 3 else ngs.L2(mesh, order=order - 1))
        (u, e), _ = fes.TnT()
    else:
        fes = V
        u, _ = fes.TnT()
        e = None
    W = energy_density(ngs, ngs.Grad(u), e, mat, k, dim, variant)
    a = ngs.BilinearForm(fes, symmetric=False)
    a += ngs.Variation(W.Compile() * ngs.dx)
    gf = ngs.GridFunction(fes)
    uf = gf.components[0] if compound else gf
    if compound and dim == 2:
        gf.components[1].Set(1.0)
    ex = [ngs.CF(1.0)] + [ngs.CF(0.0)] * (dim - 1)
    gx = ngs.GridFunction(fes)
    (gx.components[0] if compound else gx).Set(ngs.CF(tuple(ex)), ngs.BND,
                                               definedon=mesh.Boundaries("x1"))
    fd = fes.FreeDofs()
    freemask = np.array([fd[i] for i in range(fes.ndof)])
    x1mask = np.abs(gx.vec.FV().NumPy()) > 0
    res = gf.vec.CreateVector()
    lam_arr = np.asarray(stretches, float)
    P = np.zeros_like(lam_arr)
    lat = np.zeros_like(lam_arr)
    ref = gf.vec.FV().NumPy().copy()
    inv_type = "umfpack"  # robust for the small saddle-point systems here

    def solve_to(lam):
        v = gf.vec.FV().NumPy()
        v[x1mask & ~freemask] = (lam - 1.0) * gx.vec.FV().NumPy()[x1mask & ~freemask]
        for it in range(40):
            a.AssembleLinearization(gf.vec)
            a.Apply(gf.vec, res)
            du = gf.vec.CreateVector()
            du.data = a.mat.Inverse(fd, inverse=inv_type) * res
            d = du.FV().NumPy()
            d[~freemask] = 0.0
            v -= d
            if np.max(np.abs(d)) < 1e-12:
                return
        raise MechanicsConvergenceError(f"uniaxial test: no convergence at stretch {lam}")

    # two branches (compression, tension) from the reference, stretch increments <= 0.05,
    # predictor: the homogeneous state scaled to the new stretch
    for branch in (np.nonzero(lam_arr < 1.0)[0], np.nonzero(lam_arr >= 1.0)[0]):
        if not len(branch):
            continue
        gf.vec.FV().NumPy()[:] = ref
        order_b = branch[np.argsort(np.abs(lam_arr[branch] - 1.0))]
        cur = 1.0
        for idx in order_b:
            target = lam_arr[idx]
            nsub = max(1, int(np.ceil(abs(target - cur) / 0.05)))
            for s_ in range(1, nsub + 1):
                new = cur + (target - cur) * s_ / nsub
                prev = cur + (target - cur) * (s_ - 1) / nsub
                if prev != 1.0:
                    v = gf.vec.FV().NumPy()
                    v[:] = ref + (v - ref) * (new - 1.0) / (prev - 1.0)
                solve_to(new)
            cur = target
            a.Apply(gf.vec, res)
            P[idx] = float(np.dot(res.FV().NumPy(), gx.vec.FV().NumPy())) * G
            pt = mesh(1.0, 1.0, 1.0) if dim == 3 else mesh(1.0, 1.0)
            lat[idx] = 1.0 + float(uf(pt)[1])
    return P, lat
