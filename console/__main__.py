"""Command line: ``python -m console [figures]``.

Subcommands:
  figures   write the PNG figures that reproduce the paper (docs/figures by default)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _figures(args: argparse.Namespace) -> int:
    from console.figures import write_all

    for path in write_all(Path(args.out)):
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m console",
        description="Hyper-redundant manipulator console, planner and emulated testbed.",
    )
    sub = parser.add_subparsers(dest="command")
    fig = sub.add_parser("figures", help="write the figures that reproduce the paper")
    fig.add_argument("--out", default="docs/figures", help="output folder (default docs/figures)")
    fig.set_defaults(func=_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
