"""The points of a study: the grid (outer product of the listed and ranged parameters, in
the order of the study file, the last varying fastest) or a Latin hypercube over the
parameters' bounds (:class:`scipy.stats.qmc.LatinHypercube` with the study's seed; each
sample in [lo, hi]).  A point is numbered by its position in :func:`points` (its flat
index in the dataset) and carries its coordinate values and the design-file entries they
become."""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Point:
    index: int               # flat index (C order over the grid, or the LHS sample)
    position: tuple          # grid: the index along each parameter; LHS: (sample,)
    coords: dict             # parameter name -> coordinate value
    assignments: dict        # design key path -> value written into the design file


def shape(study) -> tuple:
    """The dataset's shape over the points: one axis per parameter, or (samples,)."""
    if study.sampling == "lhs":
        return (study.samples,)
    return tuple(len(p.values) for p in study.parameters)


def lhs_samples(study) -> np.ndarray:
    """(samples, parameters) coordinate values of the Latin hypercube, in SI."""
    from scipy.stats import qmc

    lo = np.array([p.bounds[0] for p in study.parameters], float)
    hi = np.array([p.bounds[1] for p in study.parameters], float)
    u = qmc.LatinHypercube(d=len(study.parameters), seed=study.seed).random(study.samples)
    return qmc.scale(u, lo, hi)


def points(study) -> list[Point]:
    params = study.parameters
    out = []
    if study.sampling == "lhs":
        for k, row in enumerate(lhs_samples(study)):
            coords = {p.name: float(x) for p, x in zip(params, row)}
            out.append(Point(k, (k,), coords, _assign(params, row)))
        return out
    for k, pos in enumerate(itertools.product(*(range(len(p.values)) for p in params))):
        vals = [p.values[i] for p, i in zip(params, pos)]
        out.append(Point(k, pos, {p.name: v for p, v in zip(params, vals)}, _assign(params, vals)))
    return out


def _assign(params, vals) -> dict:
    return {p.key: p.design_value(v) for p, v in zip(params, vals)}
