"""Find the files the figure runs wrote in a run folder (``magflex figures ... --out RUNS``).

:func:`collect` takes the run folder and returns a :class:`Collection`: for every figure of
:mod:`magflex.report.catalogue` its PNG and data files, the robots' animations (read from
``robots_summary.json``: the run folders' names differ between full and quick runs), the
three summaries (parsed JSON), the list of what is missing, and the sets that are *stale*:
written by other code than this (their summary's ``provenance``, magflex's version and the
digest of its source, differs from this installation's; a summary without one is stale
too).  A file counts as present when it exists and is not empty; nothing is computed here
and nothing is written.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from . import catalogue


@dataclass
class Artifact:
    """A file the report shows or links: ``path`` (absolute) or None when ``expected`` is absent."""

    key: str             # unique within the report, e.g. "fig09_force_vs_gap.png"
    figure_set: str
    expected: Path
    path: Path | None
    label: str = ""      # how the page names a missing file (default: ``expected``)

    def describe(self) -> str:
        return self.label or str(self.expected)


@dataclass
class Collection:
    """What :func:`collect` found: ``figures[stem] = {ext: Artifact}``,
    ``animations[key] = {fmt: Artifact}``, ``summaries[set]`` (dict or None), and
    ``missing`` (the absent artifacts and summaries, in catalogue order) and ``stale``
    (figure set -> why its files are not this code's)."""

    runs: Path
    figures: dict = field(default_factory=dict)
    animations: dict = field(default_factory=dict)
    summaries: dict = field(default_factory=dict)
    missing: list = field(default_factory=list)
    stale: dict = field(default_factory=dict)

    def missing_sets(self) -> list:
        """The figure sets with at least one missing artifact (catalogue order)."""
        sets = {a.figure_set for a in self.missing}
        return [s for s in catalogue.SETS if s in sets]

    def sets_to_run(self) -> list:
        """The figure sets with a missing artifact or written by other code (catalogue order)."""
        sets = set(self.missing_sets()) | set(self.stale)
        return [s for s in catalogue.SETS if s in sets]


def staleness(summary: dict) -> str | None:
    """Why a figure set's summary is not this code's (None when it is): its ``provenance``
    is absent, or names another magflex version or source digest."""
    from ..io.runstore import provenance

    here, there = provenance(), summary.get("provenance")
    if not isinstance(there, dict):
        return "written by an unknown version of magflex (no provenance in its summary)"
    if there != here:
        return (f"written by magflex {there.get('magflex')} (source {there.get('source')}); this is "
                f"magflex {here['magflex']} (source {here['source']})")
    return None


def _present(path: Path) -> Path | None:
    return path.resolve() if path.is_file() and path.stat().st_size > 0 else None


def _artifact(key, figure_set, expected) -> Artifact:
    return Artifact(key, figure_set, expected, _present(expected))


def read_summary(path: Path) -> dict | None:
    """The parsed JSON summary at ``path``; None when absent, empty or not valid JSON (the
    figure runs write it atomically, so a bad file is one that a run did not write)."""
    if _present(path) is None:
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


def animation_folder(runs: Path, entry: dict) -> Path:
    """The run folder of a robots-in-time entry of ``robots_summary.json``, inside ``runs``
    (the summary may hold a path relative to where the run was started: only its name is used)."""
    return runs / Path(entry["run_folder"]).name


def collect(runs) -> Collection:
    """Every artifact of the catalogue in the run folder ``runs`` (see the module docstring)."""
    runs = Path(runs)
    c = Collection(runs=runs.resolve() if runs.exists() else runs)
    for s in catalogue.SETS:
        p = runs / catalogue.SUMMARIES[s]
        c.summaries[s] = read_summary(p)
        if c.summaries[s] is None:
            c.missing.append(Artifact(p.name, s, p, None))
        elif (why := staleness(c.summaries[s])) is not None:
            c.stale[s] = why
    for spec in catalogue.FIGURES:
        arts = {ext: _artifact(f"{spec.stem}.{ext}", spec.figure_set, runs / f"{spec.stem}.{ext}")
                for ext in ("png", *spec.data)}
        c.figures[spec.stem] = arts
        c.missing += [a for a in arts.values() if a.path is None]
    robots = c.summaries.get("robots") or {}
    for key, _ in catalogue.ANIMATIONS:
        entry = robots.get(key)
        folder = runs if entry is None else animation_folder(runs, entry)
        arts = {fmt: _artifact(f"{key}.{fmt}", "robots", folder / f"robot.{fmt}")
                for fmt in catalogue.ANIMATION_FORMATS}
        if entry is None:   # the run folder is named in the summary
            for fmt, a in arts.items():
                a.path = None
                a.label = f"robot.{fmt} of the {key} run (its folder is named in robots_summary.json)"
        c.animations[key] = arts
        c.missing += [a for a in arts.values() if a.path is None]
    return c


def run_modes(c: Collection) -> dict:
    """For each figure set: "full", "quick" or None (no summary), as far as the summaries tell.

    Magnetics has no quick mode (its point count is in the summary); a quick deformation run
    has no Figs. 6-8 (b) variants; quick robot runs live in ``<name>-quick`` folders.
    """
    modes = {}
    mag = c.summaries.get("magnetics")
    modes["magnetics"] = None if mag is None else "full"
    dfm = c.summaries.get("deformation")
    if dfm is None:
        modes["deformation"] = None
    else:
        variants = [k for k in dfm if ":" in k and k.split(":", 1)[1] not in ("design", "silicone-stable")]
        modes["deformation"] = "full" if variants else "quick"
    rob = c.summaries.get("robots")
    if rob is None:
        modes["robots"] = None
    else:
        quick = [v for v in rob.values() if isinstance(v, dict)
                 and str(v.get("run_folder", "")).endswith("-quick")]
        modes["robots"] = "quick" if quick else "full"
    return modes
