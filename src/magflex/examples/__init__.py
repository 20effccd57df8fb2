"""The built-in example design files (package data): the paper's compression, bending and
compressive-bending strips, a particle pair and the Fig. 9 row.

>>> from magflex import examples
>>> examples.path("compression")          # a pathlib.Path to compression.toml
"""
from __future__ import annotations

from pathlib import Path

from ..validate import fail

FOLDER = Path(__file__).resolve().parent


def names() -> list[str]:
    """Names of the built-in examples (file stems)."""
    return sorted(p.stem for p in FOLDER.glob("*.toml"))


def path(name: str) -> Path:
    """The design file of the built-in example ``name`` (with or without ``.toml``)."""
    stem = name[:-5] if name.endswith(".toml") else name
    p = FOLDER / f"{stem}.toml"
    if not p.is_file():
        fail("example", f"one of {', '.join(names())}", name)
    return p
