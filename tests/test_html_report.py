"""The demo's HTML report: it parses, every figure is embedded and decodes, every table of report.md is in it."""

from __future__ import annotations

import base64
import io
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from gpnoise.apps.cli import main
from gpnoise.apps.report import markdown_to_html
from gpnoise.errors import InputError


class _Page(HTMLParser):
    """Collects images, table rows (as lists of cell texts) and checks that tags nest."""

    VOID = frozenset({"meta", "img", "br", "hr", "link"})

    def __init__(self):
        super().__init__()
        self.open: list[str] = []
        self.images: list[str] = []
        self.rows: list[list[str]] = []
        self.cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        elif tag not in self.VOID:
            self.open.append(tag)
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self.cell = []

    def handle_endtag(self, tag):
        assert self.open and self.open[-1] == tag, f"</{tag}> closes <{self.open[-1] if self.open else None}>"
        self.open.pop()
        if tag in ("td", "th"):
            self.rows[-1].append("".join(self.cell))
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def _parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    parser.close()
    assert parser.open == [], f"unclosed tags {parser.open}"
    return parser


def _markdown_tables(text: str) -> list[list[str]]:
    """Every row of every pipe table in a Markdown text (the rule rows left out), as cell lists."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not set(line) <= set("|-: "):
            rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def _check_report(out: Path) -> _Page:
    markdown = (out / "report.md").read_text()
    page = _parse((out / "report.html").read_text())
    figures = [line[line.index("](") + 2 : -1] for line in markdown.splitlines() if line.startswith("![")]
    assert len(page.images) == len(figures) >= 3
    for source, name in zip(page.images, figures, strict=True):
        assert source.startswith("data:image/png;base64,"), "a figure links to a file instead of being embedded"
        payload = base64.b64decode(source.split(",", 1)[1], validate=True)
        assert payload == (out / name).read_bytes()
        pixels = matplotlib.image.imread(io.BytesIO(payload), format="png")
        assert pixels.ndim == 3 and min(pixels.shape[:2]) > 100 and np.ptp(pixels) > 0
    tables = _markdown_tables(markdown)
    assert tables, "the report has tables"
    assert page.rows == tables
    return page


def test_demo_html_report_embeds_every_figure_and_table(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "3", "--no-real"]) == 0
    page = _check_report(tmp_path / "out")
    assert ["stage", "wall time (s)"] in page.rows
    assert "http" not in (tmp_path / "out" / "report.html").read_text().replace("http-equiv", "")  # offline
    progress = capsys.readouterr().err.splitlines()
    started = [line for line in progress if line.endswith(" ...")]
    finished = [line for line in progress if ": done in " in line]
    assert len(started) == len(finished) >= 4  # every stage says when it starts and how long it took
    for line in finished:
        assert line.startswith("gpnoise demo: ") and float(line.rsplit(" ", 2)[1]) >= 0


def test_markdown_subset_renders_escaped_and_keeps_unknown_lines(tmp_path):
    text = "# Title\n\nA <b> & `code` line\nwrapped.\n\n| a | b |\n|---|---:|\n| x<y | 1.5 |\n\n- a list item\n"
    page = markdown_to_html(text, tmp_path)
    assert "<h1>Title</h1>" in page
    assert "<p>A &lt;b&gt; &amp; <code>code</code> line wrapped.</p>" in page
    assert '<td class="num">1.5</td>' in page and "<td>x&lt;y</td>" in page
    assert "- a list item" in page  # not part of the subset: kept as text, never dropped
    assert _parse(page).rows == [["a", "b"], ["x<y", "1.5"]]


def test_a_missing_figure_is_a_one_line_error(tmp_path):
    with pytest.raises(InputError, match=r"cannot read figure .*missing\.png"):
        markdown_to_html("![a figure](missing.png)\n", tmp_path)
