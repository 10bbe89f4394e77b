"""The command line: ``gpnoise COMMAND``, a thin layer over the public functions.

Every error the user can cause prints one line on stderr and exits with code 2. The parser is in
:mod:`gpnoise.apps.cli.parser`, the handlers in :mod:`gpnoise.apps.cli.commands`, the ``filter`` command's
configuration in :mod:`gpnoise.apps.cli.config`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from gpnoise.apps.cli.parser import build_parser
from gpnoise.errors import InputError

__all__ = ["build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    parser = build_parser()
    args = parser.parse_args(argv)

    def one_line(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"gpnoise {args.command}: warning: {str(message).splitlines()[0]}", file=sys.stderr)

    saved = warnings.showwarning
    warnings.showwarning = one_line  # the package's warnings, as one line each
    try:
        return args.run(args)
    except InputError as error:
        print(f"gpnoise {args.command}: error: {error}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"gpnoise {args.command}: error: out of memory (the input is too large here)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gpnoise: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = saved
