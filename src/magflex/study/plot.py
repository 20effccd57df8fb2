"""Plots of a study (PNG, matplotlib Agg), one or two per measured output:

* grid: ``<output>_lines.png`` -- the output against the first dimension that varies, one
  line per value of the second; ``<output>_map.png`` -- a map over the first two (further
  dimensions at their first value, said in the title);
* LHS: ``<output>_lhs.png`` -- the output against each parameter (one panel each), coloured
  by the next parameter.

Axes are labelled with the coordinate's name and units (SI); NaN (a state that did not
converge, a point that failed or is pending) leaves a gap.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.files import outdir
from ..io.plot import pyplot, save_figure


def _label(ds, name):
    u = ds[name].attrs.get("units", "")
    return f"{name} ({u})" if u and u != "1" else name


def _numeric(ds, dim):
    return np.issubdtype(np.asarray(ds[dim].values).dtype, np.number)


def _xvals(ds, dim):
    return np.asarray(ds[dim].values, float) if _numeric(ds, dim) else np.arange(ds.sizes[dim])


def _value_label(ds, dim, j):
    v = ds[dim].values[j]
    u = ds[dim].attrs.get("units", "")
    return f"{dim} = {v:.4g} {u if u != '1' else ''}".rstrip() if _numeric(ds, dim) else f"{dim} = {v}"


def plot_study(ds, study, folder) -> list[Path]:
    folder = outdir(folder)
    out = []
    for m in study.measures:
        da = ds[m.name]
        if study.sampling == "lhs":
            out.append(_lhs(ds, da, study, folder / f"{m.name}_lhs.png"))
            continue
        varying = [d for d in da.dims if da.sizes[d] > 1]
        if not varying:
            continue
        fixed = {d: 0 for d in da.dims if d not in varying[:2]}
        sub = da.isel(fixed)
        note = ", ".join(f"{d} = {ds[d].values[0]}" for d in fixed if da.sizes[d] > 1)
        out.append(_lines(ds, sub, varying, folder / f"{m.name}_lines.png", note))
        if len(varying) >= 2:
            out.append(_map(ds, sub, varying, folder / f"{m.name}_map.png", note))
    return out


def _lines(ds, da, varying, png, note):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    x = varying[0]
    series = [None] if len(varying) == 1 else range(da.sizes[varying[1]])
    for j in series:
        y = da if j is None else da.isel({varying[1]: j})
        lab = None if j is None else _value_label(ds, varying[1], j)
        ax.plot(_xvals(ds, x), np.asarray(y.transpose(x).values, float), "-o", ms=3, label=lab)
    if not _numeric(ds, x):
        ax.set_xticks(np.arange(ds.sizes[x]), [str(v) for v in ds[x].values])
    ax.set(xlabel=_label(ds, x), ylabel=_label(ds, da.name), title=f"{da.name}" + (f" ({note})" if note else ""))
    ax.grid(alpha=0.3)
    if len(varying) > 1:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, png)


def _map(ds, da, varying, png, note):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    x, y = varying[0], varying[1]
    Z = np.asarray(da.transpose(y, x).values, float)
    mesh = ax.pcolormesh(_xvals(ds, x), _xvals(ds, y), Z, shading="nearest")
    fig.colorbar(mesh, ax=ax, label=_label(ds, da.name))
    ax.set(xlabel=_label(ds, x), ylabel=_label(ds, y), title=f"{da.name}" + (f" ({note})" if note else ""))
    fig.tight_layout()
    return save_figure(fig, png)


def _lhs(ds, da, study, png):
    plt = pyplot()
    names = [p.name for p in study.parameters]
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.8), squeeze=False)
    extra = [d for d in da.dims if d != "point"]
    vals = np.asarray(da.isel({d: -1 for d in extra}).values, float)   # the last field / time
    for k, (ax, name) in enumerate(zip(axes[0], names)):
        c = ds[names[(k + 1) % len(names)]].values if len(names) > 1 else None
        sc = ax.scatter(ds[name].values, vals, c=c, s=14)
        if c is not None:
            fig.colorbar(sc, ax=ax, label=_label(ds, names[(k + 1) % len(names)]))
        ax.set(xlabel=_label(ds, name), ylabel=_label(ds, da.name))
        ax.grid(alpha=0.3)
    at = ", ".join(f"{d} = {ds[d].values[-1]:.4g} {ds[d].attrs.get('units', '')}" for d in extra)
    fig.suptitle(f"{da.name}: Latin hypercube ({study.samples} samples)" + (f", at {at}" if at else ""))
    fig.tight_layout()
    return save_figure(fig, png)
