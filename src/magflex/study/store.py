"""The study's results: an xarray Dataset in a zarr store, written point by point.

Folder ``OUT/<name>/``:

* ``study.zarr`` -- the Dataset.  Grid studies: one dimension per parameter (its coordinate
  in SI with ``units`` and ``key_path`` attributes); LHS studies: a ``point`` dimension with
  one variable per parameter.  ``B`` (T) and ``t`` (s) are the study's field and time axes
  when measures read at fields or times.  One variable per measure (``units``, ``command``,
  ``output``); ``status`` (int8: 0 pending, 1 converged, 2 not_converged, 3 failed; CF
  ``flag_values`` / ``flag_meanings``), ``message`` (the reason of a point that did not
  converge or failed) and ``time_s`` per point.
* ``study.json`` -- the study's digest, the point count and the store's layout, written
  (atomically) once the empty store exists.

Writes are atomic per point: a batch of finished points writes its values first and its
``status`` last, and zarr's local store replaces every chunk file atomically (temporary
file + rename), so a kill leaves each point either committed (status set, values written)
or pending (recomputed on the next run).  The empty store is built under a temporary name
and renamed into place.  A folder holding another study (another digest: the study file,
its base design or magflex's code changed) is not resumed: its files move to
``superseded-<digest>/`` and a fresh store is started (said in the notes).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import MissingDependencyError
from ..io.files import outdir, write_json
from .points import shape
from .tasks import STATUS

STORE = "study.zarr"
META = "study.json"
OUTPUT_FILES = (STORE, META, "study.csv", "plots")


def _xarray():
    try:
        import xarray as xr
        import zarr
    except ImportError:
        raise MissingDependencyError("xarray and zarr", "dask", "magflex sweep") from None
    return xr, zarr


def point_dims(study) -> tuple:
    return ("point",) if study.sampling == "lhs" else tuple(p.name for p in study.parameters)


def measure_dims(study, m) -> tuple:
    extra = ()
    if m.axis == "field" and m.at is not None:
        extra = ("B",)
    elif m.axis == "time":
        extra = ("t",)
    return point_dims(study) + extra


def skeleton(study, pts):
    """The empty Dataset of ``study`` (every value NaN, every point pending)."""
    xr, _ = _xarray()
    from .. import __version__

    dims, shp = point_dims(study), shape(study)
    coords, data = {}, {}
    if study.sampling == "lhs":
        coords["point"] = ("point", np.arange(study.samples))
        for p in study.parameters:
            data[p.name] = ("point", np.array([pt.coords[p.name] for pt in pts], float),
                            {"units": p.units, "key_path": p.key, "bounds": list(p.bounds)})
    else:
        for p in study.parameters:
            vals = np.array(p.values, dtype=object if p.form == "text" else float)
            coords[p.name] = (p.name, vals.astype(str) if p.form == "text" else vals,
                              {"units": p.units, "key_path": p.key})
    if study.fields:
        coords["B"] = ("B", np.array(study.fields), {"units": "T", "long_name": "applied field"})
    if study.times:
        coords["t"] = ("t", np.array(study.times), {"units": "s", "long_name": "time"})
    for m in study.measures:
        md = measure_dims(study, m)
        full = shp + tuple(len(coords[d][1]) for d in md[len(dims):])
        data[m.name] = (md, np.full(full, np.nan), {"units": m.units, "command": m.command,
                                                   "output": m.output})
    data["status"] = (dims, np.zeros(shp, np.int8),
                      {"flag_values": list(STATUS.values()), "flag_meanings": " ".join(STATUS)})
    data["message"] = (dims, np.full(shp, "", dtype=object), {})   # variable-length strings
    data["time_s"] = (dims, np.full(shp, np.nan), {"units": "s", "long_name": "compute time of the point"})
    return xr.Dataset(data, coords=coords, attrs={
        "study": study.name, "digest": study.digest, "design": str(study.design_path),
        "sampling": study.sampling, "magflex": __version__,
        **({"lhs_samples": study.samples, "lhs_seed": study.seed} if study.sampling == "lhs" else {})})


class StudyStore:
    """The store of one study in ``folder`` (created, reused, or started afresh; ``notes``
    says which)."""

    def __init__(self, folder, study, pts):
        _, zarr = _xarray()
        self.folder = outdir(folder)
        self.study = study
        self.notes: list[str] = []
        self.path = self.folder / STORE
        meta = self._meta()
        if meta is not None and meta.get("digest") != study.digest:
            kept = self._supersede(meta.get("digest") or "unknown")
            self.notes.append(f"{self.folder} holds another study (digest {meta.get('digest')} != "
                              f"{study.digest}: the study file, its base design or magflex changed): "
                              f"not resumed; starting a fresh store (the old files are kept in {kept})")
            meta = None
        if meta is None or not self.path.is_dir():
            if self.path.exists():        # an empty store cut by a kill before study.json
                shutil.rmtree(self.path)
            self._create(pts)
        self.group = zarr.open_group(str(self.path), mode="r+")
        self.dims = point_dims(study)

    def _meta(self):
        f = self.folder / META
        if not f.is_file():
            return None
        try:
            return json.loads(f.read_text())
        except json.JSONDecodeError:
            self.notes.append(f"{f} is not readable JSON: starting a fresh store")
            return {"digest": None}

    def _supersede(self, digest) -> Path:
        dest = self.folder / f"superseded-{digest}"
        dest.mkdir(exist_ok=True)
        for name in OUTPUT_FILES:
            src = self.folder / name
            if src.exists():
                os.replace(src, dest / name)
        return dest

    def _create(self, pts):
        tmp = self.folder / f".{STORE}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        skeleton(self.study, pts).to_zarr(str(tmp), mode="w", consolidated=False)
        os.replace(tmp, self.path)
        write_json(self.folder / META, {"digest": self.study.digest, "study": str(self.study.path),
                                        "points_total": len(pts), "shape": list(shape(self.study)),
                                        "dims": list(point_dims(self.study)), "store": STORE})

    # -- reading and writing --------------------------------------------------------------
    def status(self) -> np.ndarray:
        """The status code of every point, flat (C order)."""
        return np.asarray(self.group["status"][...]).ravel()

    def done(self, retry_failed=False) -> set:
        """Flat indices of the points not to compute again."""
        st = self.status()
        keep = st == STATUS["converged"] if retry_failed else st != STATUS["pending"]
        return set(np.flatnonzero(keep).tolist())

    def write(self, batch):
        """Commit the finished ``(point, result)`` pairs: values first, status last."""
        if not batch:
            return
        for m in self.study.measures:
            arr = self.group[m.name]
            data = np.asarray(arr[...])
            for pt, res in batch:
                data[pt.position] = res["values"].get(m.name, np.nan)
            arr[...] = data
        for name, key in (("message", "message"), ("time_s", "time_s")):
            arr = self.group[name]
            data = np.asarray(arr[...])
            for pt, res in batch:
                data[pt.position] = res[key]
            arr[...] = data
        arr = self.group["status"]
        data = np.asarray(arr[...])
        for pt, res in batch:
            data[pt.position] = STATUS[res["status"]]
        arr[...] = data

    def dataset(self):
        """The whole Dataset, loaded."""
        xr, _ = _xarray()
        return xr.open_zarr(str(self.path), consolidated=False).load()
