"""The ``stlqp`` command line (DESIGN.md, "Command line (contract)").

Problem solved
--------------
Let a user reproduce the paper, check a spec and run it without writing
Python. Bad input never produces a traceback: it is reported on one line of
stderr and the exit code is 2. Exit 0 means every run satisfied its formula,
1 that one did not.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_UNSATISFIED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with the project's exit code 2 and a one-line message."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"stlqp: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of all subcommands."""
    parser = _Parser(prog="stlqp", description="Controllers from spatio-temporal specifications (CLF-CBF QPs).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    paper = sub.add_parser("paper", help="reproduce the paper's scenarios and print the table of its claims")
    paper.add_argument("which", nargs="?", default="all", choices=["1", "2", "3", "all"])
    paper.add_argument("--out", default="out", help="output folder (default: out)")
    return parser


def _cmd_paper(args: argparse.Namespace) -> int:
    from .paper import format_claims, run_scenarios

    results = run_scenarios(args.which, args.out)
    print(format_claims(results))
    for res in results:
        for path in res.files:
            print(f"wrote {path}")
    return EXIT_OK if all(c.verified for r in results for c in r.claims if c.formulation == "sound") else EXIT_UNSATISFIED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "paper":
            return _cmd_paper(args)
    except (ValueError, OSError) as exc:
        print(f"stlqp: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
