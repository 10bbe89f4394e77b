"""The teaching notebooks: stored without outputs, they execute (small settings) without errors or
warnings, render to HTML, carry exercises with collapsed solutions, and state no number in prose."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from gpnoise.apps.cli import main
from gpnoise.apps.notebooks import render, warnings_in

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


def test_there_are_four_notebooks():
    assert [p.name[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stored_without_outputs(path):
    notebook = nbformat.read(path, as_version=4)
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name} has stored outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_has_exercises_with_collapsed_solutions(path):
    cells = nbformat.read(path, as_version=4).cells
    exercises = [k for k, c in enumerate(cells) if c.cell_type == "markdown" and c.source.startswith("**Exercise")]
    assert len(exercises) >= 3
    for k in exercises:
        solution = cells[k + 1]
        assert solution.cell_type == "code" and solution.metadata["jupyter"]["source_hidden"] is True
        assert "solution" in solution.metadata["tags"]


def _prose(cell_source: str) -> str:
    """Markdown without its LaTeX ($...$, $$...$$), code spans and licence names (CC BY 4.0)."""
    cell_source = cell_source.replace("CC BY 4.0", "CC BY")
    text = re.sub(r"\$\$.*?\$\$", " ", cell_source, flags=re.S)
    text = re.sub(r"\$[^$]*\$", " ", text)
    return re.sub(r"`[^`]*`", " ", text)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_prose_states_no_measured_number(path):
    # Results are printed by the cells; a decimal number typed into the prose would be a fixed claim.
    for cell in nbformat.read(path, as_version=4).cells:
        if cell.cell_type == "markdown":
            assert not re.search(r"\d\.\d", _prose(cell.source)), f"{path.name}: {cell.source[:80]!r}"


def test_nothing_cites_a_file_outside_the_repository():
    texts = [p.read_text() for p in NOTEBOOKS] + [(ROOT / "README.md").read_text()]
    texts += [p.read_text() for p in (ROOT / "docs").rglob("*.md")]
    texts += [p.read_text() for p in (ROOT / "gpnoise").rglob("*.py")]
    for text in texts:
        assert "MATH.md" not in text and "../shared" not in text and "ENGINE.md" not in text


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images = 0

    def handle_starttag(self, tag, attrs):
        source = dict(attrs).get("src") or ""
        self.images += tag == "img" and source.startswith("data:image/png;base64,")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_without_warnings_and_renders_to_html(path, tmp_path, monkeypatch):
    monkeypatch.delenv("GPNOISE_DATA", raising=False)  # notebook 04 on the embedded copy, as on a fresh install
    (done,) = render([path], tmp_path, quick=True)
    assert warnings_in(done.notebook) == []
    page = _Page()
    page.feed(done.html.read_text())
    figures = sum("image/png" in o.get("data", {}) for c in done.notebook.cells for o in c.get("outputs", []))
    assert figures >= 2 and page.images == figures  # every figure is in the HTML, embedded
    outputs = [o for c in done.notebook.cells if c.cell_type == "code" for o in c.outputs]
    if path.stem.startswith("01"):  # the widget cell ran headless, and explore() drew without a browser
        assert any(WIDGET_VIEW in o.get("data", {}) for o in outputs)
    if path.stem.startswith("04"):  # the real-data notebook ran on the embedded data
        assert any("associated poses" in o.get("text", "") for o in outputs)


def _tiny_notebook(path: Path, source: str) -> Path:
    from nbformat.v4 import new_code_cell, new_notebook

    notebook = new_notebook(cells=[new_code_cell(source)])
    notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(notebook, path)
    return path


def test_the_notebooks_command_writes_html_and_fails_in_one_line(tmp_path, capsys):
    source = "import os\nprint('quick', os.environ.get('GPNOISE_NOTEBOOK_QUICK'))"
    good = _tiny_notebook(tmp_path / "good.ipynb", source)
    assert main(["notebooks", str(good), "--out", str(tmp_path / "html"), "--quick"]) == 0
    assert "quick 1" in (tmp_path / "html" / "good.html").read_text()
    bad = _tiny_notebook(tmp_path / "bad.ipynb", "1 / 0")
    assert main(["notebooks", str(bad), "--out", str(tmp_path / "html")]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("gpnoise notebooks: error: bad.ipynb, cell 0:") and "ZeroDivisionError" in error
    assert not (tmp_path / "html" / "bad.html").exists()
    assert main(["notebooks", str(tmp_path / "none.ipynb"), "--out", str(tmp_path / "html")]) == 2
    assert "no such notebook" in capsys.readouterr().err
