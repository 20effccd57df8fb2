"""Penalty contact of the FEM body's outer surface with rigid obstacles.

The same contact law as the rod network's (:mod:`magflex.robots.contact`), written on the
FEM's outer surface: a point X of the surface, deformed to x = X + u, at signed distance
d(x) from an obstacle (negative inside) stores the energy per unit reference area

    k_a e^2 phi(-d/e),  phi(s) = s^3/6 (0 <= s <= 1),  s^2/2 - s/2 + 1/6 (s > 1),

with e the ``smoothing`` depth (default 5 um) over which the stiffness ramps up, and the
pressure p = k_a e phi'(-d/e) >= 0 along the obstacle's outward normal n.  ``k_a`` (N/m^3)
is the rod's contact stiffness per unit length of contact line (default 100 E of the matrix)
spread over the body's thickness T: k_a = k_line / T, so a through-thickness contact of the
FEM body is as stiff as the rod's.  The energy joins the matrix's in the Newton solve (exact
tangent by NGSolve's symbolic linearisation), so the condensed forces and stiffness on the
particles include the contact.

Obstacles are objects with ``shape`` ("disc", "sphere", "cylinder", "box"), ``center`` (x, y)
m, ``radius`` or ``half`` (x, y half sizes) and ``angle``, and ``friction`` (the robots'
:class:`~magflex.robots.objects.RigidObject`).  In 2D (plane stress in the x-y plane) every
obstacle is its section by the plane, as for the rod network.  In 3D a sphere is a sphere
(centre in z = 0, the body's mid-plane), a disc or a cylinder a circular cylinder along z and
a box a prism along z: the body is thin (its thickness below the objects' sizes), so only
the sphere's curvature across the thickness matters.

Surfaces: the outer boundary except a clamped face (``side`` and ``xmax``; in 3D the top and
bottom faces are ``side`` too).  No self-contact: two parts of the FEM body pass through
each other (:func:`outline_self_overlap` lets a caller detect it).  Mirror-symmetric models
take no obstacles.

Reports (SI): per obstacle the normal force N = int p dA (the grip force summed over
obstacles), the net force on it F = -int p n dA, the contact area, and the hold force along a
unit direction e at fixed contact pressures, int p (n . e + mu |e - (n . e) n|) dA: a flat jaw
holds mu N (the rod network's formula, with the tangent part of e in place of t . e).
"""
from __future__ import annotations

import numpy as np

from ...validate import fail

SHAPES = ("disc", "sphere", "cylinder", "box")
DEFAULT_STIFFNESS_E = 100.0   # x Young's modulus: line stiffness, as the rod network's
DEFAULT_SMOOTHING = 5e-6      # m, as the rod network's (see magflex.robots.contact)
CONTACT_SURFACES = ("side", "xmax")


def check_obstacles(obstacles):
    obs = list(obstacles or ())
    for k, o in enumerate(obs):
        shape = getattr(o, "shape", None)
        if shape not in SHAPES:
            fail(f"obstacles[{k}]", f"a rigid object with shape one of {', '.join(SHAPES)}", shape)
    return obs


def _iff(ngs, c, a, b):
    return ngs.IfPos(c, a, b)


def signed_distance_cf(ngs, obstacle, x, dim, ell):
    """(d, n): signed distance (units of ell) and outward unit normal (dim components) of
    ``obstacle`` at the point coefficient function ``x`` (internal units)."""
    c = np.asarray(obstacle.center, float) / ell
    if obstacle.shape != "box":
        r = obstacle.radius / ell
        comps = [x[0] - c[0], x[1] - c[1]]
        if dim == 3:
            comps.append(x[2] if obstacle.shape == "sphere" else ngs.CF(0.0))
        v = ngs.CF(tuple(comps))
        rho = ngs.sqrt(ngs.InnerProduct(v, v))
        return rho - r, v / rho
    ca, sa = np.cos(obstacle.angle), np.sin(obstacle.angle)
    hx, hy = np.asarray(obstacle.half, float) / ell
    dx, dy = x[0] - c[0], x[1] - c[1]
    p0, p1 = ca * dx + sa * dy, -sa * dx + ca * dy        # box frame
    s0, s1 = _iff(ngs, p0, 1.0, -1.0), _iff(ngs, p1, 1.0, -1.0)
    q0, q1 = s0 * p0 - hx, s1 * p1 - hy
    corner = ngs.sqrt(q0 * q0 + q1 * q1)
    # outside a corner: the distance to it; else the nearest face's (inside: the larger q)
    d = _iff(ngs, q0, _iff(ngs, q1, corner, q0), _iff(ngs, q1, q1, _iff(ngs, q0 - q1, q0, q1)))
    n0 = _iff(ngs, q0, _iff(ngs, q1, s0 * q0 / corner, s0), _iff(ngs, q1, 0.0, _iff(ngs, q0 - q1, s0, 0.0)))
    n1 = _iff(ngs, q0, _iff(ngs, q1, s1 * q1 / corner, 0.0), _iff(ngs, q1, s1, _iff(ngs, q0 - q1, 0.0, s1)))
    comps = [ca * n0 - sa * n1, sa * n0 + ca * n1] + ([ngs.CF(0.0)] if dim == 3 else [])
    return d, ngs.CF(tuple(comps))


def ramp(ngs, s):
    """(phi(s), phi'(s)) of the module docstring as coefficient functions."""
    phi = _iff(ngs, s - 1.0, s * s / 2.0 - s / 2.0 + 1.0 / 6.0, _iff(ngs, s, s * s * s / 6.0, 0.0))
    dphi = _iff(ngs, s - 1.0, s - 0.5, _iff(ngs, s, s * s / 2.0, 0.0))
    return phi, dphi


class ContactMixin:
    """Obstacle contact for :class:`~magflex.mechanics.fem.model.FEMMechanics` (module
    docstring).  Needs ``_ngs``, ``mesh``, ``dim``, ``ell``, ``G``, ``geometry``,
    ``ufield``, ``_tn``."""

    def _init_contact(self, obstacles, stiffness, smoothing, h_contact):
        self.obstacles = check_obstacles(obstacles)
        if self.obstacles and self.symmetric:
            fail("obstacles", "none with symmetric=True (a contact need not keep the mirror)",
                 len(self.obstacles))
        E = 2.0 * self.G * (1.0 + self.matrix_law.nu)
        k_line = DEFAULT_STIFFNESS_E * E if stiffness is None else float(stiffness)
        if not (np.isfinite(k_line) and k_line > 0):
            fail("contact_stiffness", "a positive stiffness per length of contact line (N/m^2)", stiffness)
        self.contact_eps = float(smoothing)
        if not (np.isfinite(self.contact_eps) and self.contact_eps > 0):
            fail("contact_smoothing", "a positive length (m)", smoothing)
        self.contact_k_area = k_line / self.geometry.thickness    # N/m^3
        self.h_contact = self.h_particle if h_contact is None else float(h_contact)
        if not self.h_contact > 0:
            fail("h_contact", "a positive length (m)", h_contact)
        self._check_clear()

    def _check_clear(self):
        """Every obstacle clear of the body at rest: its section by the plane (the largest
        one of a sphere centred in it) outside the outline."""
        from ...geometry import point_polygon

        P = np.asarray(self.geometry.polygon, float)
        edges = np.roll(P, -1, axis=0) - P
        h = 0.25 * self.h_contact
        pts = np.vstack([P[k] + np.outer(np.linspace(0, 1, max(int(np.linalg.norm(e) / h), 2),
                                                     endpoint=False), e) for k, e in enumerate(edges)])
        for k, o in enumerate(self.obstacles):
            d = o.signed_distance(pts)[0]
            if d.min() < 0 or point_polygon(P, np.asarray(o.center, float))[0]:
                fail(f"obstacles[{k}] ({getattr(o, 'name', 'object')}).center",
                     f"clear of the body at rest (it overlaps the body by {max(-d.min(), 0):.4g} m)",
                     np.asarray(o.center).tolist())

    def _contact_refinement(self, Pg, T):
        """Points (internal units) where the mesh is refined to h_contact: the outline within
        one object size of an obstacle (the jaws' faces that close on it)."""
        pts = []
        if not self.obstacles:
            return pts
        M = len(Pg)
        h = self.h_contact / self.ell
        for k in range(M):
            a, b = Pg[k], Pg[(k + 1) % M]
            n = max(int(np.ceil(np.linalg.norm(b - a) / h)), 1)
            for s in np.linspace(0.0, 1.0, n + 1)[:-1]:
                P = a + s * (b - a)
                for o in self.obstacles:
                    size = (o.radius if o.radius is not None else float(np.max(o.half))) / self.ell
                    if np.linalg.norm(P - np.asarray(o.center) / self.ell) < 2.0 * size + 2.0 * h:
                        zs = (0.0,) if self.dim == 2 else (-T / 2, 0.0, T / 2)
                        pts += [(P[0], P[1], z) for z in zs]
                        break
        return pts

    def _contact_gap_cfs(self, u):
        """(s, n, obstacle) per obstacle: the penetration in units of the smoothing depth
        and the normal, at the deformed surface point X + u (u: trial function or field)."""
        ngs = self._ngs
        X = ngs.CF((ngs.x, ngs.y, ngs.z)[:self.dim])
        x = X + u
        en = self.contact_eps / self.ell
        out = []
        for o in self.obstacles:
            d, n = signed_distance_cf(ngs, o, x, self.dim, self.ell)
            out.append((-d / en, n, o))
        return out

    def _contact_ds(self):
        ngs = self._ngs
        have = set(self.mesh.GetBoundaries())
        names = [b for b in CONTACT_SURFACES if b in have]
        return ngs.ds(definedon=self.mesh.Boundaries("|".join(names)), bonus_intorder=2 * self.order + 4)

    def _add_contact_energy(self, a, u):
        """Add the penalty energy (internal units G ell^3) to the bilinear form ``a``."""
        if not self.obstacles:
            return
        en = self.contact_eps / self.ell
        kn = self.contact_k_area * self.ell / self.G
        for s, _, _ in self._contact_gap_cfs(u):
            phi, _ = ramp(self._ngs, s)
            a += self._ngs.Variation(self._tn * kn * en * en * phi * self._contact_ds())

    def _integrate_bnd(self, cf):
        ngs = self._ngs
        have = set(self.mesh.GetBoundaries())
        reg = self.mesh.Boundaries("|".join(b for b in CONTACT_SURFACES if b in have))
        val = ngs.Integrate(cf, self.mesh, ngs.BND, definedon=reg, order=3 * self.order + 6)
        return np.atleast_1d(np.asarray(val, float))

    def contact_report(self, q, direction=None):
        """Contacts at q (module docstring): ``normal_force`` (per obstacle, N),
        ``object_normal_force`` (their sum: the grip force), ``object_force`` (obstacles, 2) N,
        ``contact_area`` (per obstacle, m^2), ``n_active`` (obstacles touched) and, with a
        unit in-plane ``direction``, ``hold_force`` per obstacle (N, >= 0)."""
        ngs = self._ngs
        self._ensure(q)
        en = self.contact_eps / self.ell
        kn = self.contact_k_area * self.ell / self.G
        scale = self.G * self.ell ** 2 * self._tn       # internal pressure x area -> N
        e = None
        if direction is not None:
            e2 = np.asarray(direction, float)[:2]
            e2 = e2 / np.linalg.norm(e2)
            e = ngs.CF(tuple(list(e2) + [0.0] * (self.dim - 2)))
        N, F, A, H = [], [], [], []
        for s, n, o in self._contact_gap_cfs(self.ufield):
            _, dphi = ramp(ngs, s)
            p = kn * en * dphi
            vals = self._integrate_bnd(ngs.CF(tuple([p] + [p * n[c] for c in range(self.dim)] +
                                                    [ngs.IfPos(s, 1.0, 0.0)])))
            N.append(float(vals[0] * scale))
            F.append((-vals[1:3] * scale).tolist())
            A.append(float(vals[-1] * self.ell ** 2 * self._tn))
            if e is not None:
                ne = ngs.InnerProduct(n, e)
                tan = e - ne * n
                tnorm = ngs.sqrt(ngs.InnerProduct(tan, tan) + 1e-30)
                H.append(max(float(self._integrate_bnd(p * (ne + o.friction * tnorm))[0] * scale), 0.0))
        rep = {"normal_force": N, "object_normal_force": float(sum(N)), "total_normal_force": float(sum(N)),
               "object_force": F, "contact_area": A, "n_active": int(sum(v > 0 for v in N))}
        if e is not None:
            rep["hold_force"] = H
        return rep


def outline_self_overlap(segments, ignore_near=0.0):
    """True when two non-adjacent segments of a deformed outline (K, 2, 2) cross (a body
    passing through itself: the FEM has no self-contact).  Segments sharing an end point,
    or within ``ignore_near`` of sharing one, are not compared."""
    S = np.asarray(segments, float)
    if len(S) < 4:
        return False
    a, b = S[:, 0], S[:, 1]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    box = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    for i, j in zip(*np.nonzero(np.triu(box, 1))):
        ends = np.array([a[i], b[i]])[:, None] - np.array([a[j], b[j]])[None]
        if np.min(np.linalg.norm(ends, axis=2)) <= ignore_near:
            continue
        d1, d2 = b[i] - a[i], b[j] - a[j]
        den = d1[0] * d2[1] - d1[1] * d2[0]
        if den == 0.0:
            continue
        r = a[j] - a[i]
        t = (r[0] * d2[1] - r[1] * d2[0]) / den
        v = (r[0] * d1[1] - r[1] * d1[0]) / den
        if 0.0 < t < 1.0 and 0.0 < v < 1.0:
            return True
    return False
