"""A self-contained HTML copy of a gpnoise Markdown report: figures embedded, tables as tables.

The demo writes ``report.md`` in a small subset of Markdown (ATX headings, paragraphs,
``![alt](file.png)`` images on their own line, pipe tables with a ``|---|`` rule) and
:func:`markdown_to_html` renders exactly that subset, so the HTML needs no Markdown library,
no network and no files beside it: every PNG is inlined as a ``data:`` URI. Anything else is
kept as an escaped paragraph, never dropped.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Iterator
from pathlib import Path

from gpnoise.errors import InputError

__all__ = ["STYLE", "markdown_to_html"]

_IMAGE = re.compile(r"^!\[(?P<alt>[^\]]*)\]\((?P<src>[^)\s]+)\)$")
_HEADING = re.compile(r"^(?P<hashes>#{1,6})\s+(?P<text>.+)$")
_RULE_CELL = re.compile(r"^:?-{3,}:?$")
_INLINE_CODE = re.compile(r"`([^`]+)`")

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; max-width: 70rem; margin: 2rem auto;
       padding: 0 1rem; line-height: 1.5; color: #1b1b1b; }
h1, h2, h3 { line-height: 1.2; }
img { max-width: 100%; height: auto; display: block; margin: 1rem 0; }
table { border-collapse: collapse; margin: 1rem 0; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.6rem; }
th { background: #f2f2f2; }
td.num, th.num { text-align: right; }
code { background: #f2f2f2; padding: 0 0.2rem; }
"""


def _cells(line: str) -> list[str]:
    """The cells of one pipe-table row, stripped ('| a | b |' -> ['a', 'b'])."""
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _inline(text: str) -> str:
    """Escaped text with `code` spans; nothing else of Markdown's inline syntax is used by the reports."""
    return _INLINE_CODE.sub(lambda match: f"<code>{match.group(1)}</code>", html.escape(text, quote=False))


def _image(alt: str, source: str, base: Path) -> str:
    path = base / source
    if path.suffix.lower() != ".png":
        raise InputError(f"report: image {source!r} is not a PNG; only PNG figures are embedded")
    try:
        payload = base64.b64encode(path.read_bytes()).decode("ascii")
    except OSError as error:
        raise InputError(f"report: cannot read figure {path}: {error.strerror}") from None
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{payload}"></figure>'


def _table(rows: list[str]) -> str:
    header, rule, *body = (_cells(row) for row in rows)
    numeric = [cell.endswith(":") for cell in rule]
    align = [' class="num"' if flag else "" for flag in numeric]
    head = "".join(f"<th{a}>{_inline(cell)}</th>" for a, cell in zip(align, header, strict=False))
    lines = [f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>"]
    for cells in body:
        lines.append(
            "<tr>" + "".join(f"<td{a}>{_inline(c)}</td>" for a, c in zip(align, cells, strict=False)) + "</tr>"
        )
    lines.append("</tbody>\n</table>")
    return "\n".join(lines)


def _is_table_start(lines: list[str], k: int) -> bool:
    if k + 1 >= len(lines) or not lines[k].lstrip().startswith("|"):
        return False
    rule = _cells(lines[k + 1])
    return bool(rule) and all(_RULE_CELL.match(cell) for cell in rule)


def _blocks(text: str, base: Path) -> Iterator[str]:
    lines = text.splitlines()
    paragraph: list[str] = []

    def flush() -> Iterator[str]:
        if paragraph:
            yield "<p>" + _inline(" ".join(paragraph)) + "</p>"
            paragraph.clear()

    k = 0
    while k < len(lines):
        line = lines[k].strip()
        if not line:
            yield from flush()
        elif heading := _HEADING.match(line):
            yield from flush()
            level = len(heading["hashes"])
            yield f"<h{level}>{_inline(heading['text'])}</h{level}>"
        elif image := _IMAGE.match(line):
            yield from flush()
            yield _image(image["alt"], image["src"], base)
        elif _is_table_start(lines, k):
            yield from flush()
            end = k
            while end < len(lines) and lines[end].lstrip().startswith("|"):
                end += 1
            yield _table(lines[k:end])
            k = end
            continue
        else:
            paragraph.append(line)
        k += 1
    yield from flush()


def markdown_to_html(text: str, base: str | Path, title: str = "gpnoise report") -> str:
    """The report ``text`` (Markdown, the subset above) as one HTML page; images are read from ``base``."""
    body = "\n".join(_blocks(text, Path(base)))
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )
