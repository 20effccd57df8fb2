"""Finite-strain hyperelastic FEM of the matrix (NGSolve), condensed onto the particles'
rigid-body degrees of freedom; see :mod:`magflex.mechanics.fem.model` for the model."""
from ...design.body import Outline, Strip
from ...errors import MechanicsConvergenceError
from .common import MIN_CLEARANCE, MIN_GAP
from .laws import LAWS
from .model import BCS, FEMMechanics

__all__ = ["FEMMechanics", "Strip", "Outline", "MechanicsConvergenceError", "BCS", "LAWS",
           "MIN_CLEARANCE", "MIN_GAP"]
