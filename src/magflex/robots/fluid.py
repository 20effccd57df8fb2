"""Fluid forces on a planar robot moving through a quiescent Newtonian liquid: drag on the
arms' centreline nodes and on spheres, with exact velocity Jacobians and added-mass
matrices for an implicit time stepper.

Inputs (SI; the model's constants may be strings with units, ``"1 mPa s"``)

* arm nodes (M of them): velocity ``v`` (M, d) m/s, tangent ``tangents`` (M, d) (normalised
  here), node length ``ds`` (M,) m (the Voronoi length of the node on its arm), in-plane
  ``width`` w and out-of-plane ``thickness`` h (M,) or scalars, m, and the length L of the
  arm each node belongs to, ``arm_length`` (M,) or scalar, m (it enters ln(L/a));
* spheres (M of them): velocity ``v`` (M, d), ``radius`` (M,) or scalar, m.

``d = 2`` is the body's plane (x, y); ``d = 3`` adds z (the plane's normal; tangents must
not be parallel to z).  The fluid is at rest: for a background flow u pass v - u (drag
only; the added-mass force then also needs rho V Du/Dt, not included).

Outputs: ``F`` (M, d) N, the force of the fluid on each node/sphere; ``dF_dv`` (M, d, d)
N s/m, its exact Jacobian with respect to that node's own velocity (the drag is local: no
coupling between nodes); ``added_mass`` (M, d, d) kg, the matrix m_a with the added-mass
force -m_a dv/dt.  An implicit step solves (M_body + m_a) dv/dt = F_other + F(v), with
-dF_dv added to its damping.  Tangents are held fixed in the Jacobian (the drag's
dependence on the body's shape through t is not differentiated: lag it within a step).

Frames.  On an arm, t is the tangent, n the in-plane normal (z x t, normalised) and, in 3D,
b = t x n (= z for an arm in the plane).  The cross-section is w along n and h along b.

Models (:class:`FluidModel`, chosen by ``model=``)

``stokes``  Overdamped, Re -> 0: drag only, no added mass (the stepper supplies the body's
    own inertia or none).  Arms: resistive-force theory (Gray & Hancock 1955; Lighthill 1976,
    *Flagellar hydrodynamics*, SIAM Rev. 18) per unit length

        xi_perp = 4 pi mu / ln(L/a),   xi_par = 2 pi mu / ln(L/a)   (ratio 2),
        f = -(xi_par t t^T + xi_perp (I - t t^T)) v ds.

    The refinements (Gray-Hancock: xi_perp = 4 pi mu / (ln(2 lambda/a) + 1/2), xi_par =
    2 pi mu / (ln(2 lambda/a) - 1/2) for a wave of length lambda; Lighthill's ln(0.18
    lambda/a)) change the coefficients by O(1/ln^2) and are not used: the plain log keeps the
    slender-body ratio 2 and the scaling with mu exact.  Equivalent radius a = (w + h)/4: a
    slender body of any cross-section acts at leading order in 1/ln like a cylinder of the
    section's equivalent radius (Batchelor 1970, J. Fluid Mech. 44, 419); for an ellipse of
    semi-axes w/2, h/2 it is their mean (w + h)/4 (its conformal radius), for a flat strip
    of width w (h -> 0) w/4, and the orientation of the section relative to the motion
    enters only at O(1/ln^2).  A rectangle is neither: for a square the conformal radius
    0.59 w is 18 % above (w + h)/4, i.e. 0.17 in the log, below the refinements omitted.  Spheres: Stokes drag 6 pi mu R v.

``quasi-steady``  Re ~ 1-100 (the tails' frequency Reynolds number, transients up to 1e2):
    drag from the instantaneous velocity, plus added mass; no history (Basset) force, no
    wake memory.  Arms: the RFT term plus cross-flow form drag on the normal velocity
    u = (I - t t^T) v (Taylor's independence principle),

        f_q = -1/2 rho C_D |u| (h (n.v) n + w (b.v) b) ds,

    i.e. 1/2 rho C_D D |u_n| u_n with the frontal height D: h for in-plane sideways motion
    (the strip moves edgewise, presenting its side of height h), w for motion along z (its
    face).  For a square or round section (w = h) this is 1/2 rho C_D w |u| u.  C_D = 2.0
    (``drag_coefficient``): the 2D form drag of a flat plate broadside and of a square
    section, nearly Re-independent because the sharp edges fix separation (Hoerner 1965,
    *Fluid-Dynamic Drag*, ch. 3); the RFT term supplies the viscous part that dominates at
    Re ~ 1.  For the default arm (3 mm x 0.6 mm x 0.5 mm) the sum is C_D,eff = 10.5/Re_h + 2
    (Re_h = rho U h / mu) against a round cylinder's 1 + 10 Re^-2/3 (White, *Viscous Fluid
    Flow*): 12.5 vs 11 at Re = 1, 3.1 vs 3.2 at 10, 2.1 vs 1.5 at 100, where a sharp-edged
    section lies above a round one (1.0 is the round cylinder's asymptote).  Added mass per length, the potential-flow values of an elliptic
    cylinder of semi-axes w/2 (along n) and h/2 (along b) (Lamb, *Hydrodynamics*, sec. 72):

        m_a = rho pi / 4 (h^2 n n^T + w^2 b b^T) ds,

    rho pi w^2 / 4 for a plate of width w moving broadside (along z), rho pi h^2 / 4 for
    in-plane sideways motion; none along t (slender).  Spheres: Schiller & Naumann (1933)

        C_D = 24/Re (1 + 0.15 Re^0.687),   Re = 2 rho |v| R / mu,
        F = -1/2 rho C_D pi R^2 |v| v = -6 pi mu R (1 + 0.15 Re^0.687) v

    (within ~5 % of the standard drag curve up to Re ~ 800; Clift, Grace & Weber 1978),

    and added mass 1/2 rho V (V = 4/3 pi R^3; Lamb sec. 92).

``none``  Zeros (a dry run or a body in vacuum).

Not included: walls (near a floor at a gap delta << R a sphere's drag grows like R/delta
for motion towards it, Brenner 1961, and like (8/15) ln(R/delta) for motion along it,
Goldman, Cox & Brenner 1967; an arm's RFT coefficients grow similarly), hydrodynamic
interaction between arms and spheres (a sphere embedded in an arm is the caller's to count
once), unsteady history (Basset) forces.

Dimensionless numbers: :func:`reynolds` rho U L / mu, :func:`frequency_reynolds`
f L^2 / nu, :func:`sperm_number` Sp = L (xi_perp omega / (E I))^(1/4) with omega = 2 pi f
(Lauga & Powers 2009, Rep. Prog. Phys. 72, 096601).
"""
from __future__ import annotations

import math

import numpy as np

from ..units import to_si
from ..validate import array, fail

MODELS = ("stokes", "quasi-steady", "none")

#: the 2D form-drag coefficient of a flat plate broadside / a square section (module docstring)
ARM_DRAG_COEFFICIENT = 2.0
#: Schiller-Naumann correlation constants (C_D = 24/Re (1 + SN_FACTOR Re^SN_EXPONENT))
SN_FACTOR = 0.15
SN_EXPONENT = 0.687

FLUID_KEYS = ("model", "viscosity", "density", "drag_coefficient")


# ---------------------------------------------------------------------------------------
# input helpers
def _scalar(value, dimension, name, expected, allow_zero=False):
    """A positive (or non-negative) SI float from a number or a string with units."""
    if value is None or isinstance(value, bool) or np.ndim(value) != 0:
        fail(name, expected, value)
    x = float(to_si(value, dimension, name))
    if not (x > 0 or (allow_zero and x == 0)):
        fail(name, expected, value)
    return x


def _vectors(v, name, m=None, d=None):
    """(M, d) array with d in (2, 3), optionally of a given M and d."""
    arr = array(v, name, (-1, -1))
    if arr.shape[1] not in (2, 3) or (d is not None and arr.shape[1] != d):
        fail(name, f"an array of shape (M, {d if d else '2 or 3'})", f"shape {arr.shape}")
    if m is not None and arr.shape[0] != m:
        fail(name, f"an array of shape ({m}, {arr.shape[1]})", f"shape {arr.shape}")
    return arr


def _per_node(x, name, m=None):
    """(M,) array of positive lengths (m) from a scalar (a number in SI or a string with
    units; broadcast to M, or one entry when M is None) or an (M,) array of numbers."""
    if x is None or isinstance(x, bool):
        fail(name, "positive lengths (m)", x)
    if isinstance(x, str) or np.ndim(x) == 0:
        arr = np.full(1 if m is None else m, float(to_si(x, "length", name)))
    else:
        arr = array(x, name, (-1 if m is None else m,))
    if not np.all(arr > 0):
        fail(name, "positive lengths (m)", x)
    return arr


def frames(tangents):
    """Unit tangent t, in-plane normal n = z x t and (3D) b = t x n, each (M, d).  In 2D b
    is None.  A zero tangent, or (3D) one along z, is refused."""
    T = _vectors(tangents, "tangents")
    norm = np.linalg.norm(T, axis=1)
    if not np.all(norm > 0):
        fail("tangents", "non-zero vectors", "a zero tangent")
    t = T / norm[:, None]
    if t.shape[1] == 2:
        return t, np.column_stack([-t[:, 1], t[:, 0]]), None
    inplane = np.hypot(t[:, 0], t[:, 1])
    if not np.all(inplane > 1e-12):            # z x t undefined: no in-plane normal
        fail("tangents", "not parallel to z (the body's plane is x-y)", "a tangent along z")
    n = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))]) / inplane[:, None]
    return t, n, np.cross(t, n)


def _outer(a, b=None):
    b = a if b is None else b
    return a[:, :, None] * b[:, None, :]


# ---------------------------------------------------------------------------------------
# arms: resistive-force theory and cross-flow drag
def equivalent_radius(width, thickness):
    """Slender-body equivalent radius (w + h)/4 of a w x h strip (module docstring), m."""
    return (np.asarray(width, float) + np.asarray(thickness, float)) / 4.0


def rft_coefficients(viscosity, arm_length, width, thickness):
    """(xi_perp, xi_par) drag per unit length, Pa s (= N s/m^2): 4 pi mu / ln(L/a) and
    2 pi mu / ln(L/a) with a = (w + h)/4.  An arm not longer than a is refused (ln <= 0)."""
    mu = _scalar(viscosity, "viscosity", "viscosity", "a positive viscosity (e.g. '1 mPa s')")
    L = np.asarray(arm_length, float)
    a = equivalent_radius(width, thickness)
    if not np.all(L > a):
        fail("arm_length", "longer than the equivalent radius (w + h)/4 (ln(L/a) > 0)",
             f"L = {L.tolist()} m, a = {np.asarray(a).tolist()} m")
    log = np.log(L / a)
    return 4.0 * np.pi * mu / log, 2.0 * np.pi * mu / log


def _arm_inputs(v, tangents, ds):
    """(V (M, d), unit tangents (M, d), ds (M,)) checked against each other."""
    V = _vectors(v, "v")
    t, _, _ = frames(tangents)
    if t.shape != V.shape:
        fail("tangents", f"an array of shape {V.shape} (as v)", f"shape {t.shape}")
    return V, t, _per_node(ds, "ds", V.shape[0])


def rft_forces(v, tangents, ds, xi_perp, xi_par):
    """Resistive-force drag f = -(xi_par t t^T + xi_perp (I - t t^T)) v ds: (F (M, d) N,
    dF_dv (M, d, d) N s/m).  ``xi_*`` Pa s, (M,) or scalars."""
    V, t, ds = _arm_inputs(v, tangents, ds)
    M = V.shape[0]
    return _rft(V, t, ds, np.broadcast_to(np.asarray(xi_perp, float), (M,)),
                np.broadcast_to(np.asarray(xi_par, float), (M,)))


def _rft(V, t, ds, xp, xl):
    """:func:`rft_forces` of checked inputs (V, unit t (M, d); ds, xp, xl (M,))."""
    tt = _outer(t)
    R = xl[:, None, None] * tt + xp[:, None, None] * (np.eye(V.shape[1])[None] - tt)
    J = -R * ds[:, None, None]
    return np.einsum("mij,mj->mi", J, V), J


def frontal_tensor(tangents, width, thickness):
    """D = h n n^T + w b b^T (M, d, d), m: the frontal height per direction normal to the
    arm (2D: h n n^T)."""
    t, n, b = frames(tangents)
    M = len(t)
    h = _per_node(thickness, "thickness", M)
    D = h[:, None, None] * _outer(n)
    if b is not None:
        D = D + _per_node(width, "width", M)[:, None, None] * _outer(b)
    return D


def cross_flow_forces(v, tangents, ds, width, thickness, density, drag_coefficient=ARM_DRAG_COEFFICIENT):
    """Quadratic form drag f = -1/2 rho C_D |u| D v ds on the normal velocity u = (I - t t^T) v
    (module docstring): (F (M, d) N, dF_dv (M, d, d) N s/m), with the exact Jacobian
    -1/2 rho C_D ds (D v u^T / |u| + |u| D) (0 at u = 0, where F is flat)."""
    V, t, ds = _arm_inputs(v, tangents, ds)
    D = frontal_tensor(t, width, thickness)
    return _cross_flow(V, t, ds, D, density * drag_coefficient)


def _cross_flow(V, t, ds, D, rho_cd):
    """:func:`cross_flow_forces` of checked inputs (V, unit t (M, d); ds (M,); the frontal
    tensor D (M, d, d); rho_cd = rho C_D)."""
    u = V - np.sum(t * V, axis=1)[:, None] * t                  # normal velocity (M, d)
    speed = np.linalg.norm(u, axis=1)
    c = 0.5 * rho_cd * ds
    Dv = np.einsum("mij,mj->mi", D, V)
    F = -(c * speed)[:, None] * Dv
    u_hat = np.divide(u, speed[:, None], out=np.zeros_like(u), where=speed[:, None] > 0)
    J = -c[:, None, None] * (_outer(Dv, u_hat) + speed[:, None, None] * D)
    return F, J


def arm_added_mass(tangents, ds, width, thickness, density):
    """Added mass rho pi/4 (h^2 n n^T + w^2 b b^T) ds per node (M, d, d), kg (module
    docstring; 2D: rho pi h^2/4 n n^T ds)."""
    t, n, b = frames(tangents)
    M = len(t)
    ds = _per_node(ds, "ds", M)
    h = _per_node(thickness, "thickness", M)
    A = (h ** 2)[:, None, None] * _outer(n)
    if b is not None:
        A = A + (_per_node(width, "width", M) ** 2)[:, None, None] * _outer(b)
    return density * np.pi / 4.0 * ds[:, None, None] * A


# ---------------------------------------------------------------------------------------
# spheres
def stokes_sphere_drag(v, radius, viscosity):
    """Stokes drag -6 pi mu R v: (F (M, d) N, dF_dv (M, d, d) N s/m)."""
    V = _vectors(v, "v")
    M, d = V.shape
    R = _per_node(radius, "radius", M)
    c = 6.0 * np.pi * viscosity * R
    return -c[:, None] * V, -c[:, None, None] * np.eye(d)[None]


def schiller_naumann_cd(re):
    """Drag coefficient 24/Re (1 + 0.15 Re^0.687) of a sphere (Schiller & Naumann 1933)."""
    re = np.asarray(re, float)
    return 24.0 / re * (1.0 + SN_FACTOR * re ** SN_EXPONENT)


def schiller_naumann_drag(v, radius, viscosity, density):
    """Sphere drag -6 pi mu R (1 + 0.15 Re^0.687) v with Re = 2 rho |v| R / mu (the
    Schiller-Naumann C_D written as a correction to Stokes; smooth at v = 0): (F (M, d) N,
    dF_dv (M, d, d) N s/m) with dF_dv = -6 pi mu R ((1 + 0.15 Re^p) I + 0.15 p Re^p vh vh^T)."""
    V = _vectors(v, "v")
    M, d = V.shape
    R = _per_node(radius, "radius", M)
    speed = np.linalg.norm(V, axis=1)
    corr = SN_FACTOR * (2.0 * density * speed * R / viscosity) ** SN_EXPONENT
    c = 6.0 * np.pi * viscosity * R
    F = -(c * (1.0 + corr))[:, None] * V
    vh = np.divide(V, speed[:, None], out=np.zeros_like(V), where=speed[:, None] > 0)
    J = -c[:, None, None] * ((1.0 + corr)[:, None, None] * np.eye(d)[None]
                             + (SN_EXPONENT * corr)[:, None, None] * _outer(vh))
    return F, J


def sphere_added_mass(radius, density, dim=3):
    """Added mass 1/2 rho V I of spheres (M, dim, dim), kg (Lamb sec. 92); ``radius`` (M,)
    or a scalar (M = 1)."""
    R = _per_node(radius, "radius")
    m = 0.5 * density * 4.0 / 3.0 * np.pi * R ** 3
    return m[:, None, None] * np.eye(dim)[None]


# ---------------------------------------------------------------------------------------
# dimensionless numbers
def reynolds(speed, length, density, viscosity):
    """Reynolds number rho U L / mu (inputs numbers in SI or strings with units)."""
    U = _scalar(speed, "velocity", "speed", "a speed >= 0 (e.g. '1 mm/s')", allow_zero=True)
    L = _scalar(length, "length", "length", "a positive length")
    rho = _scalar(density, "density", "density", "a positive density (e.g. '1000 kg/m^3')")
    mu = _scalar(viscosity, "viscosity", "viscosity", "a positive viscosity (e.g. '1 mPa s')")
    return rho * U * L / mu


def frequency_reynolds(frequency, length, density, viscosity):
    """Frequency Reynolds number f L^2 / nu with nu = mu / rho (f in Hz, not rad/s)."""
    f = _scalar(frequency, "frequency", "frequency", "a frequency >= 0 (e.g. '2 Hz')", allow_zero=True)
    L = _scalar(length, "length", "length", "a positive length")
    rho = _scalar(density, "density", "density", "a positive density (e.g. '1000 kg/m^3')")
    mu = _scalar(viscosity, "viscosity", "viscosity", "a positive viscosity (e.g. '1 mPa s')")
    return f * L * L * rho / mu


def sperm_number(length, xi_perp, frequency, bending_stiffness):
    """Elastohydrodynamic (sperm) number Sp = L (xi_perp omega / (E I))^(1/4), omega = 2 pi f:
    L over the length over which viscous drag at the driving frequency bends the arm.
    ``frequency`` f in Hz (cycles per second: a string "12.57 rad/s" would be read as
    12.57 Hz, pint treating rad as 1), ``xi_perp`` Pa s (drag per length),
    ``bending_stiffness`` E I in N m^2."""
    L = _scalar(length, "length", "length", "a positive length")
    xi = _scalar(xi_perp, "viscosity", "xi_perp", "a positive drag per length (Pa s)")
    f = _scalar(frequency, "frequency", "frequency", "a frequency >= 0 (e.g. '2 Hz')", allow_zero=True)
    EI = _scalar(bending_stiffness, "bending_stiffness", "bending_stiffness",
                 "a positive bending stiffness E I (N m^2)")
    return L * (xi * 2.0 * math.pi * f / EI) ** 0.25


# ---------------------------------------------------------------------------------------
class FluidModel:
    """The fluid around a robot (module docstring): ``model`` one of ``stokes``,
    ``quasi-steady``, ``none``; ``viscosity`` (dynamic, Pa s; default water at 20 C),
    ``density`` (kg/m^3), ``drag_coefficient`` C_D of the arms' cross-flow drag
    (quasi-steady only)."""

    def __init__(self, model="stokes", viscosity="1 mPa s", density="1000 kg/m^3",
                 drag_coefficient=ARM_DRAG_COEFFICIENT):
        if not isinstance(model, str) or model not in MODELS:
            fail("fluid.model", f"one of {', '.join(repr(m) for m in MODELS)}", model)
        self.model = model
        self.viscosity = _scalar(viscosity, "viscosity", "fluid.viscosity",
                                 "a positive viscosity (e.g. '1 mPa s')")
        self.density = _scalar(density, "density", "fluid.density",
                               "a positive density (e.g. '1000 kg/m^3')")
        self.drag_coefficient = _scalar(drag_coefficient, "dimensionless", "fluid.drag_coefficient",
                                        "a drag coefficient >= 0 (e.g. 2.0)", allow_zero=True)

    @classmethod
    def from_dict(cls, section):
        """From a design file's ``[fluid]`` table: ``model`` (required), ``viscosity``,
        ``density``, ``drag_coefficient`` (optional); unknown keys are errors."""
        if not isinstance(section, dict):
            fail("fluid", "a table (model, viscosity, density)", section)
        for key in section:
            if key not in FLUID_KEYS:
                fail(f"fluid.{key}", f"not there (a [fluid] table takes {', '.join(FLUID_KEYS)})",
                     section[key])
        if "model" not in section:
            fail("fluid.model", f"given (one of {', '.join(repr(m) for m in MODELS)})", "no model key")
        return cls(**section)

    def to_dict(self):
        return {"model": self.model, "viscosity_Pa_s": self.viscosity, "density_kg_m3": self.density,
                "drag_coefficient": self.drag_coefficient}

    def __repr__(self):
        return (f"FluidModel({self.model!r}, viscosity={self.viscosity:g} Pa s, "
                f"density={self.density:g} kg/m^3)")

    @property
    def kinematic_viscosity(self):
        """nu = mu / rho, m^2/s."""
        return self.viscosity / self.density

    def rft_coefficients(self, arm_length, width, thickness):
        """(xi_perp, xi_par) per unit length, Pa s (module docstring)."""
        return rft_coefficients(self.viscosity, arm_length, width, thickness)

    def arm_forces(self, v, tangents, ds, width, thickness, arm_length):
        """Drag on arm nodes: (F (M, d) N, dF_dv (M, d, d) N s/m)."""
        V = _vectors(v, "v")
        M, d = V.shape
        if self.model == "none":
            _vectors(tangents, "tangents", M, d)
            return np.zeros((M, d)), np.zeros((M, d, d))
        w = _per_node(width, "width", M)
        h = _per_node(thickness, "thickness", M)
        xp, xl = self.rft_coefficients(_per_node(arm_length, "arm_length", M), w, h)
        F, J = rft_forces(V, tangents, ds, xp, xl)
        if self.model == "quasi-steady":
            Fq, Jq = cross_flow_forces(V, tangents, ds, w, h, self.density, self.drag_coefficient)
            F, J = F + Fq, J + Jq
        return F, J

    def arm_drag(self, ds, width, thickness, arm_length):
        """A function (V (M, 2), unit tangents t (M, 2)) -> (F, dF_dv) equal to
        :meth:`arm_forces` for M in-plane arm nodes of these (M,) lengths, widths,
        thicknesses and arm lengths, checked once here: a time stepper's inner loop calls
        it with its own velocities and unit tangents, unchecked (the checks cost as much as
        the drag at the ~100 nodes of a robot)."""
        M = np.size(ds)
        ds = _per_node(ds, "ds", M)
        w, h = _per_node(width, "width", M), _per_node(thickness, "thickness", M)
        if self.model == "none":
            return lambda V, t: (np.zeros((M, 2)), np.zeros((M, 2, 2)))
        xp, xl = self.rft_coefficients(_per_node(arm_length, "arm_length", M), w, h)
        quasi = self.model == "quasi-steady"
        rho_cd = self.density * self.drag_coefficient

        def drag(V, t):
            F, J = _rft(V, t, ds, xp, xl)
            if quasi:
                n = np.column_stack([-t[:, 1], t[:, 0]])
                Fq, Jq = _cross_flow(V, t, ds, h[:, None, None] * _outer(n), rho_cd)
                F, J = F + Fq, J + Jq
            return F, J

        return drag

    def sphere_forces(self, v, radius):
        """Drag on spheres: (F (M, d) N, dF_dv (M, d, d) N s/m)."""
        V = _vectors(v, "v")
        M, d = V.shape
        if self.model == "none":
            return np.zeros((M, d)), np.zeros((M, d, d))
        if self.model == "stokes":
            return stokes_sphere_drag(V, radius, self.viscosity)
        return schiller_naumann_drag(V, radius, self.viscosity, self.density)

    def arm_added_mass(self, tangents, ds, width, thickness):
        """Added mass of arm nodes (M, d, d) kg; zeros unless quasi-steady."""
        t, _, _ = frames(tangents)
        A = arm_added_mass(t, ds, width, thickness, self.density)
        return A if self.model == "quasi-steady" else np.zeros_like(A)

    def sphere_added_mass(self, radius, dim=3):
        """Added mass of spheres (M, dim, dim) kg; zeros unless quasi-steady."""
        if dim not in (2, 3):
            fail("dim", "2 or 3", dim)
        A = sphere_added_mass(radius, self.density, dim)
        return A if self.model == "quasi-steady" else np.zeros_like(A)

    def sperm_number(self, arm_length, width, thickness, bending_stiffness, frequency):
        """Sp of an arm driven at ``frequency`` (Hz; omega = 2 pi f) with its RFT xi_perp."""
        L = _scalar(arm_length, "length", "arm_length", "a positive length")
        xp, _ = self.rft_coefficients(L, _scalar(width, "length", "width", "a positive length"),
                                      _scalar(thickness, "length", "thickness", "a positive length"))
        return sperm_number(L, float(xp), frequency, bending_stiffness)
