"""Results of the coupled solve: one equilibrium state (:class:`PathPoint`) and the traced
path with its load-controlled loading and unloading branches (:class:`EquilibriumPath`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PathPoint:
    """One equilibrium state on the traced path."""

    B: float                 # T
    q: np.ndarray            # model DOFs (SI)
    positions: np.ndarray    # (N, 3) m
    forces: np.ndarray       # (N, 3) magnetic forces, N
    stable: bool
    min_gap: float           # m
    s: float = 0.0           # arclength (scaled)
    tB: float = 0.0          # B component of the unit tangent
    iterations: int = 0
    residual: float = 0.0
    converged: bool = True
    events: list = field(default_factory=list)
    observables: dict = field(default_factory=dict)


@dataclass
class EquilibriumPath:
    """All traced states plus the load-controlled loading and unloading paths."""

    points: list
    loading: list
    unloading: list
    events: list
    converged: bool
    message: str
    hysteresis: tuple | None = None   # (B_low, B_high) in T where loading != unloading
    info: dict = field(default_factory=dict)

    def table(self, which="loading"):
        rows = []
        for p in getattr(self, which):
            row = {"B_T": p.B, "converged": p.converged, "stable": p.stable,
                   "min_gap_m": p.min_gap, "events": [e["kind"] for e in p.events]}
            row.update(p.observables)
            rows.append(row)
        return rows
