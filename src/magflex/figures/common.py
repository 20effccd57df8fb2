"""Shared helpers for figure commands: output folder, CSV/JSON writers, progress bars."""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from tqdm.auto import tqdm


def outdir(path) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_csv(path: Path, rows: list[dict]) -> Path:
    if not rows:
        raise ValueError(f"no rows to write to {path}")
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def write_json(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj, indent=2, default=float))
    return path


def progress(iterable, desc: str, total=None, enable: bool | None = None):
    """A tqdm bar on a terminal, silent otherwise (CI logs, pipes)."""
    if enable is None:
        enable = sys.stderr.isatty()
    return tqdm(iterable, desc=desc, total=total, disable=not enable, leave=False)


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
