"""Command line: ``snakebed [SETTINGS]`` or ``python -m console [SETTINGS]`` (the same).

Without a subcommand: start the live console on the embedded emulated testbed (REST and
websockets on --port, the JSON-lines socket on --line-port, the browser view), print the
URLs and the operator token, and run until Ctrl-C. Every server setting is a flag and a
``CONSOLE_*`` environment variable (``--help``; docs/SETTINGS.md).

Subcommands:
  run       run a scenario headless on the virtual clock and print a summary
  replay    re-run a recording and check it reproduces bit for bit
  convert   write a JSON-lines recording as MCAP (the recording extra)
  sweep     run many scenarios (a grid or random draws) on a process pool or Ray
  figures   write the PNG figures that reproduce the paper (docs/figures by default)

Every refusal (a wrong flag, a bad scenario, a missing extra or package file) is an
``error: ...`` on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import NoReturn

SCENARIO_HELP = "a scenario shipped with the package (e.g. section5) or a TOML file"


def version() -> str:
    """The installed distribution's version (the source tree's when not installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("snakebed")
    except PackageNotFoundError:
        from console import __version__

        return __version__


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _figures(args: argparse.Namespace) -> int:
    from console.resources import MissingExtraError

    try:
        from console.figures import write_all
    except MissingExtraError as exc:
        return _fail(str(exc))
    for path in write_all(Path(args.out)):
        print(path, flush=True)
    return 0


def _serve(args: argparse.Namespace) -> int:
    from console.serve import serve
    from console.settings import SettingsError, settings_from_args

    try:
        settings = settings_from_args(args)
    except SettingsError as exc:
        return _fail(str(exc).replace("\n", "\nerror: "))
    return serve(settings)


def _progress(label: str):
    """A progress callback for :func:`console.headless.runner.run_scenario`: a rich bar
    (simulated time, rate, time left) on a terminal, a plain line every 2 s otherwise."""
    from console.headless.runner import text_progress

    if not sys.stderr.isatty() or os.environ.get("TERM") == "dumb":
        return text_progress(sys.stderr), None
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn(f"{label} [progress.description]{{task.description}}"),
        BarColumn(),
        TextColumn("{task.completed:.1f} / {task.total:g} s"),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
        console=Console(file=sys.stderr),
        transient=True,
    )
    task = bar.add_task("", total=1.0, rate="")

    def report(t: float, t_end: float, wall: float) -> None:
        rate = f"{t / wall:.1f}x real time" if wall > 0 else ""
        bar.update(task, completed=t, total=t_end, rate=rate)

    return report, bar


def _run(args: argparse.Namespace) -> int:
    from console.headless.runner import run_scenario
    from console.headless.scenario import ScenarioError, resolve_scenario
    from console.resources import MissingExtraError, PackageDataError

    if args.plot:
        try:
            import console.figures  # noqa: F401  (before a long run, not after it)
        except MissingExtraError as exc:
            return _fail(f"--plot: {exc}")
    try:
        path = resolve_scenario(args.scenario)
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        return _fail(f"cannot read scenario {args.scenario}: {exc.strerror}")
    except (ScenarioError, PackageDataError) as exc:
        return _fail(str(exc).replace("\n", "\nerror: "))
    report, bar = _progress(path.stem)
    try:
        if bar is not None:
            bar.start()
        summary = run_scenario(
            text, source=str(path), duration=args.duration, record=args.record, progress=report
        )
    except ScenarioError as exc:
        return _fail(str(exc).replace("\n", "\nerror: "))
    except MissingExtraError as exc:
        return _fail(f"--record {args.record}: {exc}")
    except OSError as exc:
        return _fail(f"cannot write the recording {args.record}: {exc.strerror}")
    finally:
        if bar is not None:
            bar.stop()
    print(summary.text())
    if args.record:
        print(f"recording written to {args.record}")
    if args.plot:
        from console.figures.run_plots import write_run_plots

        for p in write_run_plots(summary, Path(args.plot)):
            print(p)
    return 0


def _sweep_progress():
    """A progress callback for :func:`console.headless.sweep.run_sweep`: a rich bar (runs,
    rate, time left) on a terminal, a plain line every 2 s otherwise."""
    from console.headless.runner import PROGRESS_EVERY_S

    def rate_left(done: int, total: int, start: int, wall: float) -> str:
        if wall <= 0 or done <= start:
            return ""
        rate = (done - start) / wall
        return f"{rate * 60:.1f} runs/min, {(total - done) / rate:.0f} s left"

    if not sys.stderr.isatty() or os.environ.get("TERM") == "dumb":
        state = {"last": -1.0, "start": None}

        def line(done: int, total: int, wall: float) -> None:
            if state["start"] is None:
                state["start"] = done
            if wall - state["last"] >= PROGRESS_EVERY_S or done == total:
                state["last"] = wall
                tail = rate_left(done, total, state["start"], wall)
                print(f"  {done} / {total} runs{', ' + tail if tail else ''}",
                      file=sys.stderr, flush=True)  # fmt: skip

        return line, None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    bar = Progress(
        TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
        console=Console(file=sys.stderr), transient=True,
    )  # fmt: skip
    task = bar.add_task("", total=1, rate="")
    start: list[int] = []

    def report(done: int, total: int, wall: float) -> None:
        if not start:
            start.append(done)
        bar.update(task, completed=done, total=total, rate=rate_left(done, total, start[0], wall))

    return report, bar


def _sweep(args: argparse.Namespace) -> int:
    from console.headless.sweep import plan_sweep, run_sweep
    from console.headless.sweep_exec import make_executor
    from console.headless.sweep_results import read_results, summary_text
    from console.headless.sweep_spec import SweepError, load_sweep
    from console.resources import MissingExtraError

    if args.plot:
        try:
            import console.figures  # noqa: F401  (before a long sweep, not after it)
        except MissingExtraError as exc:
            return _fail(f"--plot: {exc}")
    try:
        spec = load_sweep(args.spec)
        plan = plan_sweep(spec)
    except SweepError as exc:
        return _fail(str(exc).replace("\n", "\nerror: "))
    out = Path(args.out or Path("sweeps") / spec.model.sweep.name)
    workers = args.workers or os.cpu_count() or 1
    try:
        executor = make_executor(workers, ray=args.ray is not None, address=args.ray or None)
    except MissingExtraError as exc:
        return _fail(f"--ray: {exc}")
    where = "Ray" if args.ray is not None else f"{workers} worker{'s' * (workers > 1)}"
    print(f"sweep {spec.model.sweep.name}: {len(plan.tasks)} runs on {where}, results in {out}",
          flush=True)  # fmt: skip
    report, bar = _sweep_progress()
    try:
        if bar is not None:
            bar.start()
        outcome = run_sweep(plan, out, executor, fresh=args.fresh, progress=report)
    except SweepError as exc:
        return _fail(str(exc))
    finally:
        if bar is not None:
            bar.stop()
        executor.close()
    if outcome.resumed:
        print(f"resumed: {outcome.resumed} runs were already in {outcome.results}")
    if outcome.interrupted:
        print(f"interrupted: {outcome.resumed + outcome.ran} of {outcome.total} runs are in "
              f"{outcome.results}; run the same command again to resume")  # fmt: skip
        return 130
    rows = read_results(outcome.results)
    print(summary_text(rows, spec.varied))
    print(f"results: {outcome.results} ({outcome.failed} failed runs this time)")
    if args.plot:
        from console.figures.sweep_plots import write_sweep_plots

        for p in write_sweep_plots(rows, spec.varied, Path(args.plot)):
            print(p)
    return 0


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of processes, got {text!r}") from None
    if not 1 <= n <= 1024:
        raise argparse.ArgumentTypeError(f"expected 1 to 1024 workers, got {n}")
    return n


def _replay(args: argparse.Namespace) -> int:
    from console.headless.runner import replay

    report, bar = _progress("replay")
    try:
        if bar is not None:
            bar.start()
        result = replay(args.recording, progress=report)
    except (OSError, ValueError, ImportError) as exc:  # ImportError: the recording extra
        return _fail(str(exc))
    finally:
        if bar is not None:
            bar.stop()
    print(result.message)
    return 0 if result.identical else 1


def _convert(args: argparse.Namespace) -> int:
    from console.headless.recorder import jsonl_to_mcap
    from console.resources import MissingExtraError

    try:
        print(jsonl_to_mcap(args.recording, args.out))
    except MissingExtraError as exc:
        return _fail(str(exc))
    except (OSError, ValueError) as exc:
        return _fail(str(exc))
    return 0


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (v > 0 and v < 1e6):
        raise argparse.ArgumentTypeError(f"expected a duration in (0, 1e6) s, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error that says where to look."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _prog() -> str:
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return "python -m console" if name in ("__main__.py", "-c", "") else name


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    from console.settings import add_setting_flags

    prog = prog or _prog()
    parser = _Parser(
        prog=prog,
        allow_abbrev=False,
        description="Hyper-redundant manipulator console, planner and emulated testbed. "
        "Without a subcommand: the live console on the emulated testbed.",
        epilog="Settings are documented in docs/SETTINGS.md; scenarios in docs/SCENARIOS.md.",
    )
    parser.add_argument("--version", action="version", version=f"snakebed {version()}")
    add_setting_flags(parser)
    parser.set_defaults(func=_serve)
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario headless on the virtual clock")
    run.add_argument("scenario", help=SCENARIO_HELP)
    run.add_argument("--duration", type=_positive_float, help="simulated seconds")
    run.add_argument(
        "--record",
        metavar="FILE",
        help="write a recording: MCAP if FILE ends in .mcap (opens in Foxglove; the "
        "recording extra), JSON lines otherwise",
    )
    run.add_argument(
        "--plot", metavar="DIR", help="write PNG plots of the run into DIR (the plots extra)"
    )
    run.set_defaults(func=_run)
    sw = sub.add_parser("sweep", help="run many scenarios: a grid or random draws of a spec")
    sw.add_argument("spec", help="a sweep spec (TOML; docs/SWEEPS.md) or a shipped one's name")
    sw.add_argument(
        "--workers", type=_workers, help="processes (default: the core count; 1: this one)"
    )
    sw.add_argument(
        "--ray", nargs="?", const="", metavar="ADDRESS",
        help="run the runs as Ray tasks: a local Ray, or the cluster at ADDRESS (the "
        "cluster extra)",
    )  # fmt: skip
    sw.add_argument("--out", metavar="DIR", help="results folder (default sweeps/NAME)")
    sw.add_argument(
        "--fresh", action="store_true",
        help="discard the results already in the folder (default: resume from them)",
    )  # fmt: skip
    sw.add_argument("--plot", metavar="DIR", help="write PNG plots of the results into DIR")
    sw.set_defaults(func=_sweep)
    rep = sub.add_parser("replay", help="re-run a recording and check it is reproduced")
    rep.add_argument("recording", help="a recording written by `run --record`")
    rep.set_defaults(func=_replay)
    conv = sub.add_parser("convert", help="write a JSON-lines recording as MCAP")
    conv.add_argument("recording", help="a JSON-lines recording")
    conv.add_argument("out", help="the MCAP file to write")
    conv.set_defaults(func=_convert)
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
