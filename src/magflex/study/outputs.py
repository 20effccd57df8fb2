"""What a study can measure: the outputs of ``forces``, ``deform``, ``robot`` and
``simulate``, their units, what ``at`` indexes (fields or times) and how each is read from
the command's result.

Each output is a scalar per point (and per value of ``at``):

* ``forces`` (:func:`magflex.magnetics.solve`, at fields; the field direction is the
  design's): ``force_x``, ``force_y``, ``force_z``, ``force`` (magnitude) N and ``moment``
  (magnitude) A m^2 of one particle (``particle``, default the last); ``torque_x``,
  ``torque_y``, ``torque_z`` N m about the centroid; ``coenergy`` J.
* ``deform`` (:func:`magflex.deform.run`, load-controlled loading states at fields):
  ``length_change`` m, ``bending_angle`` deg, ``min_gap`` m, ``max_particle_displacement`` m,
  ``min_stretch`` (1).
* ``robot`` (:func:`magflex.robots.sweep.run`, at fields): ``opening``, ``opening_change``,
  ``min_gap`` m, ``grip_force``, ``contact_force`` N; without ``at``: ``hold_force`` N (at
  the largest converged field), ``threshold_gradient`` T/m (the floor balance).
* ``simulate`` (:func:`magflex.robots.simulate.run`, at times, linear interpolation of the
  trajectory): ``opening``, ``centroid_x``, ``centroid_y`` m; without ``at``:
  ``net_displacement_x``, ``net_displacement_y`` m, ``speed`` m/s (along the axis),
  ``body_lengths_per_cycle`` (1).

A state that did not converge gives NaN (the point is then ``not_converged``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COMMANDS = ("forces", "deform", "robot", "simulate")


@dataclass(frozen=True)
class Output:
    units: str
    axis: str | None          # "field", "time" or None: what `at` selects
    per_particle: bool = False
    at_optional: bool = True  # field outputs without `at`: at the design's own field


def _field(units, per_particle=False):
    return Output(units, "field", per_particle)


OUTPUTS = {
    "forces": {**{f"force_{c}": _field("N", True) for c in "xyz"}, "force": _field("N", True),
               "moment": _field("A m^2", True),
               **{f"torque_{c}": _field("N m") for c in "xyz"}, "coenergy": _field("J")},
    "deform": {"length_change": _field("m"), "bending_angle": _field("deg"), "min_gap": _field("m"),
               "max_particle_displacement": _field("m"), "min_stretch": _field("1")},
    "robot": {"opening": _field("m"), "opening_change": _field("m"), "min_gap": _field("m"),
              "grip_force": _field("N"), "contact_force": _field("N"),
              "hold_force": Output("N", None), "threshold_gradient": Output("T/m", None)},
    "simulate": {"opening": Output("m", "time", at_optional=False),
                 "centroid_x": Output("m", "time", at_optional=False),
                 "centroid_y": Output("m", "time", at_optional=False),
                 "net_displacement_x": Output("m", None), "net_displacement_y": Output("m", None),
                 "speed": Output("m/s", None), "body_lengths_per_cycle": Output("1", None)},
}

#: the kind of design file each command reads
DESIGN_KIND = {"forces": "design", "deform": "design", "robot": "robot", "simulate": "robot"}


# ---------------------------------------------------------------------------------------
# reading an output from a command's result
def forces_value(result, output: str, particle: int) -> float:
    """One output of a :class:`~magflex.magnetics.MagneticResult`."""
    if output.startswith("force"):
        F = np.asarray(result.forces)[particle]
        return float(np.linalg.norm(F)) if output == "force" else float(F["xyz".index(output[-1])])
    if output == "moment":
        return float(np.linalg.norm(np.asarray(result.moments)[particle]))
    if output.startswith("torque_"):
        return float(np.asarray(result.torque)["xyz".index(output[-1])])
    return float(result.coenergy)


def step_value(step: dict, output: str) -> float:
    """An output of a converged load-controlled state (``deform`` / ``robot`` steps); NaN
    for a state that did not converge."""
    v = step.get(output)
    return float(v) if step.get("converged") and v is not None else float("nan")


def robot_scalar(summary: dict, output: str) -> float:
    if output == "hold_force":
        v = summary.get("hold_force")
    else:
        v = (summary.get("transport") or {}).get("threshold_gradient_T_per_m")
    return float("nan") if v is None else float(v)


def simulate_scalar(summary: dict, output: str) -> float:
    if output.startswith("net_displacement_"):
        return float(summary["net_displacement"]["xy".index(output[-1])])
    if output == "speed":
        return float(summary["speed"]["along_axis_m_per_s"])
    v = summary["speed"]["body_lengths_per_cycle"]
    return float("nan") if v is None else float(v)


def simulate_at(summary: dict, output: str, times) -> list[float]:
    """A trajectory output interpolated (linearly) at ``times`` (s); NaN outside the run."""
    traj = summary["trajectory"]
    t = np.array([r["t"] for r in traj], float)
    if output == "opening":
        y = np.array([np.nan if r["opening"] is None else r["opening"] for r in traj], float)
    else:
        y = np.array([r["centroid"]["xy".index(output[-1])] for r in traj], float)
    return [float(np.interp(s, t, y)) if t[0] <= s <= t[-1] else float("nan") for s in times]
