"""Command line: ``python -m console [--host H] [--port P] [--line-port Q] [--scenario FILE]``.

Without a subcommand: start the live console on the embedded emulated testbed (REST and
websockets on --port, the JSON-lines socket on --line-port, the browser view), print the
URLs and the operator token, and run until Ctrl-C.

Subcommands:
  run       run a scenario headless on the virtual clock and print a summary
  replay    re-run a recording and check it reproduces bit for bit
  figures   write the PNG figures that reproduce the paper (docs/figures by default)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SCENARIO_HELP = "a scenario shipped with the package (e.g. section5) or a TOML file"


def _figures(args: argparse.Namespace) -> int:
    from console.figures import write_all

    for path in write_all(Path(args.out)):
        print(path)
    return 0


def _serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from console.serve import serve
    from console.settings import ConsoleSettings

    given = {"host": args.host, "port": args.port, "line_port": args.line_port,
             "scenario": args.scenario}  # fmt: skip
    try:
        settings = ConsoleSettings(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as exc:
        err = exc.errors()[0]
        print(f"error: {'.'.join(map(str, err['loc']))}: {err['msg']}", file=sys.stderr)
        return 2
    return serve(settings)


def _run(args: argparse.Namespace) -> int:
    from console.resources import PackageDataError
    from console.runtime.runner import run_scenario
    from console.runtime.scenario import ScenarioError, resolve_scenario

    try:
        path = resolve_scenario(args.scenario)
        text = path.read_text(encoding="utf-8")
        summary = run_scenario(
            text, source=str(path), duration=args.duration, record=args.record, progress=True
        )
    except OSError as exc:
        print(f"error: cannot read scenario {args.scenario}: {exc.strerror}", file=sys.stderr)
        return 2
    except (ScenarioError, PackageDataError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary.text())
    if args.record:
        print(f"recording written to {args.record}")
    if args.plot:
        from console.figures.run_plots import write_run_plots

        for p in write_run_plots(summary, Path(args.plot)):
            print(p)
    return 0


def _replay(args: argparse.Namespace) -> int:
    from console.runtime.runner import replay

    try:
        result = replay(args.recording)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(result.message)
    return 0 if result.identical else 1


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (v > 0 and v < 1e6):
        raise argparse.ArgumentTypeError(f"expected a duration in (0, 1e6) s, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m console",
        description="Hyper-redundant manipulator console, planner and emulated testbed.",
    )
    parser.add_argument("--host", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="HTTP/websocket port (default 8000)")
    parser.add_argument("--line-port", type=int, help="JSON-lines TCP port (default 8001)")
    parser.add_argument("--scenario", help=SCENARIO_HELP)
    parser.set_defaults(func=_serve)
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scenario headless on the virtual clock")
    run.add_argument("scenario", help=SCENARIO_HELP)
    run.add_argument("--duration", type=_positive_float, help="simulated seconds")
    run.add_argument("--record", metavar="FILE", help="write a JSON-lines recording")
    run.add_argument("--plot", metavar="DIR", help="write PNG plots of the run into DIR")
    run.set_defaults(func=_run)
    rep = sub.add_parser("replay", help="re-run a recording and check it is reproduced")
    rep.add_argument("recording", help="a recording written by `run --record`")
    rep.set_defaults(func=_replay)
    fig = sub.add_parser("figures", help="write the figures that reproduce the paper")
    fig.add_argument("--out", default="docs/figures", help="output folder (default docs/figures)")
    fig.set_defaults(func=_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
