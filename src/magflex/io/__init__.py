"""Input/output at the edges: output folders, atomic file writers, append-only journals,
ParaView files (VTU/PVD through meshio) and progress bars.

Nothing here computes physics; solvers and ``deform`` write through these helpers so that
every file is either complete or absent (written to a temporary file and renamed).
"""
from .files import (AtomicWriteError, append_jsonl, atomic_write_text, outdir, read_jsonl,
                    write_csv, write_json)
from .progress import progress
from .vtk import write_pvd, write_vtu

__all__ = ["outdir", "atomic_write_text", "write_csv", "write_json", "append_jsonl",
           "read_jsonl", "AtomicWriteError", "progress", "write_vtu", "write_pvd"]
