"""A persistent cache on disk: a folder of JSON records, one file per digest key.

The rod's 3D FEM calibrations (:mod:`magflex.mechanics.rod.calibration`,
:mod:`magflex.mechanics.rod.joints`) are kept here, so that a second run of the same design
in a new process (``magflex deform``/``robot``/``simulate``) reads them instead of meshing
and solving the 3D FEMs again.

* Location: the environment variable ``MAGFLEX_CACHE_DIR``; unset, ``$XDG_CACHE_HOME/magflex``
  (``~/.cache/magflex`` without ``XDG_CACHE_HOME``).  ``MAGFLEX_CACHE_DIR=off`` (or empty)
  disables the cache: nothing is read or written.
* Files: ``<kind>-<key>.json`` (``key`` a hex digest of the inputs), written atomically by
  :func:`magflex.io.files.atomic_write_bytes`.  Each holds ``{"stamp": ..., "record": ...}``;
  the stamp is the record format's version, the magflex version, a digest of magflex's
  source code and the versions of numpy, scipy and ngsolve.  A record with another stamp is
  a miss (and is overwritten when the value is computed again), so a change of code or
  format never reuses an old value.
* Floats are written with ``repr`` (Python's ``json``), so they read back bit for bit; a
  record that holds a non-finite float is not written.
* A file that cannot be read or parsed is a miss (it is recomputed and overwritten); a
  folder that cannot be written is skipped with one warning.  Delete the folder to clear it.
"""
from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .files import AtomicWriteError, atomic_write_bytes

FORMAT = 1
_OFF = ("", "off")
_KEY = re.compile(r"[0-9a-f]{8,64}")
_NAME = re.compile(r"[a-z][a-z0-9_]*")
_warned: set = set()


def cache_dir() -> Path | None:
    """The cache folder (module docstring), or None when the cache is disabled."""
    env = os.environ.get("MAGFLEX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "magflex"


def stamp() -> dict:
    """What a record is valid for: format, magflex version and source, numerical libraries."""
    if not hasattr(stamp, "_value"):
        from importlib import metadata

        from .. import __version__
        from .runstore import source_digest

        libs = {}
        for name in ("numpy", "scipy", "ngsolve"):
            try:
                libs[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                libs[name] = None
        stamp._value = {"format": FORMAT, "magflex": __version__, "source": source_digest(), **libs}
    return dict(stamp._value)


def _path(kind: str, key: str) -> Path | None:
    if not (_NAME.fullmatch(kind) and isinstance(key, str) and _KEY.fullmatch(key)):
        raise ValueError(f"cache kind {kind!r} / key {key!r}: a lower-case name and a hex digest")
    folder = cache_dir()
    return None if folder is None else folder / f"{kind}-{key}.json"


def load(kind: str, key: str):
    """The record stored under (kind, key), or None (disabled, absent, unreadable, corrupt or
    written by another format or code version)."""
    path = _path(kind, key)
    if path is None:
        return None
    try:
        data = json.loads(path.read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):   # absent, unreadable, not JSON
        return None
    if not isinstance(data, dict) or "record" not in data or data.get("stamp") != stamp():
        return None
    return data["record"]


def load_into(kind: str, key: str, key_field: str, preload, memory: dict) -> None:
    """Hand the record (kind, key) to ``preload`` (which puts it into the in-memory cache
    ``memory``) when it is a dict whose ``key_field`` is ``key``; a record that ``preload``
    cannot read is dropped from ``memory`` (the value is then computed again)."""
    rec = load(kind, key)
    if isinstance(rec, dict) and rec.get(key_field) == key:
        try:
            preload(rec)
        except (KeyError, TypeError, ValueError):     # a malformed record: recomputed
            memory.pop(key, None)


def _finite(v) -> bool:
    """True unless a float in ``v`` (nested dicts, lists, numpy arrays) is NaN or inf."""
    if isinstance(v, dict):
        return all(_finite(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return all(_finite(x) for x in v)
    if isinstance(v, (np.ndarray, float, np.floating)):
        a = np.asarray(v)
        return a.dtype.kind not in "fc" or bool(np.all(np.isfinite(a)))
    return True


def _plain(v):
    """numpy scalars and arrays as Python numbers and lists (exact)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON")


def save(kind: str, key: str, record) -> Path | None:
    """Store ``record`` (JSON types, numpy allowed) under (kind, key); returns the file, or None
    when the cache is disabled, the record holds a non-finite float or the folder cannot be
    written (warned once per folder)."""
    path = _path(kind, key)
    if path is None or record is None or not _finite(record):    # strict JSON has no NaN / inf
        return None
    text = json.dumps({"stamp": stamp(), "record": record}, allow_nan=False, default=_plain)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return atomic_write_bytes(path, text.encode("utf-8"))
    except (OSError, AtomicWriteError) as exc:
        if str(path.parent) not in _warned:
            _warned.add(str(path.parent))
            warnings.warn(f"magflex cache {str(path.parent)!r} cannot be written ({exc}); set "
                          "MAGFLEX_CACHE_DIR to another folder, or to 'off'", RuntimeWarning,
                          stacklevel=2)
        return None
