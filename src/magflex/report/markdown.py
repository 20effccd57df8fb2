"""The README's sections as HTML: a small Markdown subset, enough for magflex's README.

* :func:`readme_text` finds the README: the source checkout's ``README.md`` beside ``src/``,
  else the installed package's long description (pyproject's ``readme``).
* :func:`section` cuts one ``##`` section (with its subsections) out of it by its heading.
* :func:`tables` returns the pipe tables of a Markdown text as lists of cell strings.
* :func:`to_html` renders headings, paragraphs, bullet lists (with indented continuation
  lines), pipe tables, fenced code, inline code, bold, italics and links.  Every piece of
  text is escaped with :func:`html.escape` before any markup is added.
"""
from __future__ import annotations

import html
import re
from importlib import metadata
from pathlib import Path

_CHECKOUT_README = Path(__file__).resolve().parents[3] / "README.md"


def readme_text() -> tuple[str | None, str]:
    """``(text, where)``: the README and where it came from; text None when not found."""
    if _CHECKOUT_README.is_file():
        return _CHECKOUT_README.read_text(encoding="utf-8"), str(_CHECKOUT_README)
    try:
        desc = metadata.metadata("magflex").get_payload()
    except metadata.PackageNotFoundError:
        return None, "not found (no source checkout, magflex not installed)"
    return (desc or None), "the installed package's description"


def section(text: str, heading: str) -> str | None:
    """The ``##`` (or deeper) section titled ``heading`` up to the next heading of the same or
    a higher level, heading line excluded; None when absent.  Fenced code is skipped when
    looking for headings (a ``# comment`` inside a fence is not one)."""
    lines, out, level, fence = text.splitlines(), None, 0, False
    for line in lines:
        if line.startswith("```"):
            fence = not fence
        m = None if fence else re.match(r"^(#{1,6})\s+(.*?)\s*$", line)
        if out is not None:
            if m and len(m.group(1)) <= level:
                break
            out.append(line)
        elif m and m.group(2) == heading:
            out, level = [], len(m.group(1))
    return None if out is None else "\n".join(out).strip("\n")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _is_rule(line: str) -> bool:
    return bool(re.match(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$", line.strip()))


def tables(text: str) -> list[list[list[str]]]:
    """The pipe tables of ``text``: each a list of rows (header first, the rule dropped).
    A ``\\|`` inside a cell is kept as ``|``."""
    found, cur = [], []
    for line in text.splitlines() + [""]:
        if line.lstrip().startswith("|"):
            if not _is_rule(line):
                cur.append(_cells(line.replace("\\|", "\x00")))
        elif cur:
            found.append([[c.replace("\x00", "|") for c in row] for row in cur])
            cur = []
    return found


_INLINE = [
    (re.compile(r"\*\*(.+?)\*\*"), r"<strong>\1</strong>"),
    (re.compile(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])"), r"<em>\1</em>"),
    (re.compile(r"\[([^\]]+)\]\((https?://[^)\s]+)\)"), r'<a href="\2">\1</a>'),
]


def inline(text: str) -> str:
    """Escape ``text`` and render inline code, bold, italics and http(s) links.  Code spans
    are set aside first (placeholders), so bold or italic text may contain them."""
    codes = []

    def keep(m):
        codes.append(f"<code>{html.escape(m.group(1))}</code>")
        return f"\x00{len(codes) - 1}\x00"
    s = html.escape(re.sub(r"`([^`]*)`", keep, text.replace("\x00", "")), quote=False)
    for pat, rep in _INLINE:
        s = pat.sub(rep, s)
    return re.sub("\x00(\\d+)\x00", lambda m: codes[int(m.group(1))], s)


def _table_html(rows: list[list[str]]) -> str:
    head = "".join(f"<th>{inline(c)}</th>" for c in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in rows[1:])
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def to_html(text: str, heading_offset: int = 1) -> str:
    """Render the Markdown subset of the module docstring; headings move down by
    ``heading_offset`` levels (a README ``###`` inside a page section becomes ``h4``)."""
    blocks, para, items, lines = [], [], [], text.splitlines()
    fence = None

    def flush():
        if para:
            blocks.append(f"<p>{inline(' '.join(para))}</p>")
            para.clear()
        if items:
            blocks.append("<ul>" + "".join(f"<li>{inline(' '.join(i))}</li>" for i in items) + "</ul>")
            items.clear()

    i = 0
    while i < len(lines):
        line = lines[i]
        if fence is not None:
            if line.startswith("```"):
                blocks.append(f"<pre><code>{html.escape(chr(10).join(fence))}</code></pre>")
                fence = None
            else:
                fence.append(line)
            i += 1
            continue
        if line.startswith("```"):
            flush()
            fence = []
        elif m := re.match(r"^(#{1,6})\s+(.*)$", line):
            flush()
            lvl = min(6, len(m.group(1)) + heading_offset)
            blocks.append(f"<h{lvl}>{inline(m.group(2))}</h{lvl}>")
        elif line.lstrip().startswith("|"):
            flush()
            j = i
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            blocks.append(_table_html(tables("\n".join(lines[i:j]))[0]))
            i = j
            continue
        elif m := re.match(r"^\s*[*-]\s+(.*)$", line):
            if para:
                flush()
            items.append([m.group(1)])
        elif not line.strip():
            flush()
        elif items and line.startswith(" "):
            items[-1].append(line.strip())
        else:
            if items:
                flush()
            para.append(line.strip())
        i += 1
    if fence is not None:
        blocks.append(f"<pre><code>{html.escape(chr(10).join(fence))}</code></pre>")
    flush()
    return "\n".join(blocks)
