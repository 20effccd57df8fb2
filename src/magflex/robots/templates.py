"""The paper's robots (section 3.3, Figs. 13-15) as parametric templates.

The paper gives no dimensions for its robots; its pictures show strips like those of its
deformation studies.  The templates therefore reuse the validated strips of Figs. 7-8 as
arms (the same length, width, thickness, particle radius, count and gap), so that every arm
is a case the rod model was checked on against the 3D FEM:

* **gripper** (Fig. 15, bending mode of Fig. 7): two jaws, 3 x 0.6 x 0.5 mm, opening as a V
  at +-45 deg from the robot's axis (+x) with roots 0.5 mm either side of it; each jaw
  carries a centred row of four 180 um spheres, surface gap 1.0 R.  The field along the axis
  meets each row at 45 deg (the largest torque, Fig. 11); the torque turns each row towards
  the field, so both jaws turn towards the axis: the jaws close.  The row may sit anywhere
  across the jaw: the bending mode is a torque, not an asymmetric compression.
* **swimmer** (Fig. 13, compressive bending of Fig. 8): a rigid head and two parallel tails,
  3 x 0.8 x 0.5 mm, along +x, centrelines 1.6 mm apart; each tail carries a row of four
  spheres (gap 1.0 R) along its **inner** side (|y| = 0.2 mm from the tail's axis, towards the
  robot's axis).  A field along the tails compresses the row's side; a strip bends towards
  its compressed side (our rod, our 2D/3D FEM and an independent FEM agree; the paper's text
  says the opposite, GUIDE erratum), so inner rows turn both tails inward: the tail ends
  close with the field on and swing back when it is off.  Outer rows would open them.
* **transporter** (Fig. 14): the swimmer with a round object between its tails near the
  tail ends, held by them under the horizontal field.

Every dimension is a keyword (SI or strings with units).
"""
from __future__ import annotations

import numpy as np

from ..fields.program import FieldProgram
from ..mechanics.rod.network import Arm, RodNetwork
from ..units import to_si
from ..validate import fail
from .contact import ContactModel
from .objects import RigidObject

TEMPLATES = ("gripper", "swimmer", "transporter")


class Robot:
    """A planar robot: arms on a rigid base, objects, the field program, the robot's axis
    (from the base towards the arm tips: the direction a held object is pulled out along,
    and the transport direction)."""

    def __init__(self, name, arms, base=None, objects=(), program=None, axis=(1.0, 0.0),
                 template=None, parameters=None):
        self.name = name
        self.arms = list(arms)
        self.base = None if base is None else np.asarray(base, float)
        self.objects = list(objects)
        self.program = program if program is not None else FieldProgram("100 mT", (1, 0, 0))
        a = np.asarray(axis, float)
        self.axis = a / np.linalg.norm(a)
        self.template = template
        self.parameters = dict(parameters or {})
        self.material = "silicone"

    def check_sources(self):
        """A magnet or coil of the program must lie outside the body (at every point of its
        path): its field is not defined inside the matrix the rod model holds."""
        from ..geometry import point_polygon

        parts = [a.outline()[:-1] for a in self.arms] + ([self.base] if self.base is not None else [])
        t = max(a.thickness for a in self.arms)
        for k, src in enumerate(self.program.sources):
            pts = (src.positions if src.times is not None else [src.position(0.0)])
            for pt in pts:
                if abs(pt[2]) >= t / 2:
                    continue
                for P in parts:
                    if point_polygon(np.asarray(P, float), np.asarray(pt[:2], float))[0]:
                        fail(f"program.magnets[{k}].position", "outside the robot's body (a source "
                             "inside the matrix)", np.asarray(pt).tolist())

    def network(self, contact=True, contact_stiffness=None, joints="calibrated", **rod_options) -> RodNetwork:
        """The rod-network model of the body (with contact of its arms with the objects and
        with each other, unless ``contact=False``).  ``joints="calibrated"`` (default): the
        arms' roots are elastic, calibrated by one linear 3D FEM of the whole body (the
        gripper's jaws then close within 4.3% of the 3D FEM's, against 26-37% too little
        with rigid roots: ``benchmarks/bench_robot_vs_fem.py``); ``"rigid"``: clamped roots."""
        cm = ContactModel(self.objects, arms=True, stiffness=contact_stiffness) if contact else None
        return RodNetwork(self.arms, material=self.material, base=self.base, contact=cm, joints=joints,
                          **rod_options)

    def describe(self) -> dict:
        """A JSON-able description (run signatures, outputs), SI."""
        return {"name": self.name, "template": self.template, "parameters": self.parameters,
                "arms": [{"name": a.name, "length": a.length, "width": a.width,
                          "thickness": a.thickness, "angle": a.angle, "root": a.root.tolist(),
                          "n_elements": a.n_elements, "particles": a.particles.positions.tolist(),
                          "radii": a.particles.radii.tolist()} for a in self.arms],
                "objects": [o.to_dict() for o in self.objects], "program": self.program.to_dict(),
                "material": str(self.material), "axis": self.axis.tolist()}

    def __repr__(self):
        return f"Robot({self.name!r}, {len(self.arms)} arms, {len(self.objects)} objects)"


def _len(v, name):
    x = float(to_si(v, "length", name))
    if not x > 0:
        fail(name, "a positive length", v)
    return x


def gripper(jaw_length="3 mm", jaw_width="0.6 mm", thickness="0.5 mm", half_angle="45 deg",
            root_offset="0.5 mm", count=4, gap="1.0 R", radius="180 um", material="iron",
            row_at=None, B="100 mT", n_elements=40, obj=None):
    """Two jaws in a V closing under a field along the axis (module docstring).  ``obj``:
    an optional :class:`~magflex.robots.objects.RigidObject` between the jaws."""
    L, w = _len(jaw_length, "jaw_length"), _len(jaw_width, "jaw_width")
    t, y0 = _len(thickness, "thickness"), float(to_si(root_offset, "length", "root_offset"))
    a = float(to_si(half_angle, "dimensionless", "half_angle"))
    if not 0 < a < np.pi / 2:
        fail("half_angle", "an angle in (0, 90) deg", half_angle)
    at = L / 2 + 0.1e-3 if row_at is None else row_at   # Fig. 7's row: centred 0.1 mm past the middle
    arms = [Arm.with_row(L, w, t, count, gap, radius, material, side="center", at=at, angle=sg * a,
                         root=(0.0, sg * y0), n_elements=n_elements, name=nm)
            for nm, sg in (("upper", 1.0), ("lower", -1.0))]
    base = np.array([[-1.0e-3, -y0 - w], [0.0, -y0 - w], [0.0, y0 + w], [-1.0e-3, y0 + w]])
    objs = [obj] if obj is not None else []
    return Robot("gripper", arms, base, objs, FieldProgram(B, (1, 0, 0)), template="gripper",
                 parameters={"jaw_length": L, "jaw_width": w, "thickness": t, "half_angle": a,
                             "root_offset": y0, "count": count, "gap": str(gap)})


def swimmer(tail_length="3 mm", tail_width="0.8 mm", thickness="0.5 mm", spacing="1.6 mm",
            head_length="1 mm", count=4, gap="1.0 R", radius="180 um", material="iron",
            row_side="inner", row_offset="0.2 mm", B="250 mT", n_elements=40, obj=None,
            name="swimmer"):
    """A head and two tails with rows on their inner sides (module docstring), the rows'
    axes ``row_offset`` from the tails' axes (Fig. 8: 0.2 mm).  ``row_side="outer"`` puts
    them outside (the tails then open)."""
    L, w = _len(tail_length, "tail_length"), _len(tail_width, "tail_width")
    t, s = _len(thickness, "thickness"), _len(spacing, "spacing")
    hl = _len(head_length, "head_length")
    if s <= w:
        fail("spacing", f"more than the tail width {w:.4g} m (the tails must not touch at rest)", spacing)
    if row_side not in ("inner", "outer"):
        fail("row_side", "'inner' or 'outer'", row_side)
    arms = []
    for nm, sg in (("upper", 1.0), ("lower", -1.0)):
        inner = "right" if sg > 0 else "left"      # towards the axis, in the arm's frame
        side = inner if row_side == "inner" else ("left" if inner == "right" else "right")
        # Fig. 8's row: centred 0.1 mm past the middle of the strip
        off = float(to_si(row_offset, "length", "row_offset"))
        y = -off if side == "right" else off
        arms.append(Arm.with_row(L, w, t, count, gap, radius, material, side=y, at=L / 2 + 0.1e-3,
                                 angle=0.0, root=(0.0, sg * s / 2), n_elements=n_elements, name=nm))
    base = np.array([[-hl, -s / 2 - w / 2], [0.0, -s / 2 - w / 2], [0.0, s / 2 + w / 2], [-hl, s / 2 + w / 2]])
    objs = [obj] if obj is not None else []
    return Robot(name, arms, base, objs, FieldProgram(B, (1, 0, 0)), template=name,
                 parameters={"tail_length": L, "tail_width": w, "thickness": t, "spacing": s,
                             "head_length": hl, "count": count, "gap": str(gap), "row_side": row_side,
                             "row_offset": str(row_offset)})


def transporter(object_radius="0.35 mm", object_at=None, friction=0.5, object_mass=None, **kw):
    """The swimmer with a disc between its tails (module docstring): centred on the axis at
    ``object_at`` (default 0.3 mm before the tail ends)."""
    L = _len(kw.get("tail_length", "3 mm"), "tail_length")
    x = L - 0.3e-3 - _len(object_radius, "object_radius") if object_at is None else float(
        to_si(object_at, "length", "object_at"))
    obj = RigidObject("sphere", (x, 0.0, 0.0), radius=object_radius, friction=friction,
                      mass=object_mass, name="object")
    return swimmer(obj=obj, name="transporter", **kw)


def make(template, **params) -> Robot:
    """A robot from its template name and parameters."""
    builders = {"gripper": gripper, "swimmer": swimmer, "transporter": transporter}
    if template not in builders:
        fail("template", f"one of {', '.join(TEMPLATES)}", template)
    return builders[template](**params)
