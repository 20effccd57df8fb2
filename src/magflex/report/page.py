"""The report's HTML: one self-contained page (inline CSS and script, relative links).

Pure functions from already collected values to strings (:mod:`string.Template` for the
page, :func:`html.escape` for every piece of text and every attribute).  The page's own
script (``MEDIA_CHECK``) waits until every ``<img>`` has loaded or failed and every
``<video>`` has its metadata, failed, or timed out (``VIDEO_TIMEOUT_MS``), records errors
raised on the page (``window.onerror``, ``console.error``, unhandled rejections), and writes
the result as JSON into ``<pre id="media-check">`` (``{"done", "ok", "images", "videos",
"failed", "errors"}``) and a one-line verdict into ``#media-status``; it logs nothing to the
console itself.  ``tests/test_report.py`` reads it back from Chromium.
"""
from __future__ import annotations

import html
from string import Template

VIDEO_TIMEOUT_MS = 8000

CSS = """
body{font:15px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1180px;padding:0 1.2em 3em;color:#222}
h1{margin-top:.6em} h2{border-bottom:2px solid #ccd;padding-bottom:.2em;margin-top:2em}
nav a{margin-right:1em} code{background:#f3f3f6;padding:0 .2em;border-radius:3px}
figure{margin:1.2em 0;padding:.6em;border:1px solid #dde;border-radius:6px;background:#fcfcfe}
figure img,figure video{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{margin-top:.4em;font-size:.92em} .files a{margin-right:.8em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em;width:100%}
th,td{border:1px solid #ccd;padding:.25em .45em;vertical-align:top;text-align:left}
th{background:#eef} .missing{background:#fff1f0;border:1px solid #e99;padding:.6em 1em;border-radius:6px}
.ok{color:#060} .bad{color:#b00} .mode{font-weight:bold} pre{background:#f6f6f9;padding:.6em;overflow:auto}
.anim{display:flex;gap:1em;flex-wrap:wrap;align-items:flex-start} .anim figure{flex:1 1 45%}
#media-status{padding:.3em .6em;border-radius:4px;background:#eee;display:inline-block}
"""

MEDIA_CHECK = Template("""
(function () {
  var errors = [];
  window.addEventListener("error", function (e) {
    if (e.target && e.target !== window) return;   // a failed <img>/<video>: reported below
    errors.push("error: " + e.message);
  }, true);
  window.addEventListener("unhandledrejection", function (e) { errors.push("rejection: " + e.reason); });
  var consoleError = console.error;
  console.error = function () {
    errors.push("console.error: " + Array.prototype.join.call(arguments, " "));
    consoleError.apply(console, arguments);
  };
  function settle(el) {
    return new Promise(function (done) {
      if (el.tagName === "IMG") {
        if (el.complete) return done();
        el.addEventListener("load", done); el.addEventListener("error", done);
        return;
      }
      if (el.readyState >= 1 || el.error) return done();
      var timer = setTimeout(done, $timeout);
      function end() { clearTimeout(timer); done(); }
      el.addEventListener("loadedmetadata", end); el.addEventListener("error", end);
    });
  }
  function state(el) {
    var src = el.getAttribute("src");
    if (el.tagName === "IMG") return {src: src, ok: el.naturalWidth > 0, width: el.naturalWidth};
    return {src: src, ok: el.readyState >= 1 && el.videoWidth > 0, readyState: el.readyState,
            width: el.videoWidth};
  }
  window.addEventListener("load", function () {
    var media = Array.prototype.slice.call(document.querySelectorAll("img, video"));
    Promise.all(media.map(settle)).then(function () {
      var items = media.map(function (el) { return [el.tagName, state(el)]; });
      var images = items.filter(function (x) { return x[0] === "IMG"; }).map(function (x) { return x[1]; });
      var videos = items.filter(function (x) { return x[0] === "VIDEO"; }).map(function (x) { return x[1]; });
      var failed = images.concat(videos).filter(function (s) { return !s.ok; }).map(function (s) { return s.src; });
      var ok = failed.length === 0 && errors.length === 0;
      document.getElementById("media-check").textContent = JSON.stringify(
        {done: true, ok: ok, images: images, videos: videos, failed: failed, errors: errors});
      var badge = document.getElementById("media-status");
      badge.textContent = ok ? "page check: all " + images.length + " images and " + videos.length +
        " videos loaded, no errors" : "page check: " + failed.length + " media failed to load" +
        (failed.length ? " (" + failed.join(", ") + ")" : "") + "; " + errors.length + " errors";
      badge.className = ok ? "ok" : "bad";
    });
  });
})();
""")

PAGE = Template("""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>$title</title>
<style>$css</style>
<script>$script</script>
</head><body>
<h1>$title</h1>
<p>$intro</p>
<p><span id="media-status">page check: running</span></p>
$missing
<nav>$nav</nav>
$sections
<pre id="media-check" hidden>{"done": false}</pre>
</body></html>
""")


def esc(text) -> str:
    """HTML-escape ``text`` (quotes too: safe inside attributes)."""
    return html.escape(str(text), quote=True)


def file_links(links: list[tuple[str, str]]) -> str:
    """``[(label, href)]`` as a row of links; empty labels are skipped."""
    return " ".join(f'<a href="{esc(h)}">{esc(lab)}</a>' for lab, h in links if lab)


def figure(title: str, caption: str, img: str | None, links: list[tuple[str, str]],
           missing_note: str = "") -> str:
    """One figure: the image (or a missing note), its caption and its data files' links."""
    body = (f'<img src="{esc(img)}" alt="{esc(title)}" loading="eager">' if img
            else f'<p class="missing">missing: {esc(missing_note)}</p>')
    return (f"<figure>{body}<figcaption><strong>{esc(title)}</strong>: {esc(caption)}"
            f'<br><span class="files">data: {file_links(links) or "none"}</span></figcaption></figure>')


def animation(title: str, gif: str | None, mp4: str | None, notes: list[str]) -> str:
    """A run's animation: the GIF as an image and the MP4 as a video, side by side."""
    parts = []
    if gif:
        parts.append(f'<figure><img src="{esc(gif)}" alt="{esc(title)} (GIF)"><figcaption>'
                     f'{esc(title)}: GIF (<a href="{esc(gif)}">file</a>)</figcaption></figure>')
    if mp4:
        parts.append(f'<figure><video src="{esc(mp4)}" controls muted loop playsinline '
                     f'preload="auto"></video><figcaption>{esc(title)}: MP4 '
                     f'(<a href="{esc(mp4)}">file</a>)</figcaption></figure>')
    parts += [f'<p class="missing">missing: {esc(n)}</p>' for n in notes]
    return f'<div class="anim">{"".join(parts)}</div>'


def table(header: list[str], rows: list[list[str]]) -> str:
    """A table of already-rendered cells (the caller escapes); header cells are escaped here."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def missing_block(items: list[tuple[str, str]]) -> str:
    """The list of missing artifacts ``[(figure set, expected path)]``; empty when none."""
    if not items:
        return ""
    lis = "".join(f"<li><code>{esc(p)}</code> ({esc(s)})</li>" for s, p in items)
    return (f'<div class="missing" id="missing"><strong>Incomplete report: {len(items)} files are '
            f"missing</strong> (run the figure sets named, or <code>magflex report --quick</code>):"
            f"<ul>{lis}</ul></div>")


def stale_block(stale: dict) -> str:
    """The figure sets written by other code ``{set: reason}``; empty when none."""
    if not stale:
        return ""
    lis = "".join(f"<li>{esc(s)}: {esc(why)}</li>" for s, why in stale.items())
    return (f'<div class="missing" id="stale"><strong>Stale: {len(stale)} figure sets were written by '
            f"other code than this</strong> (their numbers may differ from what this version computes; "
            f"<code>magflex report --quick</code> or <code>--full</code> runs them again):<ul>{lis}</ul></div>")


def section(anchor: str, title: str, body: str) -> str:
    return f'<section id="{esc(anchor)}"><h2>{esc(title)}</h2>\n{body}\n</section>'


def page(title: str, intro_html: str, missing_html: str, sections: list[tuple[str, str, str]]) -> str:
    """The whole page from ``sections`` = ``[(anchor, title, body html)]``."""
    nav = " ".join(f'<a href="#{esc(a)}">{esc(t)}</a>' for a, t, _ in sections)
    return PAGE.substitute(title=esc(title), css=CSS, intro=intro_html, missing=missing_html, nav=nav,
                           sections="\n".join(section(*s) for s in sections),
                           script=MEDIA_CHECK.substitute(timeout=VIDEO_TIMEOUT_MS))
