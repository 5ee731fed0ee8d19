"""The viser operator console in a real headless Chromium (Playwright, SwiftShader WebGL).

One browser for the module. The service runs on a virtual clock that the tests advance,
so what the controller has done is known exactly; the REST app shares the service and the
operator lease with the console and is read in-process (``GET /api/state``). Screen
positions of world points come from the browser's own camera (reported to the server):
a pinhole projection with the camera's position, look-at point, up vector and field of
view. Screenshots land in ``artifacts/``.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

#: Base URL of the in-process client: the app answers loopback Host names only.
LOOPBACK = "http://127.0.0.1"

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
IN_CI = os.environ.get("CI") == "true"
ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"
DOCS_SHOT = ROOT / "docs" / "console.png"
TOKEN = "browser-test-token-0123456789"
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
WAIT_S = 20.0
#: A page's load and its first inputs (slow when the machine is busy) (s).
LOAD_S = 60.0

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None

if (sync_playwright is None or not Path(CHROMIUM).exists()) and not IN_CI:
    pytest.skip(
        "needs playwright and Debian's chromium (/usr/bin/chromium)", allow_module_level=True
    )


def wait_until(predicate, what: str, timeout: float = WAIT_S):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def settle(page) -> None:
    """Wait for two painted frames after a page load. The first frames compile shaders,
    which takes a software renderer tens of seconds on a busy machine; a click meanwhile
    waits for them (Playwright waits for the frame after a click) and can time out."""
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


class Console:
    """Service + REST app + viser console + one browser, shared by the module."""

    def __init__(self, pw, tmp: str):
        from fastapi.testclient import TestClient

        from console.api.app import create_app
        from console.headless.library import ScenarioLibrary
        from console.runtime.clock import VirtualClock
        from console.runtime.commands import LoadScenario
        from console.runtime.live import LiveService
        from console.settings import ConsoleSettings
        from console.view.app import ConsoleView

        self.service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
        assert self.service.submit(LoadScenario(name="section5")).ok
        self.service.advance(0.1)
        app = create_app(self.service, ConsoleSettings(token=TOKEN, line_enabled=False))
        self.api = TestClient(app, base_url=LOOPBACK)
        self.view = ConsoleView(self.service, port=0, lease=app.state.console.lease)
        self.view.start()
        self.context = pw.chromium.launch_persistent_context(
            tmp, executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport={"width": 1280, "height": 800},
        )  # fmt: skip
        # A page's first inputs wait until the software renderer is through its start-up:
        # 8-25 s were seen at load 9 on two cores, where a click's default 30 s ran out.
        self.context.set_default_timeout(LOAD_S * 1000)
        self.page, self.operator = self.open_page()
        self.page.get_by_role("button", name="Take control").click()
        wait_until(lambda: self.view.holds_lease(self.operator.client_id), "the lease")

    def open_page(self):
        before = set(self.view.server.get_clients())
        page = self.context.new_page()
        page.goto(self.view.url)
        page.get_by_role("button", name="E-STOP").wait_for(timeout=WAIT_S * 1000)
        settle(page)
        close = page.locator('[class*="Notification"] button')  # the "software WebGL" notice
        try:
            close.first.click(timeout=3000)
        except Exception:  # no notice shown: nothing to close
            pass
        client = wait_until(
            lambda: [c for k, c in self.view.server.get_clients().items() if k not in before],
            "the browser's connection",
        )[0]
        wait_until(lambda: client.camera.image_width > 0, "the camera report")
        return page, client

    def close(self):
        self.context.close()
        self.view.stop()
        self.service.stop()

    # -- helpers --------------------------------------------------------------------------
    @contextlib.contextmanager
    def frozen(self):
        """The operator page frozen (no frames, no timers: Page lifecycle "frozen") while
        the block works in other pages: its redraw of the §5 scene otherwise takes part of
        a core the software renderer of a new page needs. Made active again after it."""
        cdp = self.context.new_cdp_session(self.page)
        cdp.send("Page.setWebLifecycleState", {"state": "frozen"})
        try:
            yield
        finally:
            cdp.send("Page.setWebLifecycleState", {"state": "active"})
            cdp.detach()

    def state(self) -> dict:
        r = self.api.get("/api/state")
        assert r.status_code == 200
        return r.json()

    def advance(self, seconds: float):
        snap = self.service.advance(seconds)
        self.view.redraw(force_status=True)
        return snap

    def to_screen(self, client, page, x: float, y: float) -> tuple[float, float]:
        cam = client.camera
        p, look, up = (np.asarray(v, dtype=float) for v in (cam.position, cam.look_at,
                                                             cam.up_direction))  # fmt: skip
        fwd = (look - p) / np.linalg.norm(look - p)
        right = np.cross(fwd, up)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        d = np.array([x, y, 0.0]) - p
        w, h = cam.image_width, cam.image_height
        f = 0.5 * h / math.tan(0.5 * cam.fov)
        u = 0.5 * w + f * (d @ right) / (d @ fwd)
        v = 0.5 * h - f * (d @ true_up) / (d @ fwd)
        box = page.locator("canvas").first.bounding_box()
        return box["x"] + u * box["width"] / w, box["y"] + v * box["height"] / h

    def screenshot(self, page, name: str) -> np.ndarray:
        from PIL import Image

        ARTIFACTS.mkdir(exist_ok=True)
        path = ARTIFACTS / name
        notices = page.locator('[class*="Notification"] button')  # a late "software WebGL"
        for i in range(notices.count()):  # notice would cover the scene
            try:
                notices.nth(i).click(timeout=1000)
            except Exception:  # gone meanwhile
                pass
        page.screenshot(path=str(path))
        return np.asarray(Image.open(path).convert("RGB")).astype(int)


def near_color(img: np.ndarray, xy, color, *, radius: int = 3, tol: int = 45) -> bool:
    """Whether some pixel within ``radius`` of ``xy`` is within ``tol`` of ``color``.

    The renderer's tone mapping moves colours by up to ~30 levels per channel.
    """
    x, y = round(xy[0]), round(xy[1])
    patch = img[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
    return bool(np.any(np.all(np.abs(patch - np.asarray(color)) <= tol, axis=-1)))


def browser_session(make, prefix: str):
    """Yield ``make(playwright, tmp_dir)`` for a module's tests, closed and cleaned after."""
    if sync_playwright is None:
        pytest.fail("playwright is not installed (pip install playwright)")
    tmp = tempfile.mkdtemp(prefix=prefix)
    with sync_playwright() as pw:
        c = make(pw, tmp)
        try:
            yield c
        finally:
            c.close()
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def console():
    yield from browser_session(Console, "console-browser-")


@pytest.fixture
def operator_page_frozen(console):
    """The module's operator page frozen for a test that works in pages of its own
    (:meth:`Console.frozen`)."""
    with console.frozen():
        yield console


def _frames_drawn(c: Console, n: int = 3) -> None:
    """Let the software renderer paint a few frames after the last scene change."""
    c.view.redraw(force_status=True)
    c.page.wait_for_timeout(150 * n)


def test_console_loads_and_draws_the_arm(console):
    from console.view.geometry import USAGE_STOPS

    c = console
    snap = c.advance(0.05)
    _frames_drawn(c)
    img = c.screenshot(c.page, "console_arm.png")
    n_plates = snap.frames.shape[0]
    legs = snap.truss[n_plates:].reshape(-1, 3, 2, 2)
    green = USAGE_STOPS[0]
    hits = []
    for leg in legs[:, 0]:  # the left legs, away from backbones and sonar apexes
        p = leg[0] + 0.3 * (leg[1] - leg[0])
        hits.append(near_color(img, c.to_screen(c.operator, c.page, *p), green))
    assert sum(hits) >= 0.8 * len(hits), hits
    # and not everywhere: empty floor between the arm and the right wall is not arm-coloured
    assert not near_color(img, c.to_screen(c.operator, c.page, 0.7, 0.5), green)


def test_a_click_on_the_plane_adds_a_via_point(console):
    from console.runtime.commands import ClearViaPoints

    c = console
    c.service.submit(ClearViaPoints())
    c.advance(0.01)
    target, theta = (0.5, 4.5), 0.3  # reachable (θ = 0 there would need too much stroke)
    c.view._panels[c.operator.client_id].via_theta.value = math.degrees(theta)
    sx, sy = c.to_screen(c.operator, c.page, *target)
    c.page.mouse.click(sx, sy)
    # shown at once (a pending marker), before the controller has run a cycle
    wait_until(lambda: len(c.view.scene._via) == 1, "the pending via marker")
    _frames_drawn(c, 2)
    img = c.screenshot(c.page, "console_via_pending.png")
    assert near_color(img, (sx, sy), c.view.style.via_pending, radius=4)
    c.advance(0.01)
    state = c.state()
    assert len(state["via_points"]) == 1
    v = state["via_points"][0]
    px_per_m = abs(c.to_screen(c.operator, c.page, 0.0, 1.0)[1] - c.to_screen(
        c.operator, c.page, 0.0, 0.0)[1])  # fmt: skip
    assert math.hypot(v["x"] - target[0], v["y"] - target[1]) < 3.0 / px_per_m
    assert v["theta"] == pytest.approx(theta)


def test_the_estop_button_latches_the_estop(console):
    c = console
    assert c.state()["estop"] is False
    c.page.get_by_role("button", name="E-STOP").click()
    wait_until(lambda: c.advance(0.005).estop, "the e-stop")
    c.advance(0.2)
    state = c.state()
    assert state["estop"] is True and state["mode"] == "estop"
    c.page.get_by_role("button", name="Re-arm").click()
    wait_until(lambda: not c.advance(0.005).estop, "the re-arm")
    assert c.state()["estop"] is False


def test_dragging_an_obstacle_close_makes_the_ir_arc_appear(console):
    c = console
    snap = c.advance(0.01)
    ob = next(o for o in snap.obstacles if o.id == "obstacle-1")
    ir = next(s for s in snap.sensors if s.name == "ir-3R")  # bay 3, right side
    assert not ir.detected
    start = np.asarray(ob.points[0], dtype=float)
    goal = np.array([ir.position[0] + 0.05 + ob.size, ir.position[1]])  # surface 5 cm out
    sx, sy = c.to_screen(c.operator, c.page, *start)
    gx, gy = c.to_screen(c.operator, c.page, *goal)
    c.page.mouse.move(sx, sy)
    c.page.mouse.down()
    for k in range(1, 13):
        c.page.mouse.move(sx + (gx - sx) * k / 12, sy + (gy - sy) * k / 12)
        c.page.wait_for_timeout(60)
    c.page.mouse.up()

    def moved():
        o = next(o for o in c.advance(0.01).obstacles if o.id == "obstacle-1")
        return np.hypot(*(np.asarray(o.points[0]) - goal)) < 0.03

    wait_until(moved, "the obstacle to move")

    def detected():
        s = c.advance(0.02)
        return s if next(x for x in s.sensors if x.id == ir.id).detected else None

    snap = wait_until(detected, "the IR detection")
    ir = next(x for x in snap.sensors if x.id == ir.id)
    _frames_drawn(c)
    img = c.screenshot(c.page, "console_ir_arc.png")
    tip = np.asarray(ir.position) + ir.max_range * np.asarray(ir.axis)
    at = c.to_screen(c.operator, c.page, *tip)
    style = c.view.style
    assert near_color(img, at, style.ir, radius=5) or near_color(img, at, style.ir_push, radius=5)
    # the left side's arc at the same bay is not drawn (nothing there)
    left = next(x for x in snap.sensors if x.name == "ir-3L")
    tip_l = np.asarray(left.position) + left.max_range * np.asarray(left.axis)
    at_l = c.to_screen(c.operator, c.page, *tip_l)
    assert not near_color(img, at_l, style.ir, radius=5)
    assert not near_color(img, at_l, style.ir_push, radius=5)
    if not DOCS_SHOT.exists() or os.environ.get("CONSOLE_UPDATE_DOCS_SCREENSHOT") == "1":
        DOCS_SHOT.parent.mkdir(exist_ok=True)
        shutil.copyfile(ARTIFACTS / "console_ir_arc.png", DOCS_SHOT)


def test_a_viewer_without_the_lease_cannot_command(console):
    from console.runtime.commands import ClearViaPoints

    c = console
    c.service.submit(ClearViaPoints())
    c.advance(0.01)
    with contextlib.ExitStack() as frozen:
        frozen.enter_context(c.frozen())  # the operator's page is idle until its release
        viewer_page, viewer = c.open_page()
        try:
            assert viewer.client_id != c.operator.client_id
            assert viewer_page.get_by_role("button", name="Execute").is_disabled()
            assert viewer_page.get_by_role("button", name="Clear via points").is_disabled()
            assert not viewer_page.get_by_role("button", name="E-STOP").is_disabled()
            # taking control is refused while the operator's browser holds the lease
            viewer_page.get_by_role("button", name="Take control").click()
            viewer_page.get_by_text("Control refused").wait_for(timeout=WAIT_S * 1000)
            assert c.view.holds_lease(c.operator.client_id)
            # a click on the viewer's canvas places nothing
            sx, sy = c.to_screen(viewer, viewer_page, 0.5, 4.5)
            viewer_page.mouse.click(sx, sy)
            viewer_page.get_by_text("via_points refused").wait_for(timeout=WAIT_S * 1000)
            c.advance(0.02)
            assert c.state()["via_points"] == []
            # nor does the REST API get the lease while the browser holds it
            r = c.api.post("/api/lease", headers={"Authorization": f"Bearer {TOKEN}"})
            assert r.status_code == 409
            c.screenshot(viewer_page, "console_viewer.png")
            # once the operator releases, the viewer can take control
            frozen.close()  # the operator's page, active again
            c.page.get_by_role("button", name="Release control").click()
            wait_until(lambda: not c.view.holds_lease(c.operator.client_id), "the release")
            viewer_page.get_by_role("button", name="Take control").click()
            wait_until(lambda: c.view.holds_lease(viewer.client_id), "the viewer's lease")
            wait_until(
                lambda: not viewer_page.get_by_role("button", name="Execute").is_disabled(),
                "the viewer's controls",
            )
        finally:
            viewer_page.close()


def test_the_console_behind_the_api_needs_the_token(console, operator_page_frozen):
    """The served console (``/console`` behind the API, viser on loopback): the printed URL
    carries the token once and the page drops it from the address bar; a page opened
    without the cookie is read-only (E-STOP and Take control refused) until the token is
    typed in; a page on a foreign origin never reaches viser."""
    import httpx
    from _server import ServerProcess

    srv = ServerProcess(service="fake", view_port=0, fake_hz=0.0)  # a still scene: the
    try:  # software renderer keeps up, and clicks are not queued behind frames
        state = lambda: httpx.get(f"{srv.base_url}/api/state", timeout=10).json()  # noqa: E731
        lease = lambda: httpx.get(f"{srv.base_url}/api/lease", timeout=10).json()["held"]  # noqa: E731
        # Read-only: a fresh page without the cookie.
        page = console.context.new_page()
        page.goto(f"{srv.base_url}/console/")
        page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_S * 1000)
        settle(page)
        page.get_by_role("button", name="E-STOP").click()
        page.get_by_role("button", name="Take control").click()
        time.sleep(1.0)
        assert state()["estop"] is False and lease() is False
        # Typing the token unlocks it.
        page.get_by_role("textbox").first.fill(srv.token)  # the lease folder comes first
        page.get_by_role("button", name="Take control").click()
        wait_until(lease, "the lease taken with the typed token")
        page.get_by_role("button", name="Release control").click()
        wait_until(lambda: not lease(), "the lease released")
        page.close()
        # The printed URL: token in once, kept as a cookie, gone from the address bar.
        page = console.context.new_page()
        page.goto(f"{srv.base_url}/console/?token={srv.token}")
        page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_S * 1000)
        settle(page)
        assert "token" not in page.url
        names = {c["name"] for c in console.context.cookies(f"{srv.base_url}/console/")}
        assert "snakebed_console" in names
        page.get_by_role("button", name="Take control").click()
        wait_until(lease, "the lease taken with the cookie")
        page.get_by_role("button", name="E-STOP").click()
        wait_until(lambda: state()["estop"], "the e-stop from the operator's page")
        page.close()
        # viser's own port, not through the proxy: refused, no page and no panel.
        out = "".join(srv.output)
        viser_port = next(int(m) for m in re.findall(r"ws://127\.0\.0\.1:(\d+)", out)
                          if int(m) != srv.port)  # fmt: skip
        page = console.context.new_page()
        assert page.goto(f"http://127.0.0.1:{viser_port}/").status == 403
        with pytest.raises(Exception, match="Timeout"):
            page.get_by_role("button", name="E-STOP").wait_for(timeout=3000)
        page.close()
    finally:
        srv.close()


def test_buttons_pressed_in_the_view_leave_audit_records(console, operator_page_frozen, tmp_path):
    """Through the served console (the path an operator's browser takes: the ``/console``
    proxy, viser, the view's command path): a read-only page's E-STOP and Take control
    are refused, the operator's Take control, E-STOP, Re-arm and a via point placed on the
    canvas are accepted, and each leaves one audit record with transport ``view``, the
    browser, the command and the outcome."""
    import json

    import httpx
    from _server import ServerProcess

    token = "view-audit-token-0123456789"
    srv = ServerProcess(service="fake", view_port=0, token=token, state_dir=str(tmp_path),
                        fake_hz=0.0)  # a still scene: the software renderer keeps up  # fmt: skip
    auth = {"Authorization": f"Bearer {token}"}

    def view_records() -> list[dict]:
        r = httpx.get(f"{srv.base_url}/api/audit", headers=auth, timeout=10)
        return [x for x in r.json()["records"] if x.get("transport") == "view"]

    def state() -> dict:
        return httpx.get(f"{srv.base_url}/api/state", timeout=10).json()

    def press(page, name: str, n_records: int) -> dict:
        page.get_by_role("button", name=name).click()
        return wait_until(lambda: (v := view_records()) and len(v) >= n_records and v[-1],
                          f"the audit record of {name!r}")  # fmt: skip

    console.context.clear_cookies()  # no operator cookie from an earlier test
    try:
        page = console.context.new_page()  # read-only: no cookie, no token typed
        page.goto(f"{srv.base_url}/console/")
        page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_S * 1000)
        refused_estop = press(page, "E-STOP", 1)
        refused_take = press(page, "Take control", 2)
        page.close()
        assert state()["estop"] is False

        page = console.context.new_page()  # the printed URL: the operator's cookie
        page.goto(f"{srv.base_url}/console/?token={token}")
        page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_S * 1000)
        take = press(page, "Take control", 3)
        estop = press(page, "E-STOP", 4)
        assert state()["estop"] is True
        rearm = press(page, "Re-arm", 5)
        assert state()["estop"] is False
        box = page.locator("canvas").first.bounding_box()  # its centre: the camera's
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        via = wait_until(lambda: (v := view_records()) and len(v) >= 6 and v[-1], "via")
        assert len(state()["via_points"]) == 1
        page.close()
    finally:
        srv.close()

    on_disk = [json.loads(x) for x in (tmp_path / "audit.jsonl").read_text().splitlines()]
    on_disk = [r for r in on_disk if r.get("transport") == "view"]
    records = [refused_estop, refused_take, take, estop, rearm, via]
    assert [(r["event"], r["command"], r.get("ok"), r.get("code")) for r in records] == [
        ("refused", "estop", None, 401),
        ("refused", "lease_acquire", None, 401),
        ("lease", "lease_acquire", True, None),
        ("estop", "estop", True, None),
        ("rearm", "rearm", True, None),
        ("command", "via_points", True, None),
    ]
    assert [r["ts"] for r in on_disk] == [r["ts"] for r in records]  # the file holds them
    assert "read-only" in refused_estop["reason"] and "token" in refused_take["reason"]
    for r in records:
        assert re.fullmatch(r"browser \d+ 127\.0\.0\.1:\d+", r["client"]), r
    reader, operator = refused_estop["client"], take["client"]
    assert refused_take["client"] == reader and reader != operator
    assert {r["client"] for r in (estop, rearm, via)} == {operator}
    assert take["lease"] and {r["lease"] for r in (rearm, via)} == {take["lease"]}
