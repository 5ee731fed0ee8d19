"""Browser view: server time per whole-scene update, and update rates with 1 and 5 browsers.

Target (issue 7): one whole-scene update (truss, backbones, sonar cones and arcs, IR
arcs, obstacles, via points, poses) costs <= 1 ms of server time (median), and the view
keeps up with the stream rate (30 Hz) with several browsers connected.

Part 1 (no browser): ``SceneView.update`` on snapshots of the paper's §5 scenario, where
every layer changes from one frame to the next (the worst case), and on an unchanged
snapshot (the common case of an arm at rest). Baseline in the same run: encoding the same
snapshot as the JSON of ``GET /api/state`` (what the state stream pays per frame).

Part 2 (headless Chromium, skipped without /usr/bin/chromium and playwright): the console
with 1 and 5 browser tabs connected, fed a new snapshot on every redraw; the achieved
server-side update rate at the 30 Hz stream rate and at 120 Hz, and the median server
time per scene update meanwhile (the browsers render on the same two cores).

Run: ``python benchmarks/bench_view.py``
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import io
import shutil
import tempfile
import time
from pathlib import Path

from _timing import format_ratio, format_time, median_time, print_table

from console.api.context import encode_public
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
#: Browser viewport (px): small, since five software-rendered tabs share two cores.
VIEWPORT = {"width": 800, "height": 500}


def scenario_snapshots(duration: float = 16.0, step: float = 0.25):
    """Snapshots of §5 (obstacles approaching, PSM deforming), with two via points."""
    service = LiveService(clock=VirtualClock())
    service.submit(LoadScenario(name="section5"))
    service.submit(AddViaPoints(points=[ViaPoint(x=0.5, y=4.5, theta=0.3)]))
    service.submit(AddViaPoints(points=[ViaPoint(x=0.6, y=4.4, theta=0.4)]))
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


def part1(snaps) -> None:
    import viser

    from console.view.scene import SceneView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    view = SceneView(server.scene, atomic=server.atomic)
    view.update(snaps[0])
    k = [0]

    def changing():
        k[0] += 1
        view.update(snaps[k[0] % len(snaps)])

    t_change = median_time(changing, repeat=31, number=len(snaps))
    last = snaps[-1]
    view.update(last)
    t_static = median_time(lambda: view.update(last), repeat=31)
    t_json = median_time(lambda: encode_public(last, detail=True), repeat=31)
    server.stop()
    print_table(
        ["case", "server time / update (median)", "vs JSON state encode"],
        [
            ["every layer changes", format_time(t_change), format_ratio(t_change / t_json)],
            ["unchanged snapshot", format_time(t_static), format_ratio(t_static / t_json)],
            ["baseline: JSON of GET /api/state", format_time(t_json), "1.0x"],
        ],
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
        for rate in (30.0, 120.0):
            view = ConsoleView(ReplayService(snaps), port=0, rate_hz=rate, out=io.StringIO())
            view.start()
            pages = []
            for n in (1, 5):
                while len(pages) < n:
                    page = context.new_page()
                    page.goto(view.url)
                    page.get_by_role("button", name="E-STOP").wait_for(timeout=120_000)
                    pages.append(page)
                time.sleep(1.0)
                view.update_times.clear()
                view.update_stamps.clear()
                time.sleep(MEASURE_S)
                st = view.stats()
                target = f"{rate:.0f} Hz"
                rows.append(
                    [
                        n,
                        target,
                        f"{st['rate_hz']:.1f} Hz",
                        format_time(st["update_ms_median"] / 1e3),
                    ]
                )
            for page in pages:
                page.close()
            view.stop()
        context.close()
    shutil.rmtree(tmp, ignore_errors=True)
    print_table(
        ["browsers", "redraw rate asked", "achieved updates", "server time / update"],
        rows,
        title="Console with browsers connected (every update changes the whole scene)",
    )


def main() -> None:
    snaps = scenario_snapshots()
    part1(snaps)
    part2(snaps)


if __name__ == "__main__":
    main()
