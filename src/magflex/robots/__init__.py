"""Robots built from the composite: templates (gripper, swimmer, transporter), rigid
objects, contact and grip (:mod:`magflex.robots.contact`), quasi-static field sweeps."""
from .contact import ContactModel
from .objects import RigidObject
from .templates import TEMPLATES, Robot, gripper, make, swimmer, transporter

__all__ = ["ContactModel", "RigidObject", "Robot", "TEMPLATES", "gripper", "swimmer",
           "transporter", "make"]
