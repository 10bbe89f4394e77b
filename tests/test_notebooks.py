"""The teaching notebooks: stored without outputs, conclusions in Markdown checked by the cells, exercises with
collapsed solutions and answers, no number typed into the prose; `gpnoise notebooks` runs and renders them."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gpnoise.apps.cli import main

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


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


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_conclusions_are_markdown_each_checked_by_the_cell_before_it(path):
    """A reader without a kernel sees every conclusion (no sentence built in an f-string at run time), and each
    conclusion a cell's results support is asserted there (claim), so the notebook fails when it stops holding."""
    cells = nbformat.read(path, as_version=4).cells
    code = [c.source for c in cells if c.cell_type == "code"]
    assert not any("say(" in source or re.search(r"Markdown\(\s*f[\"']", source) for source in code)
    assert "def claim(holds, conclusion):" in code[0]
    claims = [k for k, c in enumerate(cells) if c.cell_type == "code" and "\nclaim(" in "\n" + c.source]
    assert len(claims) >= 4
    for k in claims:  # the conclusion is stated right after its check (the cell's own output in between)
        after = cells[k + 1]
        assert after.cell_type == "markdown" and len(after.source.split()) >= 15, f"{path.name}, cell {k}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_exercise_answers_are_collapsed_like_their_solutions(path):
    cells = nbformat.read(path, as_version=4).cells
    for k, cell in enumerate(cells):
        if cell.cell_type == "code" and "solution" in cell.metadata.get("tags", []) and "\nclaim(" in cell.source:
            answer = cells[k + 1]
            assert answer.cell_type == "markdown" and answer.source.startswith("*Answer.*")
            assert answer.metadata["jupyter"]["source_hidden"] is True and "answer" in answer.metadata["tags"]


def test_notebook_01_builds_a_filter_by_hand_and_checks_it_against_the_library():
    source = "\n".join(c.source for c in nbformat.read(NOTEBOOKS[0], as_version=4).cells if c.cell_type == "code")
    hand = source[source.index("for k, z in enumerate(run.z[:, 0]):") :]
    assert "K = (P @ H.T)" in hand and 'method="augmented"' in hand and "mean_gap < 1e-10" in hand


def test_r_hat_is_shown_only_for_four_chains():
    for path in NOTEBOOKS:
        for cell in nbformat.read(path, as_version=4).cells:
            if cell.cell_type == "code" and re.search(r"\[[\"']r_hat[\"']\]", cell.source):  # r_hat shown
                assert "4 chains" in cell.source or "{CHAINS} chains" in cell.source, path.name
    setup = nbformat.read(NOTEBOOKS[2], as_version=4).cells[2].source
    assert "CHAINS = 4" in setup


# Executing the notebooks is the documentation build's job (myst-nb, once per CI run, cached): the checks on the
# executed copies (no warnings, figures on the pages, the real data) are in tests/test_docs.py beside that build.


def _tiny_notebook(path: Path, source: str) -> Path:
    from nbformat.v4 import new_code_cell, new_notebook

    notebook = new_notebook(cells=[new_code_cell(source)])
    notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(notebook, path)
    return path


@pytest.mark.slow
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
