"""Robots built from the composite: templates (gripper, swimmer, transporter), rigid
objects, contact and grip (:mod:`magflex.robots.contact`), fluid drag and added mass
(:mod:`magflex.robots.fluid`), quasi-static field sweeps."""
from .contact import ContactModel
from .fluid import FluidModel
from .objects import RigidObject
from .templates import TEMPLATES, Robot, gripper, make, swimmer, transporter

__all__ = ["ContactModel", "FluidModel", "RigidObject", "Robot", "TEMPLATES", "gripper", "swimmer",
           "transporter", "make"]
