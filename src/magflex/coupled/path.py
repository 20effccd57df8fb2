"""Results of the coupled solve: one equilibrium state (:class:`PathPoint`) and the traced
path with its load-controlled loading and unloading branches (:class:`EquilibriumPath`).

Units: B in T, q in the model's SI units (m, rad), positions in m, forces in N, gaps in m;
``observables`` as the model states them (``length_change`` m, ``bending_angle`` deg).
Both serialise to plain JSON types (``to_dict``) and back (``PathPoint.from_dict``): a
state read back is bit for bit the state written.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

UNITS = {"B": "T", "q": "SI (m, rad)", "positions": "m", "forces": "N", "min_gap": "m",
         "length_change": "m", "bending_angle": "deg", "s": "1 (scaled arclength)"}


@dataclass
class PathPoint:
    """One equilibrium state: on the traced path, or a load-controlled state at a requested
    field.  ``converged``: Newton reached the tolerance (and the magnetic solve converged);
    ``stable``: the Jacobian at this state has no negative eigenvalue (computed for it)."""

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

    def to_dict(self) -> dict:
        return {"B": float(self.B), "q": np.asarray(self.q, float).tolist(),
                "positions": np.asarray(self.positions, float).tolist(),
                "forces": np.asarray(self.forces, float).tolist(), "stable": bool(self.stable),
                "min_gap": float(self.min_gap), "s": float(self.s), "tB": float(self.tB),
                "iterations": int(self.iterations), "residual": float(self.residual),
                "converged": bool(self.converged), "events": list(self.events),
                "observables": dict(self.observables or {})}

    @classmethod
    def from_dict(cls, d: dict) -> "PathPoint":
        def num(v):
            return float("nan") if v is None else float(v)

        return cls(B=num(d["B"]), q=np.array(d["q"], float), positions=np.array(d["positions"], float),
                   forces=np.array(d["forces"], float), stable=bool(d["stable"]),
                   min_gap=num(d["min_gap"]), s=num(d["s"]), tB=num(d["tB"]),
                   iterations=int(d["iterations"]), residual=num(d["residual"]),
                   converged=bool(d["converged"]), events=list(d["events"]),
                   observables={k: (num(v) if (v is None or isinstance(v, (int, float))) else v)
                                for k, v in (d.get("observables") or {}).items()})


@dataclass
class EquilibriumPath:
    """All traced states plus the load-controlled loading and unloading paths.

    ``converged`` is True only if every requested state (loading and unloading) converged;
    ``status`` is ``"converged"`` or ``"not_converged"``; ``message`` says why (the fields
    that did not converge and their reasons); ``trace_complete`` whether the continuation
    ran to its end (a trace stopped early can still give converged load-controlled states);
    ``counters``: traced states, magnetic evaluations, time.
    """

    points: list
    loading: list
    unloading: list
    events: list
    converged: bool
    message: str
    hysteresis: tuple | None = None   # (B_low, B_high) in T where loading != unloading
    info: dict = field(default_factory=dict)
    status: str = ""
    trace_complete: bool = True
    trace_message: str = ""

    def __post_init__(self):
        if not self.status:
            self.status = "converged" if self.converged else "not_converged"

    @property
    def counters(self) -> dict:
        return {"traced_states": len(self.points),
                "magnetic_evaluations": int(self.info.get("magnetic_evaluations", 0)),
                "degree_checks": int(self.info.get("degree_checks", 0)),
                "time_s": float(self.info.get("time_s", 0.0))}

    def table(self, which="loading"):
        rows = []
        for p in getattr(self, which):
            row = {"B_T": p.B, "converged": p.converged, "stable": p.stable,
                   "min_gap_m": p.min_gap, "events": [e["kind"] for e in p.events]}
            row.update(p.observables)
            rows.append(row)
        return rows

    def to_dict(self) -> dict:
        """JSON-ready summary: the reported states (``loading``, ``unloading``), events and
        convergence; units under ``units``."""
        return {"converged": bool(self.converged), "status": self.status, "message": self.message,
                "trace_complete": bool(self.trace_complete), "trace_message": self.trace_message,
                "events": list(self.events), "hysteresis_T": None if self.hysteresis is None
                else [float(v) for v in self.hysteresis],
                "loading": [p.to_dict() for p in self.loading],
                "unloading": [p.to_dict() for p in self.unloading],
                "counters": self.counters, "units": dict(UNITS)}


def unconverged_summary(states) -> str:
    """'fields 190-250 mT did not converge: <reason>' for the reported states that did not."""
    bad = [p for p in states if not p.converged]
    if not bad:
        return ""
    B = sorted({round(p.B * 1e3, 6) for p in bad})
    span = f"{B[0]:g} mT" if len(B) == 1 else f"{len(B)} fields from {B[0]:g} to {B[-1]:g} mT"
    reasons = []
    for p in bad:
        for e in p.events:
            r = e.get("reason") or e.get("message")
            if e["kind"] in ("no_convergence", "magnetics_not_converged") and r and r not in reasons:
                reasons.append(r)
    return f"{span} did not converge" + (f": {'; '.join(reasons)}" if reasons else "")
