"""``magflex report``: the reproduced paper as one self-contained HTML page.

:func:`build_report` reads the figure runs in ``runs`` (what ``magflex figures
magnetics|deformation|robots --out RUNS`` wrote), optionally first runs the figure sets
that have missing files or are stale (written by other code: see
:mod:`magflex.report.collect`; ``run="quick"`` or ``"full"``), copies every figure, data file,
animation and summary into ``OUT/files/`` and the example designs into ``OUT/designs/``,
and writes ``OUT/index.html`` (every link relative: the folder can be moved or served as
is) and ``OUT/report.json`` (what was found, missing, run, and the computed checks).

Missing files are never silently omitted: the page lists them at the top, the figure's
place says "missing", and the returned status has ``complete = False`` (the CLI exits 4).
Stale sets are listed at the top too, in ``stale`` (set -> reason); ``current`` is True
only for a complete report of this code's runs (the CLI exits 4 otherwise).
Runs that did not converge are shown as such (the paper law's folds make ``figures
deformation`` report unconverged states by design) and do not make the report incomplete.

Errors: an ``OUT`` that is a file or cannot be written raises
:class:`~magflex.io.files.AtomicWriteError`, a ``RUNS`` that is a file
:class:`~magflex.errors.MagflexInputError` (both exit 2).
"""
from __future__ import annotations

import shutil
import time
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

from .. import __version__
from ..errors import MagflexInputError
from ..examples import FOLDER as EXAMPLES
from ..io import atomic_write_text, outdir, write_json
from . import catalogue, markdown, page, tables
from .collect import collect, run_modes

README_SECTIONS = {"validation": "Validation", "decisions": "Decisions and known deviations"}
FEM_TABLE_SECTION = "Validation of the deformation models"
SET_TITLES = {"magnetics": "Magnetics: Figs. 9-12", "deformation": "Deformation: Figs. 3(b), 6-8",
              "robots": "Robots: Figs. 13-15"}


def run_figure_set(figure_set: str, runs: Path, quick: bool) -> float:
    """Run ``magflex figures <figure_set>`` into ``runs`` (magnetics has no quick mode);
    returns the wall time in seconds.  Non-convergence is recorded in the set's summary."""
    t0 = time.perf_counter()
    if figure_set == "magnetics":
        from ..figures.magnetics import make_all
        make_all(runs)
    elif figure_set == "deformation":
        from ..figures.deformation import make_all
        make_all(runs, quick=quick)
    elif figure_set == "robots":
        from ..figures.robots import make_all
        make_all(runs, quick=quick)
    else:
        raise ValueError(f"unknown figure set {figure_set!r}")
    return time.perf_counter() - t0


def _copy(src: Path, dest: Path) -> None:
    if src.resolve() != dest.resolve():
        shutil.copyfile(src, dest)


def copy_artifacts(c, files: Path) -> dict:
    """Copy every present artifact of the collection ``c`` into ``files``; returns
    ``{artifact key: href relative to the page}``."""
    hrefs = {}
    arts = [a for f in c.figures.values() for a in f.values()]
    arts += [a for f in c.animations.values() for a in f.values()]
    for a in arts:
        if a.path is not None:
            _copy(a.path, files / a.key)
            hrefs[a.key] = f"{files.name}/{a.key}"
    for s, name in catalogue.SUMMARIES.items():
        if c.summaries.get(s) is not None:
            _copy(c.runs / name, files / name)
            hrefs[name] = f"{files.name}/{name}"
    return hrefs


def _figures_html(c, figure_set: str, hrefs: dict) -> str:
    parts = []
    for spec in catalogue.figures_of(figure_set):
        arts = c.figures[spec.stem]
        png = arts["png"]
        links = [(a.key, hrefs[a.key]) for a in arts.values() if a.key in hrefs]
        parts.append(page.figure(f"{spec.paper} ({spec.stem})", spec.caption,
                                 hrefs.get(png.key), links, str(png.expected)))
    if figure_set == "robots":
        parts.append("<h3>Animations of the runs in time</h3>")
        for key, title in catalogue.ANIMATIONS:
            arts = c.animations[key]
            notes = [a.describe() for a in arts.values() if a.path is None]
            parts.append(page.animation(title, hrefs.get(arts["gif"].key), hrefs.get(arts["mp4"].key), notes))
    summary = catalogue.SUMMARIES[figure_set]
    if summary in hrefs:
        parts.append(f'<p>Summary of the run: <a href="{page.esc(hrefs[summary])}">{page.esc(summary)}</a></p>')
    return "\n".join(parts)


def _source_links(sources, hrefs) -> str:
    return " ".join(f'<a href="{page.esc(hrefs[s])}">{page.esc(s)}</a>' if s in hrefs else page.esc(s)
                    for s in sources)


def _checks_html(checks, hrefs) -> str:
    rows = [[page.esc(k.figure), page.esc(k.check), page.esc(k.reference), page.esc(k.ours),
             page.esc(k.difference), _source_links(k.sources, hrefs)] for k in checks]
    return page.table(["figure", "check", "reference", "ours (this run)", "difference", "read from"], rows)


def _convergence_html(c) -> str:
    rows = []
    mag = c.summaries.get("magnetics")
    if mag is not None:
        bad = mag.get("not_converged", [])
        rows.append(["magnetics", page.esc("yes" if not bad else f"no: {len(bad)} points"),
                     page.esc("; ".join(bad[:5]))])
    for s in ("deformation", "robots"):
        for key, v in (c.summaries.get(s) or {}).items():
            if isinstance(v, dict) and "converged" in v:
                rows.append([page.esc(f"{s}: {key}"), page.esc("yes" if v["converged"] else "no"),
                             page.esc(v.get("message", ""))])
    if not rows:
        return "<p>No summaries found.</p>"
    return ("<p>From the runs' summaries. <code>converged</code> means every requested state "
            "converged; the paper law's compression curves end at their folds by design (see "
            "Decisions).</p>" + page.table(["run", "converged", "message"], rows))


def copy_designs(designs: Path) -> list[Path]:
    """Copy the example design files the figure sets run (and ``row4.toml``, the rows of
    Figs. 9-12) into ``designs``; returns the copies."""
    used = sorted({n for names in catalogue.DESIGNS.values() for n in names} | {"row4"})
    for name in used:
        _copy(EXAMPLES / f"{name}.toml", designs / f"{name}.toml")
    return [designs / f"{name}.toml" for name in used]


def _designs_html(paths: list[Path]) -> str:
    parts = ["<p>The built-in example design files the figure sets run (copied into "
             "<code>designs/</code>; magnetics builds its rows of four spheres in code, as in "
             "<code>examples/row4.toml</code>). Quick runs change some options in code: the "
             "analytic local compliance, rigid roots, fewer fields and cycles (see "
             "<code>magflex.figures</code>).</p>"]
    for p in paths:
        parts.append(f'<details><summary><a href="{page.esc(p.parent.name)}/{page.esc(p.name)}">'
                     f"{page.esc(p.name)}</a></summary><pre>{page.esc(p.read_text(encoding='utf-8'))}"
                     "</pre></details>")
    return "\n".join(parts)


def _readme_html(readme, where, heading, note) -> str:
    body = None if readme is None else markdown.section(readme, heading)
    if body is None:
        return f'<p class="missing">README section "{page.esc(heading)}" not found ({page.esc(where)}).</p>'
    return f"<p><em>{page.esc(note)}</em></p>\n" + markdown.to_html(body, heading_offset=1)


def _fem_rows(readme) -> list | None:
    body = None if readme is None else markdown.section(readme, FEM_TABLE_SECTION)
    if body is None:
        return None
    tabs = [t for t in markdown.tables(body) if t and [h.lower() for h in t[0][:4]]
            == ["case", "field", "rod", "3d fem"]]
    return tables.parse_fem_table(tabs[0]) if tabs else None


def _intro(c, modes, ran, where) -> str:
    mode_text = ", ".join(f'{s}: <span class="mode">{page.esc(m or "missing")}</span>'
                          for s, m in modes.items())
    ran_text = ("; run by this report: " + ", ".join(f"{page.esc(s)} ({page.esc(v['mode'])}, "
                                                      f"{v['seconds']:.0f} s)" for s, v in ran.items())
                if ran else "")
    quick = any(m == "quick" for m in modes.values())
    figs = [a for f in c.figures.values() for a in f.values()]
    anims = [a for f in c.animations.values() for a in f.values()]
    counts = (f" Found {sum(a.path is not None for a in figs)} of {len(figs)} figure and data files "
              f"and {sum(a.path is not None for a in anims)} of {len(anims)} animations.")
    return (f"magflex {page.esc(__version__)}, generated {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC "
            f"from the figure runs in <code>{page.esc(c.runs)}</code>. Figure sets: {mode_text}{ran_text}.{counts}"
            + (" <strong>Quick runs are smoke runs (coarse models, fewer fields and cycles), not the "
               "paper's figures</strong>: run <code>magflex figures deformation|robots</code> without "
               "<code>--quick</code> for those." if quick else "")
            + f" README sections from {page.esc(where)}.")


def _validation_html(checks, hrefs, readme, where) -> str:
    """The computed checks, then the README's validation section."""
    return ("<h3>Computed from this report's runs</h3><p>Each number below is read from the "
            "files named in the last column (written by the figure runs) and compared with a "
            "reference the figure code did not compute: the paper's constants and claims, closed "
            "forms, and the 3D FEM column of the README's deformation table.</p>"
            + _checks_html(checks, hrefs)
            + "<h3>The README's validation tables</h3>"
            + _readme_html(readme, where, README_SECTIONS["validation"],
                           "Rendered from README.md: asserted by the test suite or measured by the "
                           "benchmarks, not re-run by this report."))


def build_report(out, runs="out", run: str | None = None) -> dict:
    """Write ``OUT/index.html`` and ``OUT/report.json`` (see the module docstring).

    ``run``: None (only report what is there), ``"quick"`` or ``"full"`` (first run the
    figure sets with missing files or stale ones, in that mode).  Returns the status written
    to ``report.json``: ``complete``, ``missing`` (expected paths), ``stale``, ``current``,
    ``modes``, ``ran``,
    ``index`` (the page's path) and ``checks``.
    """
    if run not in (None, "quick", "full"):
        raise ValueError(f"run must be None, 'quick' or 'full'; got {run!r}")
    runs = Path(runs)
    if runs.exists() and not runs.is_dir():
        raise MagflexInputError(f"Input --runs must be the folder of the figure runs; instead received "
                                f"{str(runs)!r}, which is a file")
    out = outdir(out)
    c = collect(runs)
    ran = {}
    if run is not None and c.sets_to_run():
        outdir(runs)
        for s in c.sets_to_run():
            ran[s] = {"mode": "full" if s == "magnetics" else run,
                      "seconds": run_figure_set(s, runs, quick=run == "quick")}
        c = collect(runs)
    files, designs = outdir(out / "files"), outdir(out / "designs")
    hrefs = copy_artifacts(c, files)
    readme, where = markdown.readme_text()
    if readme is not None:
        atomic_write_text(files / "README.md", readme)
        hrefs["README.md"] = f"{files.name}/README.md"
    checks = (tables.magnetics_checks(c.runs)
              + tables.deformation_checks(c.runs, c.summaries.get("deformation"), _fem_rows(readme))
              + tables.robot_numbers(c.summaries.get("robots")))
    modes = run_modes(c)
    validation = _validation_html(checks, hrefs, readme, where)
    sections = [(s, SET_TITLES[s], _figures_html(c, s, hrefs)) for s in catalogue.SETS]
    sections += [("validation", "Validation", validation),
                 ("convergence", "Convergence of the runs", _convergence_html(c)),
                 ("designs", "Designs used", _designs_html(copy_designs(designs))),
                 ("decisions", "Decisions and deviations from the paper",
                  _readme_html(readme, where, README_SECTIONS["decisions"],
                               "Rendered from README.md (errata of the paper and our reading of it)."))]
    missing = [(a.figure_set, a.describe()) for a in c.missing]
    html_text = page.page("magflex: the paper reproduced", _intro(c, modes, ran, where),
                          page.stale_block(c.stale) + page.missing_block(missing), sections)
    index = atomic_write_text(out / "index.html", html_text)
    status = {"complete": not missing, "missing": [p for _, p in missing], "stale": c.stale,
              "current": not missing and not c.stale, "modes": modes, "ran": ran,
              "index": str(index), "runs": str(c.runs), "checks": [asdict(k) for k in checks]}
    write_json(out / "report.json", status)
    return status
