"""Sphinx configuration: the guide's Markdown pages (MyST), built offline with warnings as errors."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))  # the site's own extensions

project = "gpnoise"
author = "the gpnoise developers"
copyright = "2026, the gpnoise developers"  # noqa: A001 (the name Sphinx reads)
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.napoleon",
              "sphinx.ext.mathjax", "sphinx-mathjax-offline", "cli_reference"]  # fmt: skip
autosummary_generate = True  # a page per public name, from reference/api.md's lists, into reference/generated/
autodoc_default_options = {"members": False}
autodoc_typehints = "none"  # the numpydoc Parameters sections give types with shapes and units
napoleon_google_docstring = False  # numpydoc sections, rendered by Sphinx's own Napoleon (no extra dependency)
napoleon_use_rtype = False
myst_enable_extensions = ["dollarmath", "amsmath"]  # $...$ and $$...$$, typeset by a local MathJax
myst_heading_anchors = 3  # "page.md#a-heading" links resolve to the heading's anchor
exclude_patterns = ["_build", "_ext"]
html_theme = "alabaster"
html_static_path: list[str] = []
html_theme_options = {"show_powered_by": False}
html_show_sphinx = False


def _constant_doc(app, what, name, obj, options, lines) -> None:
    """A constant re-exported by a package (gpnoise.METHODS, gpnoise.families.BASES) has its ``#:`` comment in
    the module that defines it, which autodoc does not search: find it there, instead of the docstring of
    ``tuple`` or ``dict``."""
    import importlib
    import pkgutil

    from sphinx.pycode import ModuleAnalyzer

    if what != "data" or not isinstance(obj, (tuple, dict)) or lines != (type(obj).__doc__ or "").splitlines():
        return
    import gpnoise

    attr = name.rsplit(".", 1)[1]
    for info in pkgutil.walk_packages(gpnoise.__path__, "gpnoise."):
        if ".apps" in info.name:
            continue
        module = importlib.import_module(info.name)
        if getattr(module, attr, None) is obj and vars(module).get(attr) is obj:
            found = ModuleAnalyzer.for_module(info.name).find_attr_docs().get(("", attr))
            if found:
                lines[:] = list(found)
                return


def setup(app):
    app.connect("autodoc-process-docstring", _constant_doc)
