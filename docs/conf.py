"""Sphinx configuration: the guide's Markdown pages (MyST), built offline with warnings as errors."""

project = "gpnoise"
author = "the gpnoise developers"
copyright = "2026, the gpnoise developers"  # noqa: A001 (the name Sphinx reads)
extensions = ["myst_parser"]
myst_heading_anchors = 3  # "page.md#a-heading" links resolve to the heading's anchor
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []
html_theme_options = {"show_powered_by": False}
html_show_sphinx = False
