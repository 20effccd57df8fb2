"""magflex: simulate and design magnetically controlled flexible micro-robots.

Quick start::

    import magflex as mf
    p = mf.Particles.row(4, gap="0.2 R", radius="180 um", material="iron-linear")
    r = mf.solve_magnetics(p, mf.UniformField("100 mT", direction=[1, 0, 0]))
    print(r.forces)          # N, one row per particle
"""
from .design.materials import (BHTable, FrohlichKennelly, LinearMaterial, MooneyRivlin,
                               magnetic_material, matrix_material)
from .design.particles import Particles
from .errors import DesignFileError, MagflexInputError, OverlapError, SolverError
from .fields import GradientField, MagpylibField, UniformField
from .magnetics import MagneticResult
from .magnetics import solve as solve_magnetics
from .units import MU0, to_si

__version__ = "0.1.0"

__all__ = ["Particles", "LinearMaterial", "FrohlichKennelly", "BHTable", "MooneyRivlin",
           "magnetic_material", "matrix_material", "UniformField", "GradientField",
           "MagpylibField", "solve_magnetics", "MagneticResult", "MagflexInputError",
           "DesignFileError", "OverlapError", "SolverError", "MU0", "to_si", "__version__"]
