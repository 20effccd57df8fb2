"""Tiny helpers shared by the benchmark scripts: timing, peak memory, a printed table."""
from __future__ import annotations

import resource
import time
import tracemalloc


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
