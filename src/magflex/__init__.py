"""magflex: simulate and design magnetically controlled flexible micro-robots.

Quick start (magnetics)::

    import magflex as mf
    p = mf.Particles.row(4, gap="0.2 R", radius="180 um", material="iron-linear")
    r = mf.solve_magnetics(p, mf.UniformField("100 mT", direction=[1, 0, 0]))
    print(r.forces)          # N, one row per particle

Deformation::

    d = mf.load_design(mf.examples.path("bending"))
    path, summary = mf.deform.run(d, "0:100 mT:11", out="out")
    print([s["bending_angle"] for s in summary["steps"]])     # deg

or by hand: ``mf.RodModel(particles, "3 mm", "0.6 mm", "0.5 mm", "silicone")`` (or
``mf.FEMMechanics(mf.Strip(...), particles, dim=2)``), ``mf.MagneticLoad(particles,
direction)`` and ``mf.trace(model, load, B_max="100 mT")``.
"""
from . import deform, examples, robots
from .coupled import EquilibriumPath, MagneticLoad, PathPoint, trace
from .coupled.load import program_field
from .deform import build_model
from .design.body import Outline, Strip
from .design.designfile import load_design
from .design.materials import (BHTable, FrohlichKennelly, LinearMaterial, MooneyRivlin,
                               magnetic_material, matrix_material)
from .design.particles import Particles
from .errors import (ConvergenceError, DesignFileError, MagflexInputError,
                     MechanicsConvergenceError, MissingDependencyError, OverlapError,
                     SolverError)
from .fields import GradientField, MagpylibField, UniformField
from .fields.program import FieldProgram
from .magnetics import MagneticResult
from .magnetics import solve as solve_magnetics
from .mechanics.fem import FEMMechanics
from .mechanics.rod import RodModel
from .units import MU0, to_si

__version__ = "0.2.0"

__all__ = ["Particles", "LinearMaterial", "FrohlichKennelly", "BHTable", "MooneyRivlin",
           "magnetic_material", "matrix_material", "Strip", "Outline", "load_design", "examples",
           "UniformField", "GradientField", "MagpylibField", "FieldProgram", "program_field",
           "robots", "solve_magnetics", "MagneticResult",
           "RodModel", "FEMMechanics", "MagneticLoad", "trace", "EquilibriumPath", "PathPoint",
           "deform", "build_model", "MagflexInputError", "DesignFileError", "OverlapError",
           "SolverError", "ConvergenceError", "MechanicsConvergenceError",
           "MissingDependencyError", "MU0", "to_si", "__version__"]
