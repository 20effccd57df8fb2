"""Coupled magneto-elastic equilibrium: Newton with the magnetic stiffness, load and
pseudo-arclength continuation in the field, events (limit points, contact, instability)."""
from .equilibrium import EquilibriumPath, MagneticLoad, PathPoint, trace

__all__ = ["trace", "MagneticLoad", "EquilibriumPath", "PathPoint"]
