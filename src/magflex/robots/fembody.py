"""A robot's body as one FEM solid: ``magflex robot --model fem|fem3d``.

The body is the union of the arms and the base (the outline ``magflex fabricate`` draws),
extruded over the arms' thickness, with the particles as rigid spheres (3D) or rigid discs
through the sheet (2D plane stress): :class:`~magflex.mechanics.fem.FEMMechanics`.  Where the
rod network holds a rigid base and joins the arms to it, the FEM **clamps the base's back
face** (the outline edge at the smallest x, the robot's axis being +x) and lets the base
deform.  Objects are obstacles of the FEM's penalty contact (the rod network's contact law
per unit area, :mod:`magflex.mechanics.fem.contact`); there is **no contact between the
arms** (the FEM body may pass through itself: ``check`` reports a ``self_overlap`` event
when the deformed outline crosses itself, and the results from there on are not physical).

The observables are the rod network's: ``opening`` (m, distance between the first two arms'
tips: the centres of their end faces, at mid-thickness), ``opening_change``, ``grip_force``
(N, total normal force on the objects), ``contact_force`` (the same: no arm contact),
``contact_count`` (objects touched), ``<arm>.tip_x`` / ``tip_y`` (m), plus the FEM's
``min_stretch`` / ``max_stretch``.  ``contact`` carries ``report(q)`` and
``hold_force(q, direction)`` as the rod network's contact model does.
"""
from __future__ import annotations

import numpy as np

from ..design.materials import matrix_material
from ..design.particles import Particles
from ..mechanics.fem import FEMMechanics, Outline
from ..mechanics.fem.contact import outline_self_overlap
from .fabricate import body_outline

MODELS = {"fem": 2, "fem3d": 3}


def body_particles(arms) -> Particles:
    """The arms' particles in the body frame, in the rod network's order."""
    X = np.vstack([np.column_stack([a.to_body(a.particles.positions[:, :2]), a.particles.positions[:, 2]])
                   for a in arms])
    R = np.concatenate([a.particles.radii for a in arms])
    mats = [m for a in arms for m in a.particles.materials]
    return Particles(X, radius=R, material=mats)


class _FEMContact:
    """The rod network's contact interface (report, hold_force, check) over the FEM's."""

    def __init__(self, model):
        self.model = model
        self.objects = model.obstacles

    def report(self, q):
        return self.model.contact_report(q)

    def hold_force(self, q, direction, obj=0):
        return float(self.model.contact_report(q, direction)["hold_force"][obj])

    def check(self, q):
        rep = self.report(q)
        return ([{"kind": "object_contact", "normal_force_N": rep["object_normal_force"]}]
                if rep["n_active"] else [])


class RobotFEM(FEMMechanics):
    """``robot`` (a :class:`~magflex.robots.templates.Robot`) as an FEM body (module
    docstring); ``dim`` 2 or 3, further keywords go to FEMMechanics."""

    calibration_keys = ()
    joints_key = None

    def __init__(self, robot, dim=3, contact=True, **fem_options):
        self.robot = robot
        self.arms, self.base = robot.arms, robot.base
        self.mat = matrix_material(robot.material)
        thickness = max(a.thickness for a in robot.arms)
        super().__init__(Outline(body_outline(robot), thickness), body_particles(robot.arms),
                         material=robot.material, dim=dim, bc="clamped",
                         obstacles=robot.objects if contact else None, **fem_options)
        self.contact = _FEMContact(self) if self.obstacles else None
        self._tips0 = np.array([a.to_body(np.array([[a.length, 0.0]]))[0] for a in self.arms])

    def tips(self, q):
        """Tip centre (arms, 2) of every arm in the body frame, m."""
        P = np.column_stack([self._tips0, np.zeros(len(self._tips0))])
        return self._tips0 + self.displacement(q, P)[:, :2]

    def _compute_observables(self, q):
        out = super()._compute_observables(q)
        for k in ("length_change", "end_distance_change", "bending_angle"):
            out.pop(k, None)     # end-face observables of a strip: not defined for a robot
        tips = self.tips(q)
        for a, tip in zip(self.arms, tips):
            out[f"{a.name}.tip_x"], out[f"{a.name}.tip_y"] = map(float, tip)
        if len(self.arms) >= 2:
            out["opening"] = float(np.linalg.norm(tips[1] - tips[0]))
            out["opening_change"] = out["opening"] - float(np.linalg.norm(self._tips0[1] - self._tips0[0]))
        out["length_change"] = float(np.linalg.norm(tips[0] - self._tips0[0]))
        out["bending_angle"] = float("nan")
        if self.contact is not None:
            rep = self.contact.report(q)
            out["contact_force"] = out["grip_force"] = rep["object_normal_force"]
            out["contact_count"] = float(rep["n_active"])
        return out

    def check(self, q):
        events = super().check(q)
        if self.contact is not None:
            events += self.contact.check(q)
        segs = self.deformed_outline(q)["outer"]
        if self.dim == 2 and outline_self_overlap(segs):
            events.append({"kind": "self_overlap", "note": "the FEM body passes through itself "
                           "(no arm-arm contact in the FEM): not physical from here on"})
        return events
