"""`magflex report`: the page opened in headless Chromium (every image and video loads, no
errors, a screenshot), missing files detected, the computed checks, bad output folders.

The fixture's run folder holds a real `figures magnetics` run (3 points per curve) and a
robots summary whose two runs in time have real GIF/MP4 animations written by magflex's
own writer (:func:`magflex.io.animation.write_animation`); the deformation set and the
robots' static figures are absent, so the report is incomplete (exit 4) and says so.

Chromium (Debian package ``chromium``) is required: without it the browser tests fail with
a message (``.ci/run`` installs it); they are never skipped.
"""
import html
import json
import re
import shutil
import subprocess

import pytest

from magflex.cli import main
from magflex.report import build_report, catalogue, markdown, tables
from magflex.report.collect import collect

BROWSER_TIMEOUT_S = 60


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("headless Chromium is needed for the report's page tests and is not installed: "
                    "apt-get install -y chromium (.ci/run installs it when missing)")
    return exe


def _browser(args, profile):
    """Run headless Chromium with ``args``; returns (stdout, stderr).  The virtual-time
    budget lets the page's script finish (media settle, the status written) before the
    DOM is dumped or the screenshot taken; its own profile folder keeps parallel runs apart."""
    cmd = [chromium(), "--headless=new", "--disable-gpu", "--no-sandbox", "--hide-scrollbars",
           "--enable-logging=stderr", "--v=0", "--virtual-time-budget=20000",
           f"--user-data-dir={profile}", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=BROWSER_TIMEOUT_S)
    assert p.returncode == 0, f"chromium exited {p.returncode}: {p.stderr[-2000:]}"
    return p.stdout, p.stderr


def page_check(index, tmp_path):
    """The page's own media check (JSON written into #media-check) and the console messages
    Chromium logged (the page logs none when everything loads)."""
    dom, err = _browser(["--dump-dom", index.as_uri()], tmp_path / "profile-dom")
    m = re.search(r'<pre id="media-check"[^>]*>(.*?)</pre>', dom, re.S)
    assert m, "the dumped page has no #media-check element"
    status = json.loads(html.unescape(m.group(1)))
    assert status["done"], "the page's media check did not finish within the virtual-time budget"
    console = [line for line in err.splitlines() if ":CONSOLE" in line]
    return status, console


def _animation(path_gif, path_mp4):
    from magflex.io.animation import write_animation

    def draw(ax, k):
        ax.plot([0, 1], [0, k / 4])
        ax.set_title(f"frame {k}")
    write_animation(draw, 5, [path_gif, path_mp4], fps=5, figsize=(3, 2), dpi=60)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A run folder: `figures magnetics` (3 points) and two robots' runs in time (animations)."""
    folder = tmp_path_factory.mktemp("runs")
    assert main(["figures", "magnetics", "--out", str(folder), "--points", "3"]) == 0
    summary = {}
    for key, _ in catalogue.ANIMATIONS:
        run = folder / f"{key}-run"
        run.mkdir()
        _animation(run / "robot.gif", run / "robot.mp4")
        summary[key] = {"design": key, "converged": True, "message": "fixture", "run_folder": str(run),
                        "net_displacement_m": [1e-6, 0.0], "reynolds": 10.0}
    (folder / "robots_summary.json").write_text(json.dumps(summary))
    return folder


@pytest.fixture(scope="module")
def report(runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, build_report(out, runs=runs)


def test_page_loads_every_image_and_video_without_errors(report, tmp_path):
    out, status = report
    index = out / "index.html"
    check, console = page_check(index, tmp_path)
    assert check["ok"], f"media failed: {check['failed']}; errors: {check['errors']}"
    assert not console, f"the page logged to the console: {console}"
    # 4 magnetics figures + 2 GIFs as images, 2 MP4s as videos; all of them loaded
    assert len(check["images"]) == 6 and all(i["width"] > 0 for i in check["images"])
    assert len(check["videos"]) == 2 and all(v["readyState"] >= 1 for v in check["videos"])
    shot = tmp_path / "report.png"
    _browser([f"--screenshot={shot}", "--window-size=1280,2400", index.as_uri()], tmp_path / "profile-shot")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
    print(f"screenshot: {shot}")


def test_a_missing_image_and_a_broken_video_are_detected(report, tmp_path):
    out, _ = report
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    (broken / "files" / "fig10_force_vs_field.png").unlink()
    (broken / "files" / "fig13c_swimming.mp4").write_bytes(b"not a video")
    index = broken / "index.html"
    index.write_text(index.read_text().replace("</body>", "<script>notDefined();</script></body>"))
    check, console = page_check(index, tmp_path)
    assert not check["ok"]
    assert sorted(check["failed"]) == ["files/fig10_force_vs_field.png", "files/fig13c_swimming.mp4"]
    # an error raised on the page reaches both the page's check and Chromium's console log
    assert any("notDefined" in e for e in check["errors"])
    assert any("notDefined" in line for line in console)


def test_missing_figures_are_listed_in_the_page_and_in_the_status(report, runs):
    out, status = report
    assert not status["complete"]
    expected = {str(runs / f"{f.stem}.{ext}") for f in catalogue.figures_of("deformation")
                for ext in ("png", *f.data)}
    assert expected <= set(status["missing"])
    assert not any("fig09" in p or "robot.gif" in p for p in status["missing"])
    page = (out / "index.html").read_text()
    assert "Incomplete report" in page and html.escape(str(runs / "fig06_compression.png")) in page
    # every magnetics figure the run wrote is one the catalogue expects, and vice versa
    found = {p.name for p in runs.glob("fig*.png")}
    assert found == {f"{f.stem}.png" for f in catalogue.figures_of("magnetics")}


def test_links_are_relative_and_inside_the_report(report):
    out, _ = report
    page = (out / "index.html").read_text()
    refs = [r for r in re.findall(r'(?:src|href)="([^"#]+)"', page) if not r.startswith(("http:", "https:"))]
    assert refs and not [r for r in refs if r.startswith(("/", "file:"))]
    missing = [r for r in refs if not (out / html.unescape(r)).is_file()]
    assert not missing, missing


def test_checks_are_computed_from_the_run_files(report):
    _, status = report
    by = {c["check"]: c for c in status["checks"]}
    # F proportional to B^2 for linear iron: the closed form, two-sided
    f10 = by["F4(200 mT) / F4(100 mT) (iron-linear)"]
    assert abs(float(f10["ours"]) - 4.0) < 1e-4
    t11 = by["torque against angle, D = 1R (iron-linear): peak angle; largest departure from A sin 2theta"]
    assert t11["ours"].startswith("45 deg") and float(t11["difference"].split()[0]) < 1e-8
    # checks of absent files say so instead of vanishing
    assert any(c["ours"].startswith("not computed: fig03b_mooney_rivlin.csv") for c in status["checks"])


def test_mooney_rivlin_reference_closed_forms():
    ref = tables.mooney_rivlin_reference()
    # the guide's numbers: P = 0 again at 0.653, tangent zero at 0.787, G = 21.4 kPa
    assert abs(ref["zero_stress"] - 0.6526) < 1e-4
    assert abs(ref["tangent_zero"] - 0.787) < 1e-3
    assert abs(ref["G"] - 21.4e3) < 1.0


def test_readme_sections_and_the_fem_table_parse():
    text, _ = markdown.readme_text()
    assert text is not None
    assert markdown.section(text, "Decisions and known deviations")
    body = markdown.section(text, "Validation of the deformation models")
    rows = tables.parse_fem_table([t for t in markdown.tables(body) if t[0][:2] == ["case", "field"]][0])
    assert {r["case"] for r in rows} == {"compression", "bending", "compressive bending"}
    assert all(r["fem"] for r in rows)


def test_markdown_escapes_text():
    out = markdown.to_html("a <b> & `x<y>` **bold** | not a table\n\n* item <i>\n  more")
    assert "<b>" not in out and "&lt;b&gt;" in out and "<code>x&lt;y&gt;</code>" in out
    assert "<strong>bold</strong>" in out and "<li>item &lt;i&gt; more</li>" in out


def test_report_cli_out_is_a_file_exit_2(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["report", "--out", str(f), "--runs", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "magflex: error:" in err and "afile" in err and "folder" in err
    assert main(["report", "--out", str(tmp_path / "rep"), "--runs", str(f)]) == 2
    assert "--runs must be the folder" in capsys.readouterr().err


def test_report_cli_empty_runs_exits_4_and_names_the_missing(tmp_path, capsys):
    assert main(["report", "--out", str(tmp_path / "rep"), "--runs", str(tmp_path / "none")]) == 4
    err = capsys.readouterr().err
    assert "incomplete" in err and "magnetics_summary.json" in err
    assert (tmp_path / "rep" / "index.html").is_file()
    assert len(collect(tmp_path / "none").missing_sets()) == 3


def test_quick_runs_only_the_sets_with_missing_files(runs, tmp_path, monkeypatch):
    import magflex.report.build as build

    calls = []
    monkeypatch.setattr(build, "run_figure_set", lambda s, folder, quick: calls.append((s, quick)) or 0.0)
    status = build_report(tmp_path / "rep", runs=runs, run="quick")
    # magnetics and the robots' animations are there; deformation and the robots' figures are not
    assert calls == [("deformation", True), ("robots", True)]
    assert status["ran"] == {"deformation": {"mode": "quick", "seconds": 0.0},
                             "robots": {"mode": "quick", "seconds": 0.0}}
    assert not status["complete"]   # the fake runs wrote nothing: still listed as missing


def test_sets_written_by_other_code_are_stale_and_run_again(runs, tmp_path, monkeypatch):
    import magflex.report.build as build
    from magflex.io.runstore import provenance

    c = collect(runs)
    # the real magnetics run is this code's; the fixture's hand-written robots summary has
    # no provenance
    assert "magnetics" not in c.stale and "unknown version" in c.stale["robots"]
    other = tmp_path / "other"
    shutil.copytree(runs, other)
    summary = json.loads((other / "magnetics_summary.json").read_text())
    assert summary["provenance"] == provenance()
    summary["provenance"]["source"] = "0123456789abcdef"
    (other / "magnetics_summary.json").write_text(json.dumps(summary))
    calls = []
    monkeypatch.setattr(build, "run_figure_set", lambda s, folder, quick: calls.append(s) or 0.0)
    status = build_report(tmp_path / "rep", runs=other)
    assert calls == [] and not status["current"]
    assert "0123456789abcdef" in status["stale"]["magnetics"] and provenance()["source"] in status["stale"]["magnetics"]
    page = (tmp_path / "rep" / "index.html").read_text()
    assert 'id="stale"' in page and "0123456789abcdef" in page
    build_report(tmp_path / "rep", runs=other, run="quick")
    assert calls == ["magnetics", "deformation", "robots"]      # stale ones run again, like missing ones


def test_fem_table_parsing_and_the_difference_convention():
    table = [["case", "field", "rod", "3D FEM", "difference"],
             ["compression (free ends)", "150 mT", "−62.88", "−64.32", "−2.2%"],
             ["", "160 mT", "−75.46", "−77.96", "−3.2%"],
             ["bending (cantilever, field at 45°)", "20 mT", "−0.81 / 1.345°", "−0.81 / 1.320°", ""]]
    rows = tables.parse_fem_table(table)
    assert [(r["case"], round(r["B_T"] * 1e3), r["fem"]) for r in rows] == [
        ("compression", 150, [-64.32]), ("compression", 160, [-77.96]), ("bending", 20, [-0.81, 1.32])]
    # as the README's tables: smaller in magnitude is negative
    assert tables._rel(-62.88, -64.32) == "-2.24%"
