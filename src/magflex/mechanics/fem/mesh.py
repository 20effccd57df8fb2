"""Mesh and finite-element spaces of the FEM matrix (mixed into
:class:`~magflex.mechanics.fem.model.FEMMechanics`): admissibility of the particles, the
Netgen OCC geometry with spherical (3D) or circular (2D) holes and local refinement in
gaps and thin layers, the spaces with their Dirichlet regions, and the affine bases that
turn rigid particle motions into Dirichlet data."""
from __future__ import annotations

import numpy as np

from ...errors import OverlapError
from ...geometry import point_polygon
from ...validate import fail
from .laws import energy_density
from .common import MIN_CLEARANCE, MIN_GAP, UMFPACK_MAX_DOFS


class MeshMixin:
    """Mesh, spaces and Dirichlet bases; see the module docstring."""

    def _check_particles(self, X0, R):
        geo, dim = self.geometry, self.dim
        T = geo.thickness
        for i in range(self.N):
            c, r = X0[i], R[i]
            inside, d, _ = point_polygon(geo.polygon, c[:2])
            if not inside:
                fail(f"particles.positions[{i}]", "inside the matrix outline",
                     f"centre ({c[0]:.6g}, {c[1]:.6g}) m outside the polygon")
            if dim == 2 and abs(c[2]) > 1e-6 * r:
                fail(f"particles.positions[{i}]",
                     "in the mid-plane z = 0 for the plane-stress model (dim=2)", c.tolist())
            clear = min(d - r, 0.5 * T - abs(c[2]) - r)
            if clear < 0:
                fail(f"particles.positions[{i}]", "inside the matrix (the sphere crosses the outer "
                     "surface)", f"centre {c.tolist()} m with clearance {clear:.4g} m")
            if clear < MIN_CLEARANCE * r:
                fail(f"particles.positions[{i}]",
                     f"at least {MIN_CLEARANCE} R = {MIN_CLEARANCE * r:.4g} m from the matrix surface "
                     "(thinner layers cannot be meshed reasonably)",
                     f"clearance {clear:.4g} m")
        for i in range(self.N):
            for j in range(i + 1, self.N):
                g = np.linalg.norm(X0[i] - X0[j]) - R[i] - R[j]
                if g <= 0:
                    raise OverlapError(f"particles {i} and {j} overlap: surface gap {g:.6g} m; "
                                       "particles need a positive gap")
                if g < MIN_GAP * min(R[i], R[j]):
                    fail(f"gap between particles {i} and {j}",
                         f"at least {MIN_GAP} R = {MIN_GAP * min(R[i], R[j]):.4g} m for the FEM mesh",
                         f"{g:.4g} m")

    def _check_symmetric(self, X0, R):
        geo, dim = self.geometry, self.dim
        P = geo.polygon
        scale = float(np.max(np.abs(P)))
        mirrored = P * np.array([1.0, -1.0])
        # every mirrored vertex must be a vertex of the outline (mirror symmetry about y = 0)
        d = np.min(np.linalg.norm(mirrored[:, None, :] - P[None, :, :], axis=2), axis=1)
        if np.max(d) > 1e-9 * scale:
            fail("geometry", "symmetric about y = 0 for symmetric=True", repr(geo))
        for i in range(self.N):
            off = np.abs(X0[i, 1:3] if dim == 3 else X0[i, 1:2])
            if np.max(off) > 1e-9 * R[i]:
                fail(f"particles.positions[{i}]",
                     "on the x axis (y = 0" + (", z = 0" if dim == 3 else "") + ") for symmetric=True",
                     X0[i].tolist())
        if self.bc == "clamped-all":
            fail("bc", "not 'clamped-all' for symmetric=True (set_outer_motion needs the whole "
                 "outer surface)", self.bc)

    def _build_mesh(self, Xn, Rn, grading):
        ngs = self._ngs
        from netgen.meshing import MeshingParameters, Pnt as MPnt
        from netgen.occ import Axes, Box, OCCGeometry, Pnt, Sphere, WorkPlane, X, Z

        geo, dim, ell = self.geometry, self.dim, self.ell
        # Netgen's meshes are chaotic in their input: centres one ulp apart (a design file's
        # "mm" against metres) gave another mesh and a calibration 3.5e-4 apart.  Rounded to
        # 1e-12 (in units of the radius) the same design always gets the same mesh.
        Xn, Rn = np.round(Xn, 12), np.round(Rn, 12)
        Pg = np.round(geo.polygon / ell, 12)
        T = round(geo.thickness / ell, 12)
        xlo, xhi = Pg[:, 0].min(), Pg[:, 0].max()
        tol = 1e-9 * max(1.0, xhi - xlo)
        M = Pg.shape[0]
        names = []
        for k in range(M):
            a, b = Pg[k], Pg[(k + 1) % M]
            if abs(a[0] - xlo) < tol and abs(b[0] - xlo) < tol:
                names.append("xmin")
            elif abs(a[0] - xhi) < tol and abs(b[0] - xhi) < tol:
                names.append("xmax")
            else:
                names.append("side")
        self._has_ends = ("xmin" in names, "xmax" in names)
        need = {"clamped": (True, False), "clamped-both": (True, True), "sliding": (True, True)}
        if self.bc in need:
            for want, have, nm in zip(need[self.bc], self._has_ends, ("x_min", "x_max")):
                if want and not have:
                    fail("bc", f"compatible with the outline: bc={self.bc!r} needs an outline edge "
                         f"on x = {nm}", self.bc)
        hp = self.h_particle / ell
        hmax = self.maxh / ell
        if dim == 2:
            wp = WorkPlane()
        else:
            wp = WorkPlane(Axes((0, 0, -T / 2), n=Z, h=X))
        wp.MoveTo(*Pg[0])
        for k in range(1, M):
            wp.LineTo(*Pg[k], name=names[k - 1])
        wp.LineTo(*Pg[0], name=names[M - 1])
        face = wp.Face()
        ylo, yhi = Pg[:, 1].min(), Pg[:, 1].max()
        if dim == 2:
            body = face
            for i in range(self.N):
                c = WorkPlane().Circle(Xn[i, 0], Xn[i, 1], Rn[i]).Face()
                c.edges.name = f"p{i}"
                c.edges.maxh = hp
                body = body - c
            if self.symmetric:   # keep y >= 0; the cut edges are the mirror plane
                half = WorkPlane().MoveTo(xlo - 1.0, 0.0).Rectangle(xhi - xlo + 2.0, yhi + 1.0).Face()
                body = body * half
                for e in body.edges:
                    if abs(e.center.y) < tol and e.name not in [f"p{i}" for i in range(self.N)]:
                        e.name = "symy"
            body.faces.name = "matrix"
            occ = OCCGeometry(body, dim=2)
        else:
            body = face.Extrude(T)
            for f in body.faces:
                cx = f.center.x
                if abs(cx - xlo) < tol and "xmin" in names:
                    f.name = "xmin"
                elif abs(cx - xhi) < tol and "xmax" in names:
                    f.name = "xmax"
                else:
                    f.name = "side"
            for i in range(self.N):
                s = Sphere(Pnt(*Xn[i]), Rn[i])
                s.faces.name = f"p{i}"
                s.faces.maxh = hp
                body = body - s
            if self.symmetric:   # keep y >= 0, z >= 0; the cut faces are the mirror planes
                quarter = Box(Pnt(xlo - 1.0, 0.0, 0.0), Pnt(xhi + 1.0, yhi + 1.0, T))
                body = body * quarter
                pn = [f"p{i}" for i in range(self.N)]
                for f in body.faces:
                    if f.name in pn:
                        continue
                    c = f.center
                    if abs(c.y) < tol:
                        f.name = "symy"
                    elif abs(c.z) < tol:
                        f.name = "symz"
            body.solids.name = "matrix"
            occ = OCCGeometry(body)
        mp = MeshingParameters(maxh=hmax, grading=grading)
        for pt in self._contact_refinement(Pg, T):   # the faces that close on an obstacle
            mp.RestrictH(MPnt(*pt), self.h_contact / ell)
        # refinement in the gaps and in thin layers to the outer surface
        for i in range(self.N):
            for j in range(i + 1, self.N):
                dvec = Xn[j] - Xn[i]
                dist = np.linalg.norm(dvec)
                g = dist - Rn[i] - Rn[j]
                if g < 2.0 * max(Rn[i], Rn[j]):
                    u = dvec / dist
                    a, b = Xn[i] + Rn[i] * u, Xn[j] - Rn[j] * u
                    mp.RestrictHLine(MPnt(*a), MPnt(*b), min(hp, g / 3.0))
            _, d, near = point_polygon(Pg, Xn[i, :2])
            targets = [np.array([near[0], near[1], Xn[i, 2]])]
            if dim == 3:
                targets += [np.array([Xn[i, 0], Xn[i, 1], T / 2]), np.array([Xn[i, 0], Xn[i, 1], -T / 2])]
            for tpt in targets:
                dv = tpt - Xn[i]
                dist = np.linalg.norm(dv)
                clear = dist - Rn[i]
                if clear < 2.0 * Rn[i] and dist > 0:
                    a = Xn[i] + Rn[i] * dv / dist
                    mp.RestrictHLine(MPnt(*a), MPnt(*tpt), min(hp, clear / 3.0))
        self.mesh = ngs.Mesh(occ.GenerateMesh(mp=mp))
        self.mesh.Curve(max(self.order, 2))
        self._xbounds = (xlo, xhi)

    def _build_spaces(self):
        ngs, mesh, dim, bc = self._ngs, self.mesh, self.dim, self.bc
        pnames = "|".join(f"p{i}" for i in range(self.N))
        outer = {"free": [], "clamped": ["xmin"], "clamped-both": ["xmin", "xmax"],
                 "sliding": ["xmin"], "clamped-all": ["xmin", "xmax", "side"]}[bc]
        bnds = set(mesh.GetBoundaries())
        outer = [b for b in outer if b in bnds]
        dirichlet = "|".join([pnames] * bool(pnames) + outer)
        kw = {"dirichlet": dirichlet} if dirichlet else {}
        # sliding: the x_max end face moves along x only (no transverse motion)
        ylist = (["xmax"] if bc == "sliding" and "xmax" in bnds else []) + (["symy"] if self.symmetric else [])
        zlist = (["xmax"] if bc == "sliding" and "xmax" in bnds else []) + (["symz"] if self.symmetric else [])
        if ylist:
            kw["dirichlety"] = "|".join(ylist)
        if zlist and dim == 3:
            kw["dirichletz"] = "|".join(zlist)
        V = ngs.VectorH1(mesh, order=self.order, **kw)
        if dim == 3 and self.variant == "mixed":
            fes = V * ngs.H1(mesh, order=self.order - 1)
        elif dim == 2 and self.variant == "sigma33":
            fes = V * ngs.L2(mesh, order=max(self.order - 1, 0))
        else:
            fes = V
        self.fes = fes
        self._compound = fes is not V
        r0 = fes.Range(0) if self._compound else range(fes.ndof)
        self._udofs = slice(r0.start, r0.stop)   # displacement dofs
        freedofs = ngs.BitArray(fes.FreeDofs())
        self.freedofs = freedofs
        self.gf = ngs.GridFunction(fes)
        self.ufield = self.gf.components[0] if self._compound else self.gf
        if self._compound and self.variant == "sigma33":
            self.gf.components[1].Set(1.0)
        nd = fes.ndof
        free = np.array([freedofs[i] for i in range(nd)], dtype=bool)
        self._free = free
        self._dir = ~free
        # static condensation of the element-local dofs (2D: the discontinuous lambda3
        # field, ~40% of the unknowns): the sparse factorisation only sees the coupling
        # dofs; the local ones follow element by element (exact, same discrete solution)
        local = np.array([fes.CouplingType(i) == ngs.COUPLING_TYPE.LOCAL_DOF for i in range(nd)],
                         dtype=bool)
        self._condensed = bool(local.any())
        self._local = local
        self._cfree = free & ~local              # dofs of the factorised system
        cfree = ngs.BitArray(freedofs)
        for i in np.nonzero(local)[0]:
            cfree.Clear(int(i))
        self._cfree_ba = cfree
        nfact = int(self._cfree.sum())
        if self.solver == "auto":
            self._solver_kind = "umfpack" if nfact <= UMFPACK_MAX_DOFS else "sparsecholesky"
        else:
            self._solver_kind = self.solver
        # energy
        k = self.K_bulk / self.G
        if self._compound:
            (u, e), _ = fes.TnT()
        else:
            u, _ = fes.TnT()
            e = None
        W = energy_density(ngs, ngs.Grad(u), e, self.matrix_law, k, dim, self.variant)
        tn = self.geometry.thickness / self.ell if dim == 2 else 1.0
        tn *= self._copies   # f and K of the whole body (symmetric: the meshed part x copies)
        a = ngs.BilinearForm(fes, symmetric=False, condense=self._condensed)
        a += ngs.Variation((tn * W).Compile() * ngs.dx)  # Compile: ~2.5x faster assembly
        self.a = a
        self._tn = tn
        self._add_contact_energy(a, u)
        self._res = self.gf.vec.CreateVector()
        self._tmp = self.gf.vec.CreateVector()
        self._tmp2 = self.gf.vec.CreateVector()
        self._tmp3 = self.gf.vec.CreateVector()
        self._inv = None
        self._inv_at = None   # u vector at which the factorised tangent was assembled
        self._inv_base = None
        self._mat_at = None   # u vector at which self.a.mat was assembled
        # Dirichlet index sets and affine basis vectors (values of X_j e_a, e_a on a region)
        self._pidx, self._pbasis = [], []
        for i in range(self.N):
            idx = self._region_dirichlet(f"p{i}")
            self._pidx.append(idx)
            self._pbasis.append(self._affine_basis(f"p{i}", idx))
        if outer:
            oreg = "|".join(outer)
            self._oidx = self._region_dirichlet(oreg)
            self._obasis = self._affine_basis(oreg, self._oidx)
        else:
            self._oidx, self._obasis = np.zeros(0, int), np.zeros((0, dim * (dim + 1)))
        # mode matrix columns are built per q (rotations make them q-dependent)
        self._ir_space = None

    def _region_dirichlet(self, region):
        ba = self.fes.GetDofs(self.mesh.Boundaries(region))
        mask = np.array([ba[i] for i in range(self.fes.ndof)], dtype=bool) & self._dir
        return np.nonzero(mask)[0]

    def _affine_basis(self, region, idx):
        """Columns: dofs (at idx) of the fields X_j e_a (j < dim) and e_a (a < dim) on region,
        ordered [a * (dim + 1) + j] with j = dim for the constant."""
        ngs, dim = self._ngs, self.dim
        coords = [ngs.x, ngs.y, ngs.z][:dim]
        g = ngs.GridFunction(self.fes)
        uf = g.components[0] if self._compound else g
        cols = []
        for a in range(dim):
            for j in range(dim + 1):
                val = coords[j] if j < dim else ngs.CF(1.0)
                comp = [ngs.CF(0.0)] * dim
                comp[a] = val
                g.vec[:] = 0.0
                uf.Set(ngs.CF(tuple(comp)), ngs.BND, definedon=self.mesh.Boundaries(region))
                cols.append(g.vec.FV().NumPy()[idx].copy())
        return np.array(cols).T if cols else np.zeros((len(idx), 0))

    def _affine_dofs(self, basis, Mmat, cvec):
        """Dof values of the affine field u(X) = M X + c from a region's basis."""
        dim = self.dim
        coef = np.zeros(dim * (dim + 1))
        for a in range(dim):
            coef[a * (dim + 1):a * (dim + 1) + dim] = Mmat[a]
            coef[a * (dim + 1) + dim] = cvec[a]
        return basis @ coef
