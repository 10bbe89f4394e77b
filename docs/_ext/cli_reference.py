"""A Sphinx directive that writes the command line's reference from its parser, so the page cannot drift:
``gpnoise --help`` and each command's ``--help``, one section per command."""

from __future__ import annotations

import argparse
import os

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


def _help(parser: argparse.ArgumentParser) -> str:
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps at the terminal's width: a fixed one for the page
    try:
        return parser.format_help()
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved


class CommandLineReference(SphinxDirective):
    """``{gpnoise-cli}``: a section per command with its help text as a literal block."""

    def run(self) -> list[nodes.Node]:
        from gpnoise.apps.cli.parser import build_parser

        parser = build_parser()
        (commands,) = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
        sections = []
        for name, sub in [("gpnoise", parser), *((f"gpnoise {n}", p) for n, p in commands.choices.items())]:
            section = nodes.section(ids=[nodes.make_id(name)], names=[nodes.fully_normalize_name(name)])
            section += nodes.title(text=name)
            section += nodes.literal_block(text=_help(sub), language="text")
            self.state.document.note_implicit_target(section)
            sections.append(section)
        return sections


def setup(app):
    app.add_directive("gpnoise-cli", CommandLineReference)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
