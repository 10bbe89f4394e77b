"""Execute the teaching notebooks and render executed copies to HTML, for reading without Jupyter.

``gpnoise notebooks notebooks/*.ipynb --out html/ [--quick]`` runs each notebook in a fresh
kernel (nbclient), with matplotlib's inline backend so every figure is kept, and writes
``<name>.html`` (nbconvert; figures embedded as data URIs). ``--quick`` sets
``GPNOISE_NOTEBOOK_QUICK=1``, the small settings the documentation build uses. Needs the ``notebooks``
extra (jupyter, nbclient, nbformat, ipykernel).

The rendered pages typeset their equations with MathJax, which the browser loads from the web;
offline, the LaTeX shows as source. Widgets render as their static output.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from gpnoise._io import write_atomically
from gpnoise.errors import InputError

__all__ = ["INLINE_BACKEND", "Rendered", "execute", "render", "to_html", "warnings_in"]

#: What the kernel's environment gets while a notebook runs.
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"


@dataclass(frozen=True)
class Rendered:
    """One executed notebook: its source path, the HTML written, and the executed NotebookNode."""

    source: Path
    html: Path
    notebook: object


def _require_jupyter():
    try:
        import nbclient
        import nbconvert
        import nbformat
    except ImportError as error:
        raise InputError(
            f"notebooks: {error.name} is not installed; install the notebooks extra (pip install 'gpnoise[notebooks]')"
        ) from None
    return nbclient, nbconvert, nbformat


@contextmanager
def _environment(settings: dict[str, str]) -> Iterator[None]:
    """os.environ with ``settings`` (the kernel inherits it), restored afterwards."""
    saved = {name: os.environ.get(name) for name in settings}
    os.environ.update(settings)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _first_line(text: str) -> str:
    """The last non-empty line (a traceback's summary), without terminal colours."""
    lines = [line for line in _ANSI.sub("", str(text)).splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


def execute(path: str | Path, quick: bool = False, timeout: int = 900):
    """Run a notebook top to bottom in a fresh kernel; returns the executed NotebookNode.

    A cell that raises stops the run with an InputError naming the notebook, the cell and the error.
    """
    nbclient, _, nbformat = _require_jupyter()
    path = Path(path)
    try:
        notebook = nbformat.read(path, as_version=4)
    except OSError as error:
        raise InputError(f"cannot read {path}: {error.strerror}") from None
    except Exception as error:  # nbformat's own reader errors: not a notebook
        raise InputError(f"{path} is not a Jupyter notebook ({_first_line(error)})") from None
    settings = {"MPLBACKEND": INLINE_BACKEND}
    if quick:
        settings["GPNOISE_NOTEBOOK_QUICK"] = "1"
    client = nbclient.NotebookClient(
        notebook, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    with _environment(settings):
        try:
            client.execute()
        except nbclient.exceptions.CellExecutionError as error:
            cell = next((k for k, c in enumerate(notebook.cells) if _has_error(c)), "?")
            raise InputError(f"{path.name}, cell {cell}: {_first_line(error)}") from None
    return notebook


def _has_error(cell) -> bool:
    return cell.cell_type == "code" and any(output.output_type == "error" for output in cell.get("outputs", []))


def warnings_in(notebook) -> list[str]:
    """The warning lines an executed notebook printed (its stderr streams and any 'Warning' text)."""
    found = []
    for k, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []) if cell.cell_type == "code" else []:
            text = output.get("text", "") if output.output_type == "stream" else ""
            if (output.get("name") == "stderr" and text.strip()) or "Warning" in text:
                found.append(f"cell {k}: {_first_line(text)}")
    return found


def to_html(notebook) -> str:
    """An executed notebook as one HTML page (figures embedded)."""
    _, nbconvert, _ = _require_jupyter()
    body, _ = nbconvert.HTMLExporter().from_notebook_node(notebook)
    return body


def render(
    paths: Sequence[str | Path],
    out: str | Path,
    quick: bool = False,
    say: Callable[[str], None] = lambda text: None,
) -> list[Rendered]:
    """Execute each notebook and write ``out/<name>.html``; returns what was rendered, in order."""
    if not paths:
        raise InputError("no notebooks given")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"--out: cannot create directory {out}: {error.strerror}") from None
    rendered = []
    for path in map(Path, paths):
        say(f"gpnoise notebooks: running {path.name} ...")
        notebook = execute(path, quick=quick)
        page = to_html(notebook)
        target = out / f"{path.stem}.html"
        write_atomically(target, lambda stream, page=page: stream.write(page), "--out")
        say(f"gpnoise notebooks: wrote {target}")
        rendered.append(Rendered(path, target, notebook))
    return rendered
