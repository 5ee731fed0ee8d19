"""What a first-time operator sees in the console, in a real headless Chromium.

Help and keys, sensor coverage and unseen obstacles, the obstacle map, the e-stop and
fault banner with its one clearing button and the tinted scene, the live plots (seconds
of controller time, values in the legend), the metre grid labels, the cursor readout and
the stroke-usage legend, and turning a via point by its ring. One console, service and
browser for the module (the helpers of tests/test_browser.py); the service runs on a
virtual clock the tests advance. Screenshots land in ``artifacts/``; with
``CONSOLE_UPDATE_DOCS_SCREENSHOT=1`` the README's screenshots are refreshed from them.
"""

from __future__ import annotations

import math
import os
import re
import shutil

import numpy as np
import pytest
from test_browser import (
    ARGS,
    ARTIFACTS,
    CHROMIUM,
    LOOPBACK,
    ROOT,
    TOKEN,
    WAIT_S,
    Console,
    browser_session,
    near_color,
    wait_until,
)

pytestmark = pytest.mark.browser

DOCS = ROOT / "docs"
UPDATE_DOCS = os.environ.get("CONSOLE_UPDATE_DOCS_SCREENSHOT") == "1"


class _WithMap:
    """A snapshot carrying an obstacle map (the key the avoidance work adds)."""

    def __init__(self, snap, m):
        self._snap, self.obstacle_map = snap, m

    def __getattr__(self, name):
        return getattr(self._snap, name)


class MapService:
    """The live service, with an obstacle map the test sets (None: no map in snapshots)."""

    def __init__(self, inner):
        self.inner = inner
        self.obstacle_map = None
        self._wrapped: tuple = (None, None, None)

    def snapshot(self):
        snap = self.inner.snapshot()
        if self.obstacle_map is None:
            return snap
        if self._wrapped[0] is not snap or self._wrapped[1] is not self.obstacle_map:
            self._wrapped = (snap, self.obstacle_map, _WithMap(snap, self.obstacle_map))
        return self._wrapped[2]

    def __getattr__(self, name):
        return getattr(self.inner, name)


class UI(Console):
    """Console of tests/test_browser.py over a :class:`MapService`."""

    def __init__(self, pw, tmp: str):
        from fastapi.testclient import TestClient

        from console.api.app import create_app
        from console.headless.library import ScenarioLibrary
        from console.runtime.clock import VirtualClock
        from console.runtime.commands import LoadScenario
        from console.runtime.live import LiveService
        from console.settings import ConsoleSettings
        from console.view.app import ConsoleView

        self.live = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
        assert self.live.submit(LoadScenario(name="section5")).ok
        self.live.advance(0.1)
        self.service = MapService(self.live)
        app = create_app(self.live, ConsoleSettings(token=TOKEN, line_enabled=False))
        self.api = TestClient(app, base_url=LOOPBACK)
        self.view = ConsoleView(self.service, port=0, lease=app.state.console.lease)
        self.view.start()
        self.context = pw.chromium.launch_persistent_context(
            tmp, executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport={"width": 1280, "height": 800},
        )  # fmt: skip
        self.page, self.operator = self.open_page()
        self.page.get_by_role("button", name="Take control").click(timeout=4 * WAIT_S * 1000)
        wait_until(lambda: self.view.holds_lease(self.operator.client_id), "the lease")

    def advance(self, seconds: float):
        snap = self.live.advance(seconds)
        self.view.redraw(force_status=True)
        return snap

    def close(self):
        self.context.close()
        self.view.stop()
        self.live.stop()

    def focus_scene(self) -> None:
        """Put the keyboard focus on the scene: a ctrl-click on empty floor reads only."""
        self.ctrl_click(-2.5, 0.3)

    def ctrl_click(self, x: float, y: float) -> None:
        sx, sy = self.to_screen(self.operator, self.page, x, y)
        self.page.keyboard.down("Control")
        try:
            self.page.mouse.click(sx, sy)
        finally:
            self.page.keyboard.up("Control")

    def px_per_m(self) -> float:
        a = self.to_screen(self.operator, self.page, 0.0, 0.0)
        b = self.to_screen(self.operator, self.page, 0.0, 1.0)
        return abs(b[1] - a[1])

    def shot(self, name: str) -> np.ndarray:
        self.view.redraw(force_status=True)
        self.page.wait_for_timeout(500)
        return self.screenshot(self.page, name)


@pytest.fixture(scope="module")
def ui():
    yield from browser_session(UI, "console-ui-")


def bluish(img: np.ndarray, xy, *, radius: int) -> bool:
    """Some pixel near ``xy`` is tinted blue (the thin sonar outline, anti-aliased towards
    the white floor; the grid lines are neutral grey)."""
    x, y = round(xy[0]), round(xy[1])
    patch = img[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
    blue = (patch[..., 2] - patch[..., 0] >= 20) & (patch.sum(axis=-1) < 720)
    return bool(np.any(blue))


def _docs_copy(name: str, target: str) -> None:
    if UPDATE_DOCS or not (DOCS / target).exists():
        shutil.copyfile(ARTIFACTS / name, DOCS / target)


def test_help_is_on_screen_and_the_h_key_opens_it(ui):
    page = ui.page
    help_box = page.get_by_text("shift-click", exact=False).first
    assert help_box.is_visible()
    text = page.locator("body").inner_text()
    for phrase in ("place a via point", "move it", "turn the via point", "remove it",
                   "ctrl-click", "space", "E-STOP"):  # fmt: skip
        assert phrase in text, phrase
    ui.focus_scene()
    page.keyboard.press("h")
    page.get_by_text("How to use the console").wait_for(timeout=WAIT_S * 1000)
    page.get_by_role("button", name="Close", exact=True).click()
    page.get_by_text("How to use the console").wait_for(state="hidden", timeout=WAIT_S * 1000)


def test_coverage_is_drawn_faintly_and_an_unseen_obstacle_is_marked(ui):
    from console.runtime.commands import AddObstacle, MoveObstacle, RemoveObstacle
    from planner.world import Circle

    c = ui
    style = c.view.style
    snap = c.advance(0.05)
    # the far end of every sonar's full cone (2.5 m out, beyond the walls that echo at
    # about 1 m) is outlined faintly
    img = c.shot("console_coverage.png")
    box = c.page.locator("canvas[data-engine]").first.bounding_box()
    hits = []
    for s in (s for s in snap.sensors if s.kind == "us"):
        tip = np.asarray(s.position) + s.max_range * np.asarray(s.axis)
        x, y = c.to_screen(c.operator, c.page, *tip)
        if 330 < x < box["x"] + box["width"] - 5 and 5 < y < box["y"] + box["height"] - 5:
            hits.append(bluish(img, (x, y), radius=4))
    assert len(hits) >= 4 and sum(hits) >= len(hits) - 1, hits
    # an obstacle between stations, 9 cm from the arm's side, where no cone reaches
    ir = [s for s in snap.sensors if s.kind == "ir" and s.side == 1]
    y_mid = 0.5 * (ir[1].position[1] + ir[2].position[1])
    x_side = max(s.position[0] for s in ir)
    where = (x_side + 0.09 + 0.04, y_mid)
    before = {o.id for o in snap.obstacles}
    assert c.live.submit(AddObstacle(shape=Circle("hidden", where, 0.04))).ok
    (oid,) = {o.id for o in c.advance(0.05).obstacles} - before  # the controller names it
    wait_until(lambda: oid in c.view.scene.unseen_obstacles(), "the unseen mark")
    img = c.shot("console_unseen.png")
    at = c.to_screen(c.operator, c.page, *where)
    assert near_color(img, at, style.unseen, radius=2, tol=40)
    # moved into the sonar cone of the next station it is seen
    us = next(s for s in snap.sensors if s.name == "us-1R")
    assert c.live.submit(MoveObstacle(obstacle_id=oid, xy=(us.position[0] + 0.5,
                                                           us.position[1]))).ok  # fmt: skip
    c.advance(0.05)
    wait_until(lambda: oid not in c.view.scene.unseen_obstacles(), "the obstacle seen")
    img = c.shot("console_seen.png")
    at = c.to_screen(c.operator, c.page, us.position[0] + 0.5, us.position[1])
    assert not near_color(img, at, style.unseen, radius=2, tol=40)
    assert c.live.submit(RemoveObstacle(obstacle_id=oid)).ok
    c.advance(0.05)


def test_the_obstacle_map_is_drawn_when_the_snapshot_has_one(ui):
    c = ui
    xs = np.linspace(-1.6, -1.2, 9)
    c.service.obstacle_map = [[float(x), 1.0, 1.0] for x in xs]
    try:
        wait_until(lambda: "/sensors/obstacle_map" in c.view.scene._h, "the map layer")
        img = c.shot("console_map.png")
        from console.view.geometry import weight_colors

        dark = weight_colors([1.0])[0]
        hits = [near_color(img, c.to_screen(c.operator, c.page, x, 1.0), dark, radius=2,
                           tol=50) for x in xs]  # fmt: skip
        assert sum(hits) >= 7, hits
    finally:
        c.service.obstacle_map = None
    c.view.redraw(force_status=True)


def test_space_estops_the_banner_says_why_and_re_arm_clears_it(ui):
    c = ui
    style = c.view.style
    floor = c.to_screen(c.operator, c.page, -2.5, 0.3)  # empty floor, off the grid lines
    img = c.shot("console_armed.png")
    assert near_color(img, floor, (255, 255, 255), radius=1, tol=8)
    c.focus_scene()
    c.page.keyboard.press(" ")
    wait_until(lambda: c.advance(0.005).estop, "the e-stop from the space key")
    banner = c.page.locator(".snakebed-banner")
    banner.wait_for(timeout=WAIT_S * 1000)
    text = banner.inner_text()
    assert "E-STOP LATCHED" in text and f"browser {c.operator.client_id}" in text
    assert re.search(r"t = \d+\.\d\d s", text)
    img = c.shot("console_estop.png")
    assert near_color(img, floor, style.alarm_estop, radius=1, tol=12)
    assert not near_color(img, floor, (255, 255, 255), radius=1, tol=8)
    # one button clears it, and nothing else offers to
    buttons = c.page.get_by_role("button")
    names = [buttons.nth(i).inner_text().strip() for i in range(buttons.count())]
    assert names.count("Re-arm") == 1
    assert not [n for n in names if "reset" in n.lower() or ("arm" in n.lower() and n != "Re-arm")]
    _docs_copy("console_estop.png", "console_estop.png")
    c.page.get_by_role("button", name="Re-arm", exact=True).click()
    wait_until(lambda: not c.advance(0.005).estop, "the re-arm")
    banner.wait_for(state="hidden", timeout=WAIT_S * 1000)
    img = c.shot("console_rearmed.png")
    assert near_color(img, floor, (255, 255, 255), radius=1, tol=8)


def test_a_fault_shows_its_reason_and_one_button_resets_and_re_arms(ui):
    c = ui
    ctl = c.live.controller
    poll = ctl.testbed.driver.poll_block

    def without_25(now):  # sonar 25 falls silent
        items, blocks = poll(now)
        return [r for r in items if r.sensor_id != 25], blocks

    ctl.testbed.driver.poll_block = without_25
    try:
        wait_until(lambda: c.advance(0.1).faults, "the silent-sensor fault")
    finally:
        ctl.testbed.driver.poll_block = poll
    c.advance(0.4)  # the sonar answers again; the fault stays latched until reset
    banner = c.page.locator(".snakebed-banner")
    wait_until(lambda: "FAULT LATCHED" in (banner.inner_text() if banner.count() else ""),
               "the fault banner")  # fmt: skip
    assert "sensor_silent (sensor 25)" in banner.inner_text()
    c.shot("console_fault.png")
    c.page.get_by_role("button", name="Reset faults and re-arm").click()
    wait_until(lambda: not c.advance(0.01).faults, "the faults reset")
    snap = c.advance(0.01)
    assert snap.safety == "held" and not snap.estop
    banner.wait_for(state="hidden", timeout=WAIT_S * 1000)


def test_plots_show_controller_seconds_and_live_values(ui):
    c = ui
    for _ in range(6):
        c.advance(0.1)
    c.page.get_by_text("Loop lateness (p99)").first.scroll_into_view_if_needed()
    t_now = c.live.snapshot().t

    def charts():
        return c.page.evaluate(
            """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(u => ({
                title: u.chart.root.querySelector('.u-title')?.textContent ?? '',
                time: u.chart.scales.x.time, min: u.chart.scales.x.min,
                max: u.chart.scales.x.max, ticks: u.chart.axes[0]._values ?? [],
                label: u.chart.root.querySelector('.u-label')?.textContent ?? ''}))"""
        )

    got = wait_until(lambda: [x for x in charts() if x["max"] and x["max"] > t_now - 0.2],
                     "the plots' data")  # fmt: skip
    titles = {x["title"] for x in charts()}
    assert {"End-effector error", "Clearance per obstacle", "Stroke usage per bay",
            "Loop lateness (p99)"} <= titles  # fmt: skip
    for chart in got:
        assert chart["time"] is False
        assert 0.0 <= chart["min"] < chart["max"] <= t_now + 1e-6  # seconds, not ms since 1970
        assert chart["ticks"] and all(re.fullmatch(r"-?[\d.,]+", str(v)) for v in chart["ticks"])
    legends = c.page.locator(".snakebed-legend-item")
    text = " ".join(legends.nth(i).inner_text() for i in range(legends.count()))
    assert "--" not in text
    assert re.search(r"\|e xy\| \d+\.\d\d mm", text)
    assert re.search(r"obstacle-1 \d+\.\d cm", text) and re.search(r"bay 9 \d\.\d\d", text)
    c.shot("console_plots.png")
    _docs_copy("console_plots.png", "console_plots.png")


def test_grid_labels_cursor_readout_and_the_usage_legend(ui):
    from console.view.geometry import USAGE_STOPS

    c = ui
    page = c.page
    page.get_by_text("cursor", exact=False).first.scroll_into_view_if_needed()
    target = (0.75, 1.5)
    c.ctrl_click(*target)  # reads only: places nothing
    readout = page.get_by_text(re.compile(r"cursor x = ")).first
    readout.wait_for(timeout=WAIT_S * 1000)
    m = re.search(r"x = ([-+\d.]+) m, y = ([-+\d.]+) m", readout.inner_text())
    tol = 3.0 / c.px_per_m()
    assert abs(float(m.group(1)) - target[0]) < tol and abs(float(m.group(2)) - target[1]) < tol
    c.advance(0.01)
    assert c.state()["via_points"] == []
    # the grid's metre labels: text under the "x 1 m" anchor, gone when it is hidden
    handles = c.view.server.scene._handle_from_node_name
    names = [n for n in handles if n.startswith("/scale/")]
    assert {"/scale/x0", "/scale/y0"} <= set(names)
    label = next(handles[n] for n in names if handles[n].text == "x 1 m")
    x, y = (round(v) for v in c.to_screen(c.operator, page, 1.0, -0.5))  # top-centre anchor

    def darkest() -> int:
        img = c.shot("console_scale.png")
        return int(img[y : y + 16, x - 20 : x + 20].sum(axis=-1).min())

    with_label = darkest()
    label.visible = False
    try:
        without = darkest()
    finally:
        label.visible = True
    assert with_label < without - 100, (with_label, without)
    # the stroke-usage colour legend, from the same stops as the truss
    page.get_by_text("Legend", exact=True).click()
    bar = page.locator(".snakebed-legend div").first
    bar.wait_for(timeout=WAIT_S * 1000)
    style = bar.get_attribute("style") or ""
    for stop in USAGE_STOPS:
        assert "rgb({}, {}, {})".format(*stop) in style.replace("rgb(", "rgb(")
    assert "at a limit" in page.locator(".snakebed-legend").inner_text()


def test_a_via_point_turns_by_dragging_its_ring(ui):
    from console.runtime.commands import AddViaPoints, ClearViaPoints
    from planner.pose import Pose

    c = ui
    page = c.page
    c.live.submit(ClearViaPoints())
    start, want = 0.3, 0.9  # headings (rad, clockwise from +y), both reachable there
    assert c.live.submit(AddViaPoints(points=(Pose(0.5, 4.5, start),))).ok
    c.advance(0.02)
    style = c.view.style
    ahead = style.turn_offset * style.via_radius
    ring = (0.5 + ahead * math.sin(start), 4.5 + ahead * math.cos(start))
    goal = (0.5 + 0.35 * math.sin(want), 4.5 + 0.35 * math.cos(want))
    sx, sy = c.to_screen(c.operator, page, *ring)
    gx, gy = c.to_screen(c.operator, page, *goal)
    c.shot("console_via_ring.png")
    page.mouse.move(sx, sy)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(sx + (gx - sx) * k / 10, sy + (gy - sy) * k / 10)
        page.wait_for_timeout(60)
    page.mouse.up()

    def turned():
        v = c.advance(0.01).via_points
        return v.shape[0] == 1 and abs(float(v[0, 2]) - want) < 0.1

    wait_until(turned, "the via point to turn")
    v = c.state()["via_points"]
    assert len(v) == 1 and v[0]["x"] == pytest.approx(0.5, abs=1e-6)
    assert v[0]["y"] == pytest.approx(4.5, abs=1e-6)
    c.shot("console_via_turned.png")
