"""The one result object every magnetic solver returns."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MagneticResult:
    """Induced moments, forces and torques on N particles, with convergence info.

    Attributes (SI units)
    ---------------------
    method : "multipole" | "dipole" | "fem"
    moments : (N, 3) induced magnetic moments, A*m^2
    forces : (N, 3) force on each particle, N
    sphere_torques : (N, 3) torque on each particle about its own centre, N*m
    torque : (3,) torque of the whole assembly about ``center``, N*m
        (sum of r_i x F_i plus the sphere torques; the FMM dipole path evaluates it from
        the applied field, which is equal and free of the FMM error, see dipole_fmm)
    center : (3,) point the assembly torque is taken about (the centroid), m
    coenergy : magnetic co-energy W' (J) relative to the field without particles;
        at fixed applied field the force on particle i is +dW'/dx_i
    converged : whether the solver met its tolerance (with an error estimate within it)
    message : human-readable status
    status : ``"converged"``, ``"not_converged"`` or ``"unchecked"`` (a fixed multipole degree
        solved without its error check: iterations converged, truncation error unknown)
    degree : multipole degree used (None for other methods)
    residual : final relative residual of the linear / nonlinear solve
    error_estimate : estimated relative error of the forces (None if unknown)
    iterations : iterations of the outer (linear or nonlinear) solve
    info : method-specific extras (timings, mesh size, effective permeabilities, ...)
    stiffness : (3N, 3N) magnetic stiffness dF_i/dx_k in N/m when requested, else None
    """

    method: str
    moments: np.ndarray
    forces: np.ndarray
    sphere_torques: np.ndarray
    torque: np.ndarray
    center: np.ndarray
    coenergy: float
    converged: bool
    message: str = ""
    status: str = ""
    degree: int | None = None
    residual: float = 0.0
    error_estimate: float | None = None
    iterations: int = 0
    info: dict = field(default_factory=dict)
    stiffness: np.ndarray | None = None

    def __post_init__(self):
        if not self.status:
            self.status = "converged" if self.converged else "not_converged"

    @property
    def counters(self) -> dict:
        """Work done: outer iterations, multipole degree, saturation iterations, time (s)."""
        out = {"iterations": int(self.iterations)}
        if self.degree is not None:
            out["degree"] = int(self.degree)
        for k in ("saturation_iterations", "time_s", "products", "refinements"):
            if k in self.info and isinstance(self.info[k], (int, float)):
                out[k] = self.info[k]
        return out

    UNITS = {"moments": "A*m^2", "forces": "N", "sphere_torques": "N*m", "torque": "N*m",
             "center": "m", "coenergy": "J"}

    def to_dict(self) -> dict:
        """JSON-ready dict; array values are nested lists, units under ``units``."""
        out = {}
        for k in ("method", "converged", "status", "message", "degree", "residual",
                  "error_estimate", "iterations"):
            v = getattr(self, k)
            out[k] = v.item() if isinstance(v, np.generic) else v
        for k in ("moments", "forces", "sphere_torques", "torque", "center"):
            out[k] = np.asarray(getattr(self, k)).tolist()
        out["coenergy"] = float(self.coenergy)
        out["counters"] = self.counters
        out["units"] = dict(self.UNITS)
        out["info"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in self.info.items() if _jsonable(v) and not k.startswith("_")}
        return out


def _jsonable(v):
    return isinstance(v, (int, float, str, bool, list, tuple, dict, np.ndarray, type(None)))


def assembly_torque(positions, forces, sphere_torques, center=None):
    """Total torque about ``center`` (default: centroid)."""
    c = positions.mean(axis=0) if center is None else np.asarray(center, float)
    # sum_i r_i x F_i as one contraction with the Levi-Civita symbol (np.cross, or the
    # products written out, cost tens of us of call overhead on small arrays)
    rxF = np.einsum("ijk,nj,nk->i", _LEVI_CIVITA, positions - c, forces)
    return rxF + sphere_torques.sum(axis=0), c


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[[0, 1, 2], [1, 2, 0], [2, 0, 1]] = 1.0
_LEVI_CIVITA[[0, 2, 1], [2, 1, 0], [1, 0, 2]] = -1.0
_LEVI_CIVITA.setflags(write=False)
