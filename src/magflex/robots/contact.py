"""Contact of a rod network with rigid objects and between its arms: penalty forces on the
arms' centreline nodes, normal force and the Coulomb hold force.

Surfaces.  An arm's matrix surface is its centreline offset by half its in-plane width
(the planar rod's band); a node i of arm k at x_i has the gap g = d(x_i) - w_k/2 to an
object with signed distance d (:mod:`magflex.robots.objects`), and g = |x_i - x_j| -
(w_k + w_l)/2 to a node j of another arm l (the arm's band as a chain of discs: with nodes
h apart its envelope ripples by w/2 - sqrt(w^2/4 - h^2/4), 2 um for the default arms).
Node pairs of two arms that overlap at rest (where both are joined to the base) never
touch.

Penalty.  A node in contact (g < 0) carries the energy k_i e^2 phi(-g/e) with k_i =
``stiffness`` x its Voronoi length and phi(x) = x^3/6 (0 <= x <= 1), x^2/2 - x/2 + 1/6
(x > 1): the stiffness rises linearly from 0 to k_i over the first ``smoothing`` e of
penetration (default 5 um), then stays k_i.  A plain quadratic penalty jumps in stiffness
at g = 0: the equilibrium path then has a corner at contact onset, where arclength
continuation loses its way (it turned back onto the traced branch; so it still did with a
1 um ramp on the example gripper, whose jaw tips move 25 um per mT).  The normal force is
N_i = k_i e phi'(-g/e) >= 0 (= k_i (-g - e/2) once deeper than e: the surface is in effect
e/2 = 2.5 um further in; the example gripper's grip force at 100 mT is 1% lower with 5 um
than with 1 um).  ``stiffness`` (N/m^2, default 100 E of the matrix: the
body pressed on an object sinks in by f / (100 E) for a line force f, ~1e-4 of the arms' tip
compliance for the default strips) is a stiffness per unit length of contact line.  Energy,
forces and the tangent (exact, with the curvature term of the distance) go into the
network's ``internal``.

Friction.  The quasi-static closing is frictionless (the arms slide on the object as they
close; a Coulomb stick would make the grip depend on the loading path, which a
quasi-static field sweep does not resolve).  Friction enters the **hold force**: the largest
pull P along a unit direction e that the contacts resist with their normal forces held
fixed (jaws far stiffer in pressing than the pull changes it, to first order):

    P_max = sum_i N_i (n_i . e + mu |t_i . e|)

with n_i the object's outward normal at contact i, t_i its tangent and mu the object's
friction coefficient.  A flat jaw (n . e = 0) holds mu N.  P_max <= 0 means the normal forces
alone squeeze the object out (no hold).

Objects are held in place during the quasi-static closing (a symmetric grip puts no net
force on them; otherwise the floor or a holder carries it, reported as ``object_force``).
"""
from __future__ import annotations

import numpy as np

from ..validate import fail

DEFAULT_STIFFNESS_E = 100.0   # x the matrix's Young's modulus: the default penalty per length
DEFAULT_SMOOTHING = 5e-6      # m: the depth over which the penalty stiffness ramps up


def penalty(g, k, eps):
    """(E, dE/dg, d2E/dg2) of the smoothed penalty (module docstring) at gaps g < 0."""
    x = -np.asarray(g, float) / eps
    ramp = x <= 1.0
    E = np.where(ramp, x ** 3 / 6.0, x ** 2 / 2.0 - x / 2.0 + 1.0 / 6.0) * k * eps ** 2
    dE = -np.where(ramp, x ** 2 / 2.0, x - 0.5) * k * eps
    d2E = np.where(ramp, x, 1.0) * k
    return E, dE, d2E


class ContactModel:
    """Penalty contact of a network's arms with ``objects`` and (``arms=True``) with each
    other (module docstring)."""

    def __init__(self, objects=(), arms=True, stiffness=None, smoothing=DEFAULT_SMOOTHING):
        self.objects = list(objects)
        self.arms = bool(arms)
        self.eps = float(smoothing)
        if not self.eps > 0:
            fail("contact smoothing", "a positive length (m)", smoothing)
        self.stiffness = None if stiffness is None else float(stiffness)
        if self.stiffness is not None and not self.stiffness > 0:
            fail("contact stiffness", "a positive stiffness per length (N/m^2)", stiffness)
        self.net = None

    def attach(self, net):
        """Bind to a :class:`~magflex.mechanics.rod.network.RodNetwork` (it calls this)."""
        self.net = net
        E = 2.0 * net.mat.G * (1.0 + net.mat.nu)
        self.k_line = self.stiffness if self.stiffness is not None else DEFAULT_STIFFNESS_E * E
        self.J = [net.node_jacobian(k) for k in range(len(net.arms))]
        self.half = [a.width / 2 for a in net.arms]
        self.kn = []
        for r in net.rods:
            v = np.full(r.ne + 1, r.h)
            v[0] = v[-1] = r.h / 2
            self.kn.append(self.k_line * v)
        nodes0 = net.arm_nodes(net.q0)
        for obj in self.objects:
            for k, P in enumerate(nodes0):
                d = obj.signed_distance(P)[0] - self.half[k]
                if np.any(d < -1e-12 * net.arms[k].width):
                    fail(f"{obj.name}.center", f"clear of the body at rest ({obj.name} overlaps "
                         f"arm {net.arms[k].name!r} by {-d.min():.4g} m)", obj.center.tolist())
        # candidate arm-arm node pairs: apart at rest
        self.pairs = []
        if self.arms:
            for a in range(len(nodes0)):
                for b in range(a + 1, len(nodes0)):
                    D = np.linalg.norm(nodes0[a][:, None] - nodes0[b][None], axis=2)
                    ok = D > (self.half[a] + self.half[b]) * (1 + 1e-9)
                    self.pairs.append((a, b, ok))

    # -- the contacts at q --------------------------------------------------------------------
    def _contacts(self, q):
        """Every active contact: dicts with arm, node, other ('object' index or arm), gap g,
        normal n (from the other body towards the node), stiffness, and the curvature H."""
        nodes = self.net.arm_nodes(q)
        out = []
        for k, P in enumerate(nodes):
            for o, obj in enumerate(self.objects):
                d, n, H = obj.signed_distance(P)
                g = d - self.half[k]
                for i in np.nonzero(g < 0)[0]:
                    out.append({"arm": k, "node": int(i), "object": o, "gap": float(g[i]), "n": n[i],
                                "H": H[i], "k": self.kn[k][i], "point": P[i] - self.half[k] * n[i]})
        lo = [P.min(axis=0) for P in nodes] if self.pairs else []
        hi = [P.max(axis=0) for P in nodes] if self.pairs else []
        for a, b, ok in self.pairs:
            # two arms whose node boxes are farther apart than their half widths: no contact
            if np.any(np.maximum(lo[a] - hi[b], lo[b] - hi[a]) > self.half[a] + self.half[b]):
                continue
            v = nodes[a][:, None] - nodes[b][None]
            D = np.linalg.norm(v, axis=2)
            g = D - self.half[a] - self.half[b]
            for i, j in zip(*np.nonzero((g < 0) & ok)):
                n = v[i, j] / D[i, j]
                H = (np.eye(2) - np.outer(n, n)) / D[i, j]
                k = 0.5 * (self.kn[a][i] + self.kn[b][j])
                out.append({"arm": a, "node": int(i), "other_arm": b, "other_node": int(j),
                            "gap": float(g[i, j]), "n": n, "H": H, "k": k,
                            "point": nodes[a][i] - self.half[a] * n})
        return out

    def forces(self, q, tangent=True):
        """Penalty (f (n,), K (n, n) or None) in the network's coordinates."""
        net = self.net
        f = np.zeros(net.n)
        K = np.zeros((net.n, net.n)) if tangent else None
        for c in self._contacts(q):
            n, H = c["n"], c["H"]
            _, dE, d2E = penalty(c["gap"], c["k"], self.eps)
            gv = dE * n                                     # dE/dx of the node (body frame)
            Hb = d2E * np.outer(n, n) + dE * H              # d2E/dx2
            ends = [(c["arm"], c["node"], 1.0)]
            if "other_arm" in c:
                ends.append((c["other_arm"], c["other_node"], -1.0))
            for arm, node, sg in ends:
                s = net._q_slices[arm]
                Ji = self.J[arm][2 * node:2 * node + 2]       # (2, n_k)
                f[s] += sg * (Ji.T @ gv)
                if tangent:
                    for arm2, node2, sg2 in ends:
                        s2 = net._q_slices[arm2]
                        Jj = self.J[arm2][2 * node2:2 * node2 + 2]
                        K[s, s2] += sg * sg2 * (Ji.T @ Hb @ Jj)
        return f, K

    def object_terms(self, q):
        """The contact energy's derivatives in the objects' centres (body frame), for objects
        that move (``magflex simulate``): per object ``g`` = dE/dc (2,), ``Hcc`` = d2E/dc2
        (2, 2), ``Hqc`` = d2E/dq dc (n, 2), and the active contacts as (arm, node, N, n, k_i)
        for their friction.  g = d(x_i - c) - w/2 gives dg/dc = -n, d2g/dc2 = H, d2g/dx dc = -H."""
        net = self.net
        out = [{"g": np.zeros(2), "Hcc": np.zeros((2, 2)), "Hqc": np.zeros((net.n, 2)), "contacts": []}
               for _ in self.objects]
        for c in self._contacts(q):
            if "object" not in c:
                continue
            n, H = c["n"], c["H"]
            _, dE, d2E = penalty(c["gap"], c["k"], self.eps)
            Hb = d2E * np.outer(n, n) + dE * H
            o = out[c["object"]]
            o["g"] -= dE * n
            o["Hcc"] += Hb
            s = net._q_slices[c["arm"]]
            Ji = self.J[c["arm"]][2 * c["node"]:2 * c["node"] + 2]
            o["Hqc"][s] -= Ji.T @ Hb
            o["contacts"].append((c["arm"], c["node"], -float(dE), n))
        return out

    def report(self, q):
        """Contacts at q: ``contacts`` (arm, node, with, normal_force N, gap m, point m, normal),
        ``total_normal_force`` N (all contacts), ``object_normal_force`` N (on objects: the grip
        force), ``object_force`` (objects, 2) N: the net contact force on each object (what a
        holder carries), ``n_active``."""
        cs = self._contacts(q)
        rows, tot, on_obj = [], 0.0, 0.0
        Fobj = np.zeros((len(self.objects), 2))
        for c in cs:
            N = -float(penalty(c["gap"], c["k"], self.eps)[1])
            tot += N
            other = (self.objects[c["object"]].name if "object" in c
                     else self.net.arms[c["other_arm"]].name)
            if "object" in c:
                on_obj += N
                Fobj[c["object"]] -= N * c["n"]
            rows.append({"arm": self.net.arms[c["arm"]].name, "node": c["node"], "with": other,
                         "normal_force": float(N), "gap": c["gap"], "point": c["point"].tolist(),
                         "normal": c["n"].tolist()})
        return {"contacts": rows, "total_normal_force": float(tot),
                "object_normal_force": float(on_obj), "object_force": Fobj.tolist(),
                "n_active": len(cs)}

    def hold_force(self, q, direction, obj=0):
        """The largest pull (N) along the in-plane unit ``direction`` on object ``obj`` that
        its contacts resist at fixed normal forces (module docstring); 0 when none."""
        e = np.asarray(direction, float)[:2]
        e = e / np.linalg.norm(e)
        mu = self.objects[obj].friction
        P = 0.0
        for c in self._contacts(q):
            if c.get("object") != obj:
                continue
            N = -float(penalty(c["gap"], c["k"], self.eps)[1])
            n = c["n"]
            t = np.array([-n[1], n[0]])
            P += N * (float(n @ e) + mu * abs(float(t @ e)))
        return max(P, 0.0)

    def check(self, q):
        """``object_contact`` / ``arm_contact`` events while contacts are active."""
        rep = self.report(q)
        kinds = {}
        for r in rep["contacts"]:
            kind = "arm_contact" if r["with"] in {a.name for a in self.net.arms} else "object_contact"
            kinds.setdefault(kind, 0.0)
            kinds[kind] += r["normal_force"]
        return [{"kind": k, "normal_force_N": v} for k, v in kinds.items()]
