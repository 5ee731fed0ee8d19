"""``ConsoleView``: the browser operator console, a viser server over one ControlService.

The view is a client of the service like any transport: it reads snapshots and submits
typed commands from :mod:`console.protocol`. A redraw thread draws the newest snapshot at
the stream rate (only what changed is sent). Each browser gets its own panel; the console
as a whole holds at most the one operator lease of the shared
:class:`~console.control.lease.LeaseManager` (pass the API's, ``app.state.console.lease``, so
REST, websocket, line socket and browser all compete for the same lease). A browser
takes it with "Take control"; while it is connected the redraw thread heartbeats it;
closing the tab or "Release control" gives it back. Without the lease a browser only
watches: its controls are disabled and any command it still sends is refused here —
except E-STOP, which never needs the lease.

Mouse: a click on the plane places a via point (or an obstacle, per the panel's "Click
places"); obstacles are dragged to move them (``MoveObstacle``); via points are dragged
(``MoveViaPoint``), turned by dragging the ring ahead of the pin (``MoveViaPoint`` with the
new θ) or shift-clicked to remove them (``RemoveViaPoint``); a ctrl-click only reads the
coordinates. Every click and drag shows its plane point in the panel's cursor line (viser
reports the pointer on clicks and drags, not on hover). The grid is labelled in metres.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import secrets
import statistics
import sys
import threading
import time
from collections import deque
from typing import Any, TextIO

from console.control.lease import LeaseError, LeaseManager
from console.control.submit import submit_wire
from console.protocol import (
    Ack,
    AddCircle,
    AddViaPoints,
    Command,
    EStop,
    MoveObstacle,
    MoveViaPoint,
    RemoveViaPoint,
    ViaPoint,
)
from console.runtime.service import ControlService
from console.runtime.snapshot import Snapshot
from console.view import handshake
from console.view.geometry import plane_hit
from console.view.panel import Panel, PanelSpec
from console.view.scene import SceneStyle, SceneView

#: Drag updates of an obstacle are sent at most this often (Hz); the end is always sent.
DRAG_SEND_HZ = 10.0
#: Scene updates per second summed over all browsers (viser encodes each update once per
#: browser): with more browsers than ``VIEW_BUDGET_HZ / rate_hz`` the redraw rate falls to
#: share it, so a crowd of viewers cannot take the server's CPU from the operator.
VIEW_BUDGET_HZ = 300.0
#: Panel (status text and plots) updates per second summed over all browsers.
PANEL_BUDGET_HZ = 50.0
#: The shared rates never fall below this (Hz).
MIN_SHARED_HZ = 0.5


def shared_rate(rate_hz: float, budget_hz: float, n_browsers: int) -> float:
    """The rate (Hz) each of ``n_browsers`` gets: ``rate_hz`` while ``budget_hz`` covers
    them all, else an equal share of it, never below ``MIN_SHARED_HZ`` (or ``rate_hz``)."""
    if n_browsers <= 0:
        return rate_hz
    return min(rate_hz, max(budget_hz / n_browsers, MIN_SHARED_HZ))


#: The floor grid: centre (m), size (m), and the spacing of its metre labels (m).
GRID_CENTER = (0.0, 2.5)
GRID_SIZE = 8.0
SCALE_X = (-3.0, 3.0)
SCALE_Y = (-0.5, 6.0)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ConsoleView:
    """The viser console: a scene, one panel per browser, a redraw thread.

    Parameters
    ----------
    service : ControlService
    host, port : str, int
        Bind address of viser's own HTTP/websocket server (loopback by default; port 0
        picks a free one). A non-loopback host needs ``token``.
    rate_hz : float
        Redraw rate (the stream rate), > 0.
    lease : LeaseManager, optional
        The shared operator lease; default a private one with ``lease_timeout_s``.
    lease_timeout_s : float
        Timeout of the private lease (s).
    token : str, optional
        Operator token a browser must type to take control (None: no token, loopback).
    status_hz : float
        Rate of status text and plot updates (≤ ``rate_hz``).
    style : SceneStyle, optional
    panel : PanelSpec, optional
    api_url : str, optional
        Shown in the panel (where the REST API and the landing page are).
    out : text stream, optional
        Where :meth:`start` prints the URL (stdout).
    view_budget_hz, panel_budget_hz : float
        Scene and panel updates per second summed over all browsers (> 0): the redraw
        and status rates are shared out when many browsers watch (:func:`shared_rate`).
        A browser whose connection is slow gets fewer updates on top of that: viser
        coalesces what it has not been sent yet to the newest of each.
    proxy_secret : str, optional
        Behind the API's ``/console`` proxy: the per-launch secret the proxy sends; viser's
        handshake refuses every request without it (:mod:`console.view.handshake`).
    audit : console.api.audit.Audit, optional
        Where the browsers' commands, refusals and lease changes are recorded (transport
        ``view``, client ``browser <id> <address>``); None records nothing.
    """

    def __init__(
        self,
        service: ControlService,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate_hz: float = 30.0,
        lease: LeaseManager | None = None,
        lease_timeout_s: float = 1.0,
        token: str | None = None,
        status_hz: float = 5.0,
        style: SceneStyle | None = None,
        panel: PanelSpec | None = None,
        api_url: str | None = None,
        out: TextIO | None = None,
        proxy_secret: str | None = None,
        view_budget_hz: float = VIEW_BUDGET_HZ,
        panel_budget_hz: float = PANEL_BUDGET_HZ,
        audit=None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"Expected `rate_hz` > 0, got {rate_hz!r}")
        if not (math.isfinite(status_hz) and 0.0 < status_hz <= rate_hz):
            raise ValueError(f"Expected 0 < `status_hz` <= rate_hz = {rate_hz}, got {status_hz!r}")
        for name, v in (("view_budget_hz", view_budget_hz), ("panel_budget_hz", panel_budget_hz)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Expected `{name}` > 0, got {v!r}")
        self.view_budget_hz, self.panel_budget_hz = float(view_budget_hz), float(panel_budget_hz)
        if not _is_loopback(host) and not token:
            raise ValueError(
                f"refusing to bind the console on non-loopback host {host!r} without a token"
            )
        self.service = service
        self.host, self._want_port = host, int(port)
        self.rate_hz, self.status_hz = float(rate_hz), float(status_hz)
        self.lease = lease if lease is not None else LeaseManager(lease_timeout_s)
        self.token = token
        self.style = style if style is not None else SceneStyle()
        self.panel_spec = panel if panel is not None else PanelSpec(need_token=bool(token))
        self.api_url = api_url
        self.proxy_secret = proxy_secret
        self.audit = audit
        #: Each browser's address (behind the proxy: the browser's, as the proxy saw it).
        self._peers: dict[int, str] = {}
        #: Browsers that proved the operator token (the proxy's cookie, or typed it);
        #: only they may press any button, E-STOP included.
        self._operators: set[int] = set()
        self.out = out if out is not None else sys.stdout
        self.server: Any = None
        self.scene: SceneView | None = None
        self._panels: dict[int, Panel] = {}
        self._grant: tuple[int, str] | None = None  # (client id, lease id)
        self._lock = threading.RLock()  # panels and grant
        self._draw = threading.RLock()  # scene and panel updates
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last: Snapshot | None = None
        self._seen_faults: set[tuple] = set()
        self._seen_escalations: set[tuple] = set()
        self._drag_sent: dict[str, float] = {}
        #: Who pressed the e-stop the console last sent, and what the banner says about
        #: the e-stop latched now (set on the redraw that first sees it).
        self._estop_by: str | None = None
        self._estop_reason = ""
        self._was_estopped = False
        self._next_status = 0.0
        #: Server time of recent whole-scene updates (s): wall clock, CPU time of the
        #: redraw thread, and the updates' monotonic stamps (guarded by ``_stats_lock``).
        self.update_times: deque[float] = deque(maxlen=2000)
        self.update_cpu_times: deque[float] = deque(maxlen=2000)
        self.update_stamps: deque[float] = deque(maxlen=2000)
        self._stats_lock = threading.Lock()

    # -- life cycle -----------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.get_port() if self.server is not None else self._want_port

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/"

    def start(self) -> str:
        """Start viser and the redraw thread (idempotent); prints and returns the URL."""
        import viser

        with self._lock:
            if self.server is not None:
                return self.url
            server = viser.ViserServer(host=self.host, port=self._want_port, verbose=False)
            try:  # before anything is drawn: a refused request gets no byte of the scene
                handshake.install(server, self._admit)
            except Exception:
                server.stop()
                raise
            server.gui.configure_theme(
                control_width="medium", show_logo=False, show_share_button=False
            )
            server.gui.main_panel.dock_right()
            server.scene.set_up_direction("+y")
            self._place_camera(server)
            server.scene.add_grid(
                "/grid", width=GRID_SIZE, height=GRID_SIZE, plane="xy",
                position=(*GRID_CENTER, -0.01), cell_size=0.5, section_size=1.0,
            )  # fmt: skip
            self.server = server
            self.scene = SceneView(
                server.scene, self.style, on_obstacle_drag=self._obstacle_drag,
                on_via_drag=self._via_drag, on_via_click=self._via_click,
                on_via_turn=self._via_turn, atomic=server.atomic,
            )  # fmt: skip
            self.scene.add_scale((SCALE_X[0] - 0.5, SCALE_X[1]), SCALE_Y, 1.0)
            server.scene.on_click()(self._plane_click)
            server.scene.on_click(modifier="cmd/ctrl")(self._read_click)
            server.on_client_connect(self._connect)
            server.on_client_disconnect(self._disconnect)
            self._stop.clear()
            self.redraw()
            self._thread = threading.Thread(target=self._run, name="console-view", daemon=True)
            self._thread.start()
        print(f"operator console (viser) {self.url}", file=self.out, flush=True)
        return self.url

    def stop(self) -> None:
        """Stop the redraw thread, release the lease and stop viser (idempotent)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        with self._lock:
            if self._grant is not None:
                self.lease.release(self._grant[1])
                self._grant = None
            server, self.server = self.server, None
        if server is not None:
            server.stop()

    def _place_camera(self, server) -> None:
        fov = math.radians(40.0)
        cam = server.initial_camera
        cam.fov = fov
        cam.look_at = (0.0, 2.45, 0.0)
        cam.up = (0.0, 1.0, 0.0)
        cam.position = (0.0, 2.45, 3.3 / math.tan(fov / 2.0))

    # -- redraw ---------------------------------------------------------------------------
    def redraw(self, *, force_status: bool = False) -> bool:
        """Draw the newest snapshot now; False if nothing new. Called by the redraw thread."""
        with self._draw:
            return self._redraw(force_status)

    def _redraw(self, force_status: bool) -> bool:
        snap = self.service.snapshot()
        assert self.scene is not None
        now = time.monotonic()
        new = snap is not self._last
        if new or self.scene.dirty:
            t0, c0 = time.perf_counter(), time.thread_time()
            self.scene.update(snap)
            c1, t1 = time.thread_time(), time.perf_counter()
            with self._stats_lock:
                self.update_times.append(t1 - t0)
                self.update_cpu_times.append(c1 - c0)
                self.update_stamps.append(now)
            self._last = snap
            self._notify(snap)
            self._track_estop(snap)
        self._heartbeat()
        if force_status or now >= self._next_status:
            n = len(self._panels)
            self._next_status = now + 1.0 / shared_rate(self.status_hz, self.panel_budget_hz, n)
            self._refresh_panels(snap, plots=new)
        return new

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                if self._watched():
                    self.redraw()
            except Exception as exc:  # keep drawing; a bad frame must not kill the view
                print(f"console view: redraw failed: {exc!r}", file=sys.stderr)
            period = 1.0 / self.redraw_hz()
            next_t = max(next_t + period, time.monotonic())
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def redraw_hz(self) -> float:
        """The redraw rate now: ``rate_hz``, shared out over many browsers."""
        server = self.server
        n = len(server.get_clients()) if server is not None else 0
        return shared_rate(self.rate_hz, self.view_budget_hz, n)

    def _watched(self) -> bool:
        """Some browser is connected: with none, nothing is drawn (an idle console pays
        nothing for the view; a browser that connects gets the scene at the next redraw)."""
        server = self.server
        return server is not None and bool(server.get_clients())

    def stats(self, since: float | None = None) -> dict:
        """Median server time per scene update (ms) and the achieved update rate (Hz).

        ``update_ms_median`` is wall clock, ``update_cpu_ms_median`` the redraw thread's
        CPU time (what the update itself costs when other processes share the cores).
        ``since`` (a ``time.monotonic()`` value) keeps only the updates from then on.
        """
        with self._stats_lock:
            cols = (self.update_stamps, self.update_times, self.update_cpu_times)
            rows = list(zip(*cols, strict=True))
        if since is not None:
            rows = [r for r in rows if r[0] >= since]
        stamps = [r[0] for r in rows]
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0

        def med(col: int) -> float:
            return 1000.0 * statistics.median(r[col] for r in rows) if rows else float("nan")

        return {
            "update_ms_median": med(1),
            "update_cpu_ms_median": med(2),
            "updates": len(rows),
            "rate_hz": rate,
        }

    def _refresh_panels(self, snap: Snapshot, *, plots: bool) -> None:
        with self._draw:
            self._refresh_panels_locked(snap, plots)

    def _refresh_control(self) -> None:
        with self._lock:
            panels = list(self._panels.items())
            holder = self._grant[0] if self._grant is not None else None
        with self._draw:
            for cid, panel in panels:
                panel.set_control(holder == cid)

    def _refresh_panels_locked(self, snap: Snapshot, plots: bool) -> None:
        with self._lock:
            panels = list(self._panels.items())
            holder = self._grant[0] if self._grant is not None else None
        status = self.lease.status()
        for cid, panel in panels:
            if not self.is_operator(cid):
                text = "read-only: type the operator token above and press Take control"
            elif holder == cid:
                text = "**you have control**"
            elif status.held:
                text = f"watching (control: {status.owner})"
            else:
                text = "watching (nobody has control)"
            try:
                panel.set_control(holder == cid)
                panel.update(snap, text, plots=plots, estop_reason=self._estop_reason)
            except Exception as exc:  # a closing browser; its panel goes on disconnect
                print(f"console view: panel {cid} update failed: {exc!r}", file=sys.stderr)

    def _track_estop(self, snap: Snapshot) -> None:
        """Note when (and, if it came from a browser here, by whom) the e-stop latched."""
        if snap.estop and not self._was_estopped:
            by = self._estop_by or "the API, the line socket or another client"
            self._estop_reason = f"E-stop #{snap.estops} latched at t = {snap.t:.2f} s by {by}."
            self._estop_by = None
        elif not snap.estop:
            self._estop_reason = ""
        self._was_estopped = snap.estop

    def _notify(self, snap: Snapshot) -> None:
        fresh = []
        for f in snap.faults:
            key = (f.name, f.source, f.t)
            if key not in self._seen_faults:
                self._seen_faults.add(key)
                bays = f" (bays {', '.join(map(str, f.bays))})" if f.bays else ""
                fresh.append((f"Fault: {f.name}", f"{f.source}: {f.message}{bays}", "red"))
        for e in snap.escalations:
            key = (e.sensor_ids, e.bays, e.t)
            if key not in self._seen_escalations:
                self._seen_escalations.add(key)
                body = f"sensors {list(e.sensor_ids)}, bays {list(e.bays)}: {e.reason}"
                fresh.append(("PSM escalated to FSM", body, "orange"))
        if not fresh:
            return
        with self._lock:
            panels = list(self._panels.values())
        for title, body, color in fresh:
            for p in panels:
                p.notify(title, body, color)

    # -- lease ----------------------------------------------------------------------------
    def holds_lease(self, client_id: int) -> bool:
        """Whether browser ``client_id`` holds the live operator lease (a heartbeat too)."""
        with self._lock:
            grant = self._grant
        if grant is None or grant[0] != client_id:
            return False
        try:
            self.lease.check(grant[1])
        except LeaseError:
            with self._lock:
                if self._grant == grant:
                    self._grant = None
            return False
        return True

    def take_control(self, client, token: str = "") -> str:
        """Acquire the lease for ``client``; returns "" on success, else the reason."""
        refusal = self._take_control(client, token)
        if refusal is not None:
            self._audit_refused(client, *refusal, "lease_acquire")
            return refusal[2]
        self._audit_lease(client, "lease_acquire")
        return ""

    def _take_control(self, client, token: str) -> tuple[int, str, str] | None:
        """None once ``client`` holds the lease, else (code, error, reason) as the sockets
        would answer."""
        cid = client.client_id
        if not self.is_operator(cid):
            if not (self.token and secrets.compare_digest(token.encode(), self.token.encode())):
                why = "wrong operator token" if token else "enter the operator token first"
                return 401, "unauthorized", why
            with self._lock:
                self._operators.add(cid)
        with self._lock:
            grant = self._grant
            if grant is not None and grant[0] != cid and self.holds_lease(grant[0]):
                why = f"the operator lease is held by another browser (browser {grant[0]})"
                return 409, "lease_busy", why
            mine = grant[1] if grant is not None and grant[0] == cid else None
            try:
                grant = self.lease.acquire(f"browser {cid}", mine)
            except LeaseError as exc:
                return 409, exc.reason, exc.message
            self._grant = (cid, grant.lease_id)
        self._refresh_control()
        return None

    def release_control(self, client) -> None:
        with self._lock:
            grant = self._grant
            if grant is None or grant[0] != client.client_id:
                return
            self.lease.release(grant[1])
            self._grant = None
        self._audit_lease(client, "lease_release", grant[1])
        self._refresh_control()

    # -- audit ----------------------------------------------------------------------------
    def client_label(self, client) -> str:
        """How the audit trail names browser ``client``: ``browser <id> <address>``."""
        if client is None:
            return "browser ?"
        with self._lock:
            peer = self._peers.get(client.client_id, "?")
        return f"browser {client.client_id} {peer}"

    def _lease_of(self, client) -> str | None:
        with self._lock:
            grant = self._grant
        if grant is None or client is None or grant[0] != client.client_id:
            return None
        return grant[1]

    def _audit_refused(self, client, code: int, error: str, reason: str, command: str) -> None:
        if self.audit is not None:
            self.audit.refused("view", self.client_label(client), code, error, reason, command)

    def _audit_lease(self, client, command: str, lease: str | None = None) -> None:
        if self.audit is not None:
            lease = lease if lease is not None else self._lease_of(client)
            self.audit.log("lease", transport="view", client=self.client_label(client),
                           command=command, ok=True,
                           lease=lease[:12] if lease else None)  # fmt: skip

    def _heartbeat(self) -> None:
        with self._lock:
            grant = self._grant
        if grant is not None and not self.holds_lease(grant[0]):
            with self._lock:
                panel = self._panels.get(grant[0])
            if panel is not None:
                panel.notify("Control lost", "the operator lease went stale", "yellow")

    # -- commands -------------------------------------------------------------------------
    def command(self, client, cmd: Command) -> Ack:
        """Submit ``cmd`` for browser ``client``: needs the lease unless it is E-STOP."""
        t = self.service.snapshot().t
        if client is None:
            return Ack(command=cmd.type, ok=False, t=t, message="no browser")
        if not self.is_operator(client.client_id):
            ack = Ack(
                command=cmd.type, ok=False, t=t,
                message="this browser is read-only: enter the operator token (or open the "
                "console URL printed at start-up, which carries it)",
            )  # fmt: skip
            self._audit_refused(client, 401, "unauthorized", ack.message, cmd.type)
        elif not isinstance(cmd, EStop) and not self.holds_lease(client.client_id):
            ack = Ack(
                command=cmd.type, ok=False, t=t,
                message="this browser does not hold the operator lease: take control first",
            )  # fmt: skip
            self._audit_refused(client, 409, "no_lease", ack.message, cmd.type)
        else:
            if isinstance(cmd, EStop):
                self._estop_by = f"browser {client.client_id}"
            ack = submit_wire(self.service, cmd)
            if self.audit is not None:  # durable before the browser sees the outcome
                self.audit.command(cmd.type, ack, transport="view",
                                   client=self.client_label(client),
                                   lease=self._lease_of(client))  # fmt: skip
        if not ack.ok:
            try:
                client.add_notification(
                    f"{cmd.type} refused", ack.message, color="yellow", auto_close_seconds=6.0
                )
            except Exception:  # the browser went away
                pass
        return ack

    def _cursor(self, client_id: int, xy, what: str = "") -> None:
        panel = self._panels.get(client_id)
        if panel is not None and xy is not None:
            try:
                panel.set_cursor(xy, what)
            except Exception:  # a closing browser
                pass

    def _read_click(self, event) -> None:
        """A ctrl-click: show the coordinates, change nothing."""
        self._cursor(event.client_id, plane_hit(event.ray_origin, event.ray_direction, 0.0))

    def _plane_click(self, event) -> None:
        xy = plane_hit(event.ray_origin, event.ray_direction, 0.0)
        assert self.scene is not None
        self._cursor(event.client_id, xy)
        if xy is None or self.scene.hit(xy) is not None:
            return
        panel = self._panels.get(event.client_id)
        mode = panel.click_mode.value if panel is not None else "via point"
        x, y = (max(-49.0, min(49.0, v)) for v in xy)
        if mode == "obstacle":
            radius = panel.ob_r.value if panel is not None else self.panel_spec.default_radius
            self.command(event.client, AddCircle(x=x, y=y, radius=radius))
            return
        theta = math.radians(panel.via_theta.value) if panel is not None else 0.0
        snap = self.service.snapshot()
        ack = self.command(event.client, AddViaPoints(points=[ViaPoint(x=x, y=y, theta=theta)]))
        if ack.ok:
            self.scene.add_pending_via(snap.cycle, x, y, theta)
            self.redraw()

    def _obstacle_drag(self, client, obstacle_id: str, xy, phase: str) -> None:
        if client is not None:
            self._cursor(client.client_id, xy, obstacle_id)
        now = time.monotonic()
        if phase == "update" and now - self._drag_sent.get(obstacle_id, 0.0) < 1.0 / DRAG_SEND_HZ:
            return
        self._drag_sent[obstacle_id] = now
        x, y = (max(-49.0, min(49.0, v)) for v in xy)
        self.command(client, MoveObstacle(obstacle_id=obstacle_id, x=x, y=y))

    def _via_drag(self, client, index: int, xy, phase: str) -> None:
        if client is not None:
            self._cursor(client.client_id, xy, f"via point {index}")
        if phase != "end":
            return
        snap = self.service.snapshot()
        theta = float(snap.via_points[index, 2]) if index < snap.via_points.shape[0] else 0.0
        x, y = (max(-49.0, min(49.0, v)) for v in xy)
        self.command(client, MoveViaPoint(index=index, point=ViaPoint(x=x, y=y, theta=theta)))

    def _via_turn(self, client, index: int, theta: float, phase: str) -> None:
        """The orientation handle of via point ``index`` was dragged to heading ``theta``."""
        if client is not None:
            panel = self._panels.get(client.client_id)
            if panel is not None:
                panel.cursor.content = (
                    f"via point {index}: θ = **{math.degrees(theta):+.1f}°** (drag the ring)"
                )
        if phase != "end":
            return
        snap = self.service.snapshot()
        if index >= snap.via_points.shape[0]:
            return
        x, y = (float(v) for v in snap.via_points[index, :2])
        self.command(client, MoveViaPoint(index=index, point=ViaPoint(x=x, y=y, theta=theta)))

    def _via_click(self, client, index: int, modifier) -> None:
        self.command(client, RemoveViaPoint(index=index))

    def record(self, client, action: str) -> str:
        """Start or stop the live recording for browser ``client`` (the lease holder
        only); returns the line the panel shows."""
        from console.control.recorder import RecorderRefused, recorder_request

        if client is None or not self.holds_lease(client.client_id):
            return "take control first: recording needs the operator lease"
        try:
            reply = recorder_request(self.service, action)
        except RecorderRefused as exc:
            return f"refused: {exc.message}"
        if reply.get("active"):
            return f"recording to `{reply.get('file')}`"
        return f"stopped: `{reply.get('file')}`, {reply.get('frames', 0)} frames"

    # -- browsers -------------------------------------------------------------------------
    def is_operator(self, client_id: int) -> bool:
        """Whether browser ``client_id`` proved the operator token (always, without one)."""
        if not self.token:
            return True
        with self._lock:
            return client_id in self._operators

    def _admit(self, headers) -> str | None:
        """Viser's handshake check (:mod:`console.view.handshake`): None lets a request
        through, else the reason it is refused. Behind the API's proxy (``proxy_secret``)
        only requests carrying the proxy's secret pass; a stand-alone view applies the
        API's Origin rule and, on a loopback bind, its Host rule."""
        from console.api.hostcheck import host_allowed
        from console.api.security import origin_allowed

        if self.proxy_secret is not None:
            given = headers.get(handshake.PROXY_HEADER, "")
            if not secrets.compare_digest(given.encode(), self.proxy_secret.encode()):
                return "refused: the browser console is served behind the API, at /console/"
            return None
        host = headers.get("Host")
        if _is_loopback(self.host) and not host_allowed(host):
            return f"refused: Host {str(host)[:100]!r} is not a loopback name"
        if not origin_allowed(headers.get("Origin"), host, []):
            return "refused: foreign Origin"
        return None

    def _handshake(self, client) -> tuple[bool, bool, str]:
        """(admitted, operator, address) of a new browser, from its handshake's headers.

        Viser's handshake already refused what :meth:`_admit` refuses; this checks again
        (a connection is never served on a guess). Behind the proxy the proxy says
        whether the browser had the operator cookie, and its address."""
        try:
            conn = self.server._websock_server._live_connections[client.client_id]
            headers = conn.request.headers
        except (AttributeError, KeyError):
            return False, False, "?"
        if self._admit(headers) is not None:
            return False, False, "?"
        if self.proxy_secret is not None:
            operator = headers.get(handshake.OPERATOR_HEADER) == "1"
            return True, operator, headers.get(handshake.CLIENT_HEADER, "?")[:64]
        peer = conn.remote_address
        return True, False, f"{peer[0]}:{peer[1]}" if peer else "?"

    def _refuse(self, client) -> None:
        import asyncio

        try:
            conn = self.server._websock_server._live_connections[client.client_id]
            asyncio.run_coroutine_threadsafe(
                conn.close(1008, "refused: foreign origin or not through the console proxy"),
                self.server._event_loop,
            )
        except Exception:  # gone already
            pass

    def _connect(self, client) -> None:
        assert self.scene is not None
        admitted, operator, peer = self._handshake(client)
        if not admitted:
            self._refuse(client)
            return
        with self._lock:
            self._peers[client.client_id] = peer
            if operator:
                self._operators.add(client.client_id)
        spec = self.panel_spec
        if self.token:
            spec = dataclasses.replace(spec, need_token=not self.is_operator(client.client_id))
        panel = Panel(
            client,
            command=self.command,
            take=self.take_control,
            release=self.release_control,
            set_layer=self.scene.set_layer,
            scenarios=self.service.scenario_names(),
            spec=dataclasses.replace(spec, style=self.style),
            layers=self.scene.visible,
            recorder=self.record,
        )
        if self.api_url:
            client.gui.add_markdown(
                f"[API docs]({self.api_url.rstrip('/')}/docs) · [home]({self.api_url})"
            )
        with self._lock:
            self._panels[client.client_id] = panel
        self._refresh_panels(self.service.snapshot(), plots=False)

    def _disconnect(self, client) -> None:
        with self._lock:
            self._panels.pop(client.client_id, None)
            self._operators.discard(client.client_id)
            self._peers.pop(client.client_id, None)
            grant = self._grant
            if grant is not None and grant[0] == client.client_id:
                self.lease.release(grant[1])
                self._grant = None
