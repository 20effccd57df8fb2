"""Key paths into a parsed design file (``"particles.layout.gap"``, ``"matrix.width"``,
``"program.period"``): read, set on a copy, list, find the schema kind of, suggest near ones.

A key path is a dotted sequence of table keys of the TOML file (no list indices).  Its
*kind* comes from the design schema (:mod:`magflex.design.schema` for design files,
:data:`magflex.robots.designfile.SCHEMA` for robot files); keys the schema passes on
unchecked (a robot template's ``[robot.parameters]``) have no kind, and the base design's
own value then tells what the key holds.
"""
from __future__ import annotations

import copy
import difflib

from ..design.schema.kinds import Material, Table

_MISSING = object()


def get(raw: dict, path: str, default=_MISSING):
    """The value at ``path`` in the nested dict ``raw`` (``default`` if absent)."""
    node = raw
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            if default is _MISSING:
                raise KeyError(path)
            return default
        node = node[part]
    return node


def with_values(raw: dict, assignments: dict) -> dict:
    """A deep copy of ``raw`` with each ``{path: value}`` of ``assignments`` set (the
    tables on the way are created when missing)."""
    out = copy.deepcopy(raw)
    for path, value in assignments.items():
        *parents, last = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def leaf_paths(raw: dict, prefix: str = "") -> list[str]:
    """Every key path of ``raw`` that holds a value (not a table)."""
    out = []
    for k, v in raw.items():
        p = f"{prefix}.{k}" if prefix else str(k)
        out += leaf_paths(v, p) if isinstance(v, dict) else [p]
    return out


def schema_paths(table: Table, prefix: str = "") -> list[str]:
    """Every key path the schema ``table`` knows (tables descended, material forms too)."""
    out = []
    for k, key in table.keys.items():
        p = f"{prefix}.{k}" if prefix else k
        kind = key.kind
        if isinstance(kind, Table) and kind.keys:
            out += schema_paths(kind, p)
        elif isinstance(kind, Material):
            out.append(p)
            for form in kind.forms:
                out += [f"{p}.{q}" for q in {**form.keys, **kind.common}]
        else:
            out.append(p)
    return sorted(set(out))


def kind_at(table: Table, path: str):
    """The schema kind of the key at ``path``: a Kind, ``None`` when the schema passes the
    key on unchecked (a table without declared keys on the way), or ``_MISSING`` when the
    schema has no such key."""
    kind = table
    for part in path.split("."):
        if isinstance(kind, Table):
            if not kind.keys:
                return None          # e.g. robot.parameters: the template checks its keywords
            if part not in kind.keys:
                return _MISSING
            kind = kind.keys[part].kind
        elif isinstance(kind, Material):
            keys = {**kind.common, **{k: v for f in kind.forms for k, v in f.keys.items()}}
            if part not in keys:
                return _MISSING
            kind = keys[part].kind
        else:
            return _MISSING
    return kind


def is_missing(kind) -> bool:
    return kind is _MISSING


def nearest(path: str, candidates, n: int = 3) -> list[str]:
    """Up to ``n`` of ``candidates`` closest to ``path`` (by the whole path, then by its last
    key); the siblings of the deepest existing table when none is close."""
    cands = sorted(set(candidates))
    close = difflib.get_close_matches(path, cands, n=n, cutoff=0.6)
    if not close:
        last = path.split(".")[-1]
        close = [c for c in cands if difflib.SequenceMatcher(None, c.split(".")[-1], last).ratio() > 0.7][:n]
    if not close:
        head = path.rsplit(".", 1)[0] if "." in path else ""
        close = [c for c in cands if head and c.startswith(head + ".")][:n] or cands[:n]
    return close
