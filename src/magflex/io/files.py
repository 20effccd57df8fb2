"""Output folders and files that are complete or absent.

* :func:`outdir` creates a folder (and checks that it is a writable folder).
* :func:`atomic_write_text`, :func:`write_json`, :func:`write_csv` write to a temporary
  file in the same folder and rename it over the target (``os.replace`` is atomic on
  POSIX and Windows): a reader, or a run killed half-way, never sees a partial file.
* :func:`append_jsonl` / :func:`read_jsonl`: an append-only journal of JSON lines, flushed
  and fsync'ed line by line; a truncated last line (a kill during a write) is dropped on
  reading, with a message.

Errors: a path that exists but is not a folder, or a folder that cannot be written, raises
:class:`AtomicWriteError` (a :class:`~magflex.errors.MagflexInputError`: bad input, exit 2)
naming the path.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np

from ..errors import MagflexInputError


class AtomicWriteError(MagflexInputError):
    """An output path cannot be used (not a folder, not writable)."""


def outdir(path) -> Path:
    """Create the output folder ``path`` (with parents) and return it as a Path."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise AtomicWriteError(f"Input output folder must be a folder; instead received "
                                       f"{str(p)!r}, and {str(q)!r} is a file")
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AtomicWriteError(f"Input output folder {str(p)!r} cannot be created: {exc.strerror}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise AtomicWriteError(f"Input output folder {str(p)!r} is not writable")
    return p


def _jsonable(v):
    """numpy scalars/arrays to plain Python; non-finite floats to None (strict JSON)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Path):
        return str(v)
    return v


def to_json(obj, indent=None) -> str:
    """Strict JSON text of ``obj`` (numpy types converted, NaN/inf as null)."""
    return json.dumps(_jsonable(obj), indent=indent, allow_nan=False)


def read_toml(path, what: str, file_error):
    """(Path, dict) of the TOML file at ``path``: a missing file is a MagflexInputError naming
    the ``what`` file, invalid TOML ``file_error("<file>", message)``."""
    path = Path(path)
    if not path.is_file():
        raise MagflexInputError(f"Input {what} file must be an existing file; instead received {str(path)!r}")
    try:
        return path, tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise file_error("<file>", f"{path} is not valid TOML: {exc}") from None


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + rename)."""
    if not isinstance(text, str):
        raise TypeError(f"atomic_write_text writes str, not {type(text).__name__}")
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder + rename)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise AtomicWriteError(f"cannot write {str(path)!r}: {exc.strerror}") from None
    replaced = False
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        replaced = True
    finally:   # on any failure (a kill included) no temporary file is left behind
        if not replaced:
            _unlink_quietly(tmp)
    return path


def _unlink_quietly(tmp):
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def write_json(path, obj) -> Path:
    """``obj`` as indented strict JSON (numpy types converted, NaN/inf written as null)."""
    return atomic_write_text(path, to_json(obj, indent=2) + "\n")


def write_csv(path, rows: list[dict]) -> Path:
    """Rows (dicts with the same keys, in the order of the first) as CSV."""
    if not rows:
        raise ValueError(f"no rows to write to {path}")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def append_jsonl(fh, obj, sync=True) -> None:
    """Append one JSON line to the open text file ``fh``, flushed (it survives a kill of
    the process) and, with ``sync``, fsync'ed (it survives a crash of the machine)."""
    fh.write(to_json(obj) + "\n")
    fh.flush()
    if sync:
        os.fsync(fh.fileno())


def read_jsonl(path) -> list:
    """The JSON objects of a journal, one per line.  A last line that does not parse (a
    write cut by a kill) is dropped with a warning; a bad line before the last raises
    :class:`MagflexInputError` (the file is not a journal of ours)."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8").split("\n")
    complete = lines[:-1]      # text after the last newline is an unfinished line
    tail = lines[-1]
    out = []
    for k, line in enumerate(complete):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if k == len(complete) - 1 and not tail:
                warnings.warn(f"{path}: dropped a truncated last line (an interrupted write)",
                              RuntimeWarning, stacklevel=2)
                break
            raise MagflexInputError(f"Input journal {str(path)!r} line {k + 1} is not JSON: it is "
                                    "not a magflex journal (delete it or use --restart)") from None
    if tail.strip():
        warnings.warn(f"{path}: dropped a truncated last line (an interrupted write)",
                      RuntimeWarning, stacklevel=2)
    return out


def read_csv_columns(path, what: str, required, optional=()):
    """Numeric columns of a CSV file with a header: {name: float array} for the
    ``required`` columns (case-insensitive names) and those of ``optional`` present.
    A missing file, a missing column or a cell that is not a finite number raises
    :class:`MagflexInputError` naming the file, the row and the column."""
    import csv as _csv

    path = Path(path)
    if not path.is_file():
        raise MagflexInputError(f"Input {what} must be an existing CSV file; instead received {str(path)!r}")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = list(_csv.DictReader(fh))
    if not rows:
        raise MagflexInputError(f"Input {what} {str(path)!r} must have a header and rows; it has no rows")
    cols = {c.strip().lower(): c for c in rows[0] if c is not None}
    missing = [c for c in required if c.lower() not in cols]
    if missing:
        raise MagflexInputError(f"Input {what} {str(path)!r} must have the columns {list(required)}; "
                                f"instead received columns {list(rows[0])}")
    out = {}
    for name in [*required, *[o for o in optional if o.lower() in cols]]:
        key = cols[name.lower()]
        vals = []
        for k, r in enumerate(rows):
            try:
                v = float(r[key])
            except (TypeError, ValueError):
                raise MagflexInputError(f"Input {what} {str(path)!r} row {k + 2} column {key!r} must be a "
                                        f"number; instead received {r[key]!r}") from None
            if not math.isfinite(v):
                raise MagflexInputError(f"Input {what} {str(path)!r} row {k + 2} column {key!r} must be "
                                        f"finite; instead received {r[key]!r}")
            vals.append(v)
        out[name] = np.array(vals)
    return out
