"""Browser view: server time per whole-scene update, and update rates with 1 and 5 browsers.

Target (issue 7): one whole-scene update (truss, backbones, sonar cones and arcs, IR
arcs, obstacles, via points, poses) costs <= 1 ms of server time (median), and the view
keeps up with the stream rate (30 Hz) with several browsers connected.

Part 1 (no browser): ``SceneView.update`` on snapshots of the paper's §5 scenario, where
every layer changes from one frame to the next (the worst case), and on an unchanged
snapshot (the common case of an arm at rest). Baseline in the same run: encoding the same
snapshot as the JSON of ``GET /api/state`` (what the state stream pays per frame). Each
is reported as wall clock and as CPU time of the calling thread: on a shared machine the
wall clock also counts the time other processes hold the cores.

Part 2 (headless Chromium, skipped without /usr/bin/chromium and playwright): the console
with 1 and 5 browser tabs connected, fed a new snapshot on every redraw at the 30 Hz
stream rate; the achieved server-side update rate and the median server time per scene
update meanwhile (the browsers render on the same two cores).

With ``--against DIR`` (a checkout of another revision, e.g. a detached worktree of
main), part 1 also draws the same snapshots with that checkout's ``console/view/scene.py``
(its own module, on this checkout's geometry and snapshot types), alternating the two
views run by run, and prints the CPU ratio. ``--no-browsers`` skips part 2.

Run: ``python benchmarks/bench_view.py [--against DIR] [--no-browsers]``
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse
import importlib.util
import io
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from _timing import format_ratio, format_time, median_time, print_table

from console.api.context import encode_public
from console.control.wire import to_domain
from console.headless.library import ScenarioLibrary
from console.protocol import AddViaPoints, LoadScenario, ViaPoint
from console.runtime.clock import VirtualClock
from console.runtime.live import LiveService

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
MEASURE_S = 4.0
SETTLE_S = 1.0
STREAM_HZ = 30.0
#: Browser viewport (px): small, since five software-rendered tabs share two cores.
VIEWPORT = {"width": 800, "height": 500}


def scenario_snapshots(duration: float = 16.0, step: float = 0.25):
    """Snapshots of §5 (obstacles approaching, PSM deforming), with two via points."""
    service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    service.submit(to_domain(LoadScenario(name="section5")))
    service.submit(to_domain(AddViaPoints(points=[ViaPoint(x=0.5, y=4.5, theta=0.3)])))
    service.submit(to_domain(AddViaPoints(points=[ViaPoint(x=0.6, y=4.4, theta=0.4)])))
    snaps = [service.advance(step) for _ in range(round(duration / step))]
    service.stop()
    return snaps


class ReplayService:
    """A ControlService stand-in: every ``snapshot()`` call returns the next snapshot."""

    def __init__(self, snaps):
        self.snaps, self.i = snaps, 0

    def snapshot(self):
        self.i += 1
        return self.snaps[self.i % len(self.snaps)]

    def submit(self, command):
        raise NotImplementedError

    def scenario_names(self):
        return ["section5"]

    def start(self):
        pass

    def stop(self):
        pass


def median_cpu(fn, *, repeat: int = 31, number: int = 1) -> float:
    """Median CPU time of the calling thread per call of ``fn()`` (s)."""
    fn()
    runs = []
    for _ in range(repeat):
        c0 = time.thread_time()
        for _ in range(number):
            fn()
        runs.append((time.thread_time() - c0) / number)
    return statistics.median(runs)


def _scene_module(checkout: str):
    """``console/view/scene.py`` of another checkout, loaded as a module of its own."""
    path = Path(checkout) / "console" / "view" / "scene.py"
    if not path.is_file():
        raise SystemExit(f"--against: expected a checkout with {path}, not found")
    spec = importlib.util.spec_from_file_location("_baseline_scene", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _changing(view, snaps):
    """A callable drawing the next snapshot of ``snaps`` into ``view`` on every call."""
    k = [0]

    def changing():
        k[0] += 1
        view.update(snaps[k[0] % len(snaps)])

    view.update(snaps[0])
    return changing


def against(snaps, checkout: str, repeat: int = 21) -> None:
    """CPU per whole-scene update, this checkout's view and ``checkout``'s, alternating."""
    import viser

    from console.view.scene import SceneView

    base = _scene_module(checkout).SceneView
    servers = [viser.ViserServer(host="127.0.0.1", port=0, verbose=False) for _ in "ab"]
    fns = [
        _changing(cls(srv.scene, atomic=srv.atomic), snaps)
        for cls, srv in zip((SceneView, base), servers, strict=True)
    ]
    runs = ([], [])
    for _ in range(repeat):
        for fn, out in zip(fns, runs, strict=True):
            c0 = time.thread_time()
            for _ in snaps:
                fn()
            out.append((time.thread_time() - c0) / len(snaps))
    for srv in servers:
        srv.stop()
    this, that = (statistics.median(r) for r in runs)
    print_table(
        ["view", "CPU / update (median)", "vs the other checkout"],
        [
            ["this checkout", format_time(this), format_ratio(this / that)],
            [f"{checkout}", format_time(that), format_ratio(1.0)],
        ],
        title=f"Every layer changes, the two views alternating ({repeat} runs of "
        f"{len(snaps)} updates each)",
    )


def part1(snaps) -> None:
    import viser

    from console.view.scene import SceneView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    view = SceneView(server.scene, atomic=server.atomic)
    changing = _changing(view, snaps)

    last = snaps[-1]

    def static():
        view.update(last)

    def encode():
        encode_public(last, detail=True)

    rows = []
    for name, fn, number in (
        ("every layer changes", changing, len(snaps)),
        ("unchanged snapshot", static, 64),
        ("baseline: JSON of GET /api/state", encode, 64),
    ):
        wall = median_time(fn, repeat=21, number=number)
        cpu = median_cpu(fn, repeat=21, number=number)
        rows.append([name, wall, cpu])
    server.stop()
    json_cpu = rows[-1][2]
    print_table(
        ["case", "wall / update (median)", "CPU / update (median)", "CPU vs JSON encode"],
        [[n, format_time(w), format_time(c), format_ratio(c / json_cpu)] for n, w, c in rows],
        title=f"Whole-scene update ({last.truss.shape[0]} truss segments, "
        f"{len(last.sensors)} sensors, {len(last.obstacles)} obstacles); target <= 1 ms",
    )


def part2(snaps) -> None:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("\n(part 2 skipped: playwright not installed)")
        return
    if not Path(CHROMIUM).exists():
        print(f"\n(part 2 skipped: {CHROMIUM} missing)")
        return
    from console.view.app import ConsoleView

    rows = []
    tmp = tempfile.mkdtemp(prefix="bench-view-")
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            tmp, executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport=VIEWPORT,
        )  # fmt: skip
        view = ConsoleView(ReplayService(snaps), port=0, rate_hz=STREAM_HZ, out=io.StringIO())
        view.start()
        pages = []
        for n in (1, 5):
            opening = [context.new_page() for _ in range(n - len(pages))]
            for page in opening:  # load the new tabs side by side
                page.goto(view.url, wait_until="commit")
            for page in opening:
                page.get_by_role("button", name="E-STOP").wait_for(timeout=120_000)
            pages += opening
            time.sleep(SETTLE_S)
            cpu0, t0 = time.process_time(), time.monotonic()
            time.sleep(MEASURE_S)
            cpu = (time.process_time() - cpu0) / (time.monotonic() - t0)
            st = view.stats(since=t0)
            rows.append(
                [
                    n,
                    f"{STREAM_HZ:.0f} Hz",
                    f"{st['rate_hz']:.1f} Hz",
                    format_time(st["update_ms_median"] / 1e3),
                    format_time(st["update_cpu_ms_median"] / 1e3),
                    f"{100 * cpu:.0f} %",
                ]
            )
        for page in pages:
            page.close()
        view.stop()
        context.close()
    shutil.rmtree(tmp, ignore_errors=True)
    print_table(
        [
            "browsers",
            "stream rate",
            "achieved updates",
            "wall / update",
            "CPU / update",
            "server process CPU",
        ],
        rows,
        title="Console with browsers connected (every update changes the whole scene); "
        "server process CPU = all its threads (viser's event loop sends to every browser)",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", metavar="DIR", help="checkout to compare part 1 with")
    parser.add_argument("--no-browsers", action="store_true", help="skip part 2")
    args = parser.parse_args()
    snaps = scenario_snapshots()
    part1(snaps)
    if args.against:
        against(snaps, args.against)
    if not args.no_browsers:
        part2(snaps)


if __name__ == "__main__":
    main()
