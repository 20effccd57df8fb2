"""ParaView output through meshio: one state as a VTU file, a time or field series as a PVD
collection of VTU files.

Points are in metres; point data arrays are named with their unit (``displacement_m``).
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .files import atomic_write_text

_CELL_TYPES = {3: "triangle", 4: "quad", 2: "line"}


def write_vtu(path, points, cells, point_data=None, cell_type=None) -> Path:
    """Write an unstructured grid: ``points`` (M, 2 or 3) in m, ``cells`` (K, n) point
    indices (n = 2 lines, 3 triangles, 4 quads unless ``cell_type`` names another meshio
    cell type), ``point_data`` name -> (M,) or (M, c) arrays.  Written atomically."""
    import meshio

    P = np.asarray(points, float)
    if P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    C = np.asarray(cells, dtype=np.int64)
    kind = cell_type or _CELL_TYPES[C.shape[1]]
    data = {}
    for name, arr in (point_data or {}).items():
        a = np.asarray(arr, float)
        if a.ndim == 2 and a.shape[1] == 2:    # ParaView shows 3-component vectors
            a = np.column_stack([a, np.zeros(len(a))])
        data[name] = a
    mesh = meshio.Mesh(P, [(kind, C)], point_data=data)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.vtu")
    meshio.write(str(tmp), mesh, file_format="vtu")
    tmp.replace(path)
    return path


def write_pvd(path, entries) -> Path:
    """A ParaView collection: ``entries`` is a list of (time or field value, VTU path);
    paths are written relative to the PVD's folder."""
    path = Path(path)
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, f in entries:
        rel = Path(f).resolve().relative_to(path.parent.resolve()) if Path(f).is_absolute() else Path(f)
        lines.append(f'    <DataSet timestep="{float(t):.9g}" group="" part="0" file={quoteattr(str(rel))}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    return atomic_write_text(path, "\n".join(lines))
