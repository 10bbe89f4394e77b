"""The command line: a thin layer over the public functions.

Every error the user can cause prints one line on stderr and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from gpnoise.errors import InputError

DESCRIPTION = """Kalman filtering with Gaussian-process measurement noise.

examples:
  gpnoise demo --out gpnoise-demo      the paper's example with every filter, as a report
"""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _demo(args: argparse.Namespace) -> int:
    from gpnoise.experiments import format_table, paper_example

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"--out: cannot create directory {out}: {error.strerror}") from None
    sections = []
    for title, moving in (("Constant scalar (the paper's example)", False), ("Constant-velocity target", True)):
        print(f"gpnoise demo: {title.lower()}, {args.seeds} seeds x {args.steps} steps ...", file=sys.stderr)
        start = time.perf_counter()
        rows = paper_example(seeds=range(args.seeds), num_steps=args.steps, moving=moving)
        table = format_table(rows)
        print(f"\n{title}\n{table}\n")
        sections.append(f"## {title}\n\n{table}\n\n({time.perf_counter() - start:.1f} s)\n")
    report = out / "report.md"
    report.write_text(
        "# gpnoise demo\n\nMatern-3/2 noise (variance 1, lengthscale 5 steps), T = "
        f"{args.steps}, {args.seeds} seeds. NEES is n (1 or 2) for a calibrated filter; 95% coverage "
        "should be 0.95. The white Kalman filter and the paper's filter (as printed, corrected) are "
        "overconfident; the exact filter is calibrated; the AR window approaches it.\n\n" + "\n".join(sections)
    )
    print(f"gpnoise demo: wrote {report}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpnoise", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = commands.add_parser(
        "demo",
        help="run the paper's example with every filter and write a report",
        description="Simulate the paper's example (and a moving target), run every filter, print and "
        "write the comparison tables.\n\nexample:\n  gpnoise demo --out gpnoise-demo --seeds 100",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    demo.add_argument("--out", default="gpnoise-demo", help="output directory (default: gpnoise-demo)")
    demo.add_argument("--seeds", type=_positive_int, default=100, help="simulated runs per scenario (default: 100)")
    demo.add_argument("--steps", type=_positive_int, default=100, help="steps per run (default: 100, as the paper)")
    demo.set_defaults(run=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except InputError as error:
        print(f"gpnoise {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gpnoise: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
