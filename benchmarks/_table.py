"""Tiny helpers shared by the benchmark scripts: timing, peak memory, a printed table.

Importing it turns the calibration disk cache off (``MAGFLEX_CACHE_DIR=off``, unless it is
set): the benchmarks time the 3D calibrations as a first run does."""
from __future__ import annotations

import os
import resource
import time
import tracemalloc

os.environ.setdefault("MAGFLEX_CACHE_DIR", "off")


def timed(fn, repeat=5):
    """(median seconds over ``repeat`` warm runs, result, peak traced MB of one run)."""
    fn()  # warm caches (harmonic tables, imports)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    times.sort()
    return times[len(times) // 2], out, peak


def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def table(rows, cols):
    w = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in cols}
    print("  ".join(c.ljust(w[c]) for c in cols))
    print("  ".join("-" * w[c] for c in cols))
    for r in rows:
        print("  ".join(str(r[c]).ljust(w[c]) for c in cols))
