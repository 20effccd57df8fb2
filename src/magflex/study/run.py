"""Running a study on Dask: the points the store does not hold yet, each a task
(:func:`magflex.study.tasks.evaluate`) on a ``dask.distributed`` cluster, committed to the
store as they finish; then the CSV and the plots.

Cluster: a :class:`~distributed.LocalCluster` of ``workers`` processes with one thread each
(default: 2, or the machine's cores when fewer), or the scheduler at ``scheduler``
(``tcp://host:port``; its workers must be able to import magflex and read the base
design), or a ``client`` the caller made (tests: an in-process client).  Finished points
are written in batches (at most ``FLUSH_S`` seconds or ``FLUSH_POINTS`` points after the
first of them finished), so a kill loses at most the uncommitted ones.
"""
from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError, MissingDependencyError
from ..io.checkpoint import checkpoint
from ..io.files import atomic_write_text
from ..io.progress import progress as progress_bar
from .points import points, shape
from .spec import Study, load_study
from .store import StudyStore, point_dims
from .tasks import STATUS, Task, evaluate

FLUSH_S = 1.0
FLUSH_POINTS = 50
CONNECT_TIMEOUT_S = 5.0
DEFAULT_WORKERS = 2
# Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (against unmanaged
# memory growth).  An explicit trim threshold turns glibc's dynamic mmap threshold off, so
# every array above 128 KB (the robots' Newton matrices, a few hundred squared) is an mmap,
# a page-faulting zero fill and a munmap: the swimmer's cycle ran 1.4-1.9x slower in a
# worker than in a plain process (a quarter of a transporter sweep's CPU time was the
# kernel's; a 1000-point rod sweep ran at 2.94 points/s on one worker, 0.95 without it,
# though beside other jobs).  Our tasks are
# CPU-bound and small, so our local workers keep glibc's default; a MALLOC_TRIM_THRESHOLD_
# in the user's own environment still reaches them (the nanny prefers it).
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


def _distributed():
    try:
        import distributed
    except ImportError:
        raise MissingDependencyError("dask.distributed", "dask", "magflex sweep") from None
    return distributed


@contextlib.contextmanager
def dask_client(workers=None, scheduler=None):
    """A Dask client: of the scheduler at ``scheduler``, else of a new local cluster with
    ``workers`` single-threaded processes.  An unreachable scheduler is bad input."""
    distributed = _distributed()
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise MagflexInputError(f"Input --scheduler must be the address of a running Dask scheduler "
                                    f"(e.g. tcp://127.0.0.1:8786); instead received {scheduler!r}, which "
                                    f"did not answer within {CONNECT_TIMEOUT_S:g} s ({exc})") from None
        with client:
            yield client
        return
    n = workers or min(DEFAULT_WORKERS, os.cpu_count() or 1)
    if n < 1:
        raise MagflexInputError(f"Input --workers must be a positive integer; instead received {workers!r}")
    import dask

    with dask.config.set(WORKER_CONFIG):      # read by the nannies as they are made
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
    with cluster, distributed.Client(cluster) as client:
        yield client


def task_of(study: Study, pt) -> Task:
    return Task(study.design_raw, study.design_kind, str(study.design_path), pt.assignments,
                study.measures, study.fields, study.times)


def run_study(study, out="out", workers=None, scheduler=None, client=None, retry_failed=False,
              progress=None, plots=True) -> dict:
    """Run (or resume) a study; returns the summary (the ``--json`` object)."""
    t0 = time.perf_counter()
    if not isinstance(study, Study):
        study = load_study(study)
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise MagflexInputError(f"Input --workers must be a positive integer; instead received {workers!r}")
    pts = points(study)
    store = StudyStore(Path(out) / study.name, study, pts)
    done = store.done(retry_failed)
    todo = [p for p in pts if p.index not in done]
    if todo:
        if client is not None:
            _compute(client, study, store, todo, progress)
        else:
            with dask_client(workers, scheduler) as cl:
                _compute(cl, study, store, todo, progress)
    ds = store.dataset()
    files = [str(store.path), str(store.folder / "study.json"), write_csv(ds, store.folder / "study.csv")]
    if plots:
        from .plot import plot_study

        files += [str(f) for f in plot_study(ds, study, store.folder / "plots")]
    return _summary(study, ds, store, len(pts), len(todo), files, time.perf_counter() - t0)


def _compute(client, study, store, todo, progress):
    distributed = _distributed()
    futures = {client.submit(evaluate, task_of(study, p), pure=False): p for p in submission_order(study, todo)}
    batch, first = [], None
    committed = 0
    for fut in progress_bar(distributed.as_completed(futures), desc=f"study {study.name}",
                            total=len(futures), enable=progress):
        batch.append((futures[fut], fut.result()))
        first = first or time.perf_counter()
        if len(batch) >= FLUSH_POINTS or time.perf_counter() - first >= FLUSH_S:
            store.write(batch)
            for n in range(committed + 1, committed + len(batch) + 1):
                checkpoint("study", n)      # (the resume tests' kill: after the n-th commit)
            committed += len(batch)
            batch, first = [], None
    store.write(batch)


def submission_order(study, todo) -> list:
    """Grid points with the first parameter varying fastest: workers that start together
    take different values of it (when it changes the geometry, each computes its own rod
    calibration and the points after them read it from the calibration cache instead of
    solving the same 3D FEM side by side)."""
    if study.sampling == "lhs":
        return list(todo)
    shp = shape(study)
    return sorted(todo, key=lambda p: np.ravel_multi_index(p.position, shp, order="F"))


def write_csv(ds, path) -> str:
    """The dataset as one table: a row per point (and field / time), units in the column
    names (``gap_R``, ``B_T``, ``bending_angle_deg``)."""
    df = ds.to_dataframe().reset_index()
    names = {}
    for c in df.columns:
        u = (ds[c].attrs.get("units") if c in ds.variables else None) or ""
        names[c] = f"{c}_{u.replace(' ', '').replace('/', '_per_').replace('^', '')}" if u and u != "1" else c
    df = df.rename(columns=names)
    atomic_write_text(path, df.to_csv(index=False))
    return str(path)


def _summary(study, ds, store, total, computed, files, time_s) -> dict:
    st = np.asarray(ds["status"].values).ravel()
    bad = np.flatnonzero((st == STATUS["failed"]) | (st == STATUS["not_converged"]))
    msgs = np.asarray(ds["message"].values).ravel()
    names = {v: k for k, v in STATUS.items()}
    failed = [{"point": int(k), "status": names[int(st[k])], "message": str(msgs[k]),
               **_coords_of(study, ds, int(k))} for k in bad[:100]]
    pending = int(np.sum(st == STATUS["pending"]))
    return {"converged": bool(np.all(st == STATUS["converged"])), "points_total": total,
            "points_computed": computed, "points_reused": total - computed,
            "points_failed": int(bad.size), "points_pending": pending, "store": str(store.path),
            "study": study.name, "digest": study.digest, "sampling": study.sampling,
            "failed": failed, "files": files, "notes": store.notes, "time_s": time_s}


def _coords_of(study, ds, k) -> dict:
    dims = point_dims(study)
    idx = np.unravel_index(k, tuple(ds.sizes[d] for d in dims))
    sel = dict(zip(dims, idx))
    return {p.name: _plain(ds[p.name].isel({d: sel[d] for d in ds[p.name].dims}).values)
            for p in study.parameters}


def _plain(v):
    v = np.asarray(v).item()
    return v if isinstance(v, (str, int, float)) else float(v)
