"""Coupled magneto-elastic equilibrium: Newton with the magnetic stiffness, pseudo-arclength
continuation in the field, events (limit points, contact, instability) and load control."""
from .continuation import trace
from .load import MagneticLoad
from .path import EquilibriumPath, PathPoint

__all__ = ["trace", "MagneticLoad", "EquilibriumPath", "PathPoint"]
