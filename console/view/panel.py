"""The operator panel of one browser: help, alarm banner, buttons, settings, legend, plots.

Every connected browser gets its own :class:`Panel` (built on ``client.gui``), so each one
can show its own lease state: controls are disabled unless this browser holds the
operator lease; E-STOP is never disabled (it needs no lease). Buttons do not talk to the
controller themselves: they hand a typed command from :mod:`console.protocol` to the
console's ``command(client, cmd)`` (the lease check and ``service.submit`` live there), so
the panel is the same path as the API. Keys (viser's command hotkeys) go the same way.

While the e-stop or a fault is latched a banner at the top says so and why, with the one
button that clears it: "Re-arm" after an e-stop, "Reset faults and re-arm" after a fault.
"""

from __future__ import annotations

import html
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from console.protocol import (
    SETTING_BOUNDS,
    Ack,
    AddCircle,
    ClearViaPoints,
    Command,
    EStop,
    Execute,
    Home,
    LoadScenario,
    Pause,
    PlannerSettings,
    Rearm,
    ResetFaults,
    Resume,
)
from console.runtime.snapshot import Snapshot
from console.view.geometry import usage_gradient_css
from console.view.plots import LivePlots
from console.view.scene import LAYERS, SceneStyle

LAYER_LABELS = {
    "truss": "Truss",
    "reference": "Reference backbone",
    "modified": "PSM backbone",
    "coverage": "Sensor coverage",
    "us_cones": "Ultrasonic echoes",
    "ir_arcs": "IR detections",
    "obstacles": "Obstacles",
    "obstacle_map": "Obstacle map",
    "labels": "Labels",
    "via": "Via points and path",
    "poses": "End poses",
    "faults": "Fault / escalation bays",
}
CLICK_MODES = ("via point", "obstacle")

#: The on-screen help (the "How to" folder, and the overlay the H key opens).
HELP_MD = """\
**Mouse** (on the floor, with control taken)
- **click**: place a via point (or an obstacle: *Click places*), heading *Via θ*
- **drag** an obstacle or a via point: move it
- **drag the small ring** ahead of a via pin: turn the via point (its θ)
- **shift-click** a via point: remove it
- **ctrl-click**: read the coordinates only (the *cursor* line)
- drag the empty floor: pan / orbit; wheel: zoom

**Keys** (not while typing in a box)
- **space**: E-STOP (always, no control needed)
- **P** pause · **R** resume · **V** / **O**: clicks place via points / obstacles
- **H**: this help

**Then**: *Execute* runs the via points; after an E-STOP or a fault the red banner on
top has the one button that clears it.
"""


def _css(rgb) -> str:
    return "rgb({}, {}, {})".format(*(int(v) for v in rgb))


def legend_html(style: SceneStyle) -> str:
    """The colour legend: stroke usage as a gradient bar, then the scene's symbols."""
    bar = (
        f'<div style="height:12px;border-radius:3px;background:{usage_gradient_css()}"></div>'
        '<div style="display:flex;justify-content:space-between;font-size:11px">'
        "<span>0 mid-stroke</span><span>0.5</span><span>1 at a limit</span></div>"
    )
    rows = (
        (style.us_field, "sonar cone outline: what it covers"),
        (style.us_cone, "sonar cone filled to its echo range"),
        (style.ir_axis_idle, "IR axis (coverage); bright when detecting"),
        (style.ir, "IR detection arc"),
        (style.ir_push, "IR detection that PSM acts on"),
        (style.modified, "PSM backbone (solid); reference dashed grey"),
        (style.obstacle_near, "obstacle inside the safety distance"),
        (style.unseen, "obstacle no sensor can see (label: unseen)"),
        ((120, 0, 120), "obstacle map point (darker = more confident)"),
        (style.via, "via point; its ring turns it"),
        (style.target, "end-pose target"),
    )
    items = "".join(
        f'<div><span style="display:inline-block;width:10px;height:10px;margin-right:6px;'
        f'background:{_css(c)}"></span>{html.escape(t)}</div>'
        for c, t in rows
    )
    return (
        '<div class="snakebed-legend" style="font-size:12px">'
        f'<b>Leg stroke usage</b> (truss legs){bar}<div style="margin-top:6px">{items}</div>'
        "</div>"
    )


def banner_html(kind: str, reason: str) -> str:
    """The alarm banner: ``kind`` "estop" or "fault", ``reason`` plain text."""
    title, color = (
        ("E-STOP LATCHED", "#c92a2a") if kind == "estop" else ("FAULT LATCHED", "#d9480f")
    )
    body = html.escape(reason).replace("\n", "<br>")
    return (
        f'<div class="snakebed-banner" role="alert" style="background:{color};color:white;'
        'padding:8px 10px;border-radius:4px;margin:4px 0">'
        f'<div style="font-size:16px;font-weight:700">{title}</div>'
        f'<div style="font-size:12px">{body}</div></div>'
    )


def _input_range(field: str, step: float) -> dict[str, float]:
    """``min``, ``max`` and ``step`` of the number input for planner setting ``field``: the
    schema's bounds (``console.protocol.SETTING_BOUNDS``, the planner's own), an excluded end
    moved one step inside, since an input's min and max are values it allows."""
    b = SETTING_BOUNDS[field]
    low = b.low if b.low_inclusive else b.low + step
    high = b.high if b.high_inclusive else b.high - step
    return {"min": low, "max": high, "step": step}


@dataclass(frozen=True)
class PanelSpec:
    """Panel options.

    Attributes
    ----------
    plot_window : int
        Samples kept in each live plot.
    default_radius : float
        Radius of an obstacle added from the panel or by clicking (m).
    need_token : bool
        Ask for the operator token before taking control.
    style : SceneStyle
        The scene's colours, for the legend.
    """

    plot_window: int = 300
    default_radius: float = 0.1
    need_token: bool = False
    style: SceneStyle = SceneStyle()


class Panel:
    """The GUI of one browser.

    Parameters
    ----------
    client : viser.ClientHandle
    command : callable
        ``command(client, cmd) -> Ack``: lease-checked submit (the console's).
    take, release : callable
        ``take(client, token) -> str`` (empty on success, else why not) and
        ``release(client)`` for the operator lease.
    set_layer : callable
        ``set_layer(name, visible)`` of the shared scene.
    recorder : callable, optional
        ``recorder(client, action)`` starts or stops the live recording (``start`` /
        ``stop``) and returns what to show; None leaves the Recorder folder out.
    scenarios : list of str
    spec : PanelSpec
    """

    def __init__(
        self,
        client,
        *,
        command: Callable[[Any, Command], Ack],
        take: Callable[[Any, str], str],
        release: Callable[[Any], None],
        set_layer: Callable[[str, bool], None],
        scenarios: list[str],
        spec: PanelSpec | None = None,
        layers: dict[str, bool] | None = None,
        recorder: Callable[[Any, str], str] | None = None,
    ) -> None:
        self.client = client
        self.spec = spec if spec is not None else PanelSpec()
        self._command = command
        self._controls: list[Any] = []
        self._held: bool | None = None
        self._settings_seen: dict = {}
        self._lock = threading.RLock()  # update() may be called from several threads
        self._alarm: tuple[str, str] | None = None
        gui = client.gui
        sub = self._submit

        self.banner = gui.add_html("", visible=False)
        self.clear = self._ctl(gui.add_button("Re-arm", color="orange", visible=False))
        self.clear.on_click(lambda e: self._clear_alarm())
        self.status = gui.add_markdown("**connecting…**")
        self.cursor = gui.add_markdown("cursor: click the floor (ctrl-click only reads)")
        with gui.add_folder("Operator lease"):
            self.token = (
                gui.add_text("Operator token", initial_value="") if self.spec.need_token else None
            )
            self.take = gui.add_button("Take control", icon=None)
            self.release = gui.add_button("Release control", disabled=True)
        self.take.on_click(lambda e: self._take(take))
        self.release.on_click(lambda e: release(client))

        self.estop = gui.add_button("E-STOP", color="red", hint="key: space")
        self.estop.on_click(lambda e: sub(EStop()))
        with gui.add_folder("How to"):
            self.help = gui.add_markdown(HELP_MD)
        with gui.add_folder("Motion"):
            self._button("Execute", Execute, color="green")
            self._button("Pause", Pause)
            self._button("Resume", Resume)
            self._button("Clear via points", ClearViaPoints)
            self._button("Home (straight)", Home)
            self.click_mode = self._ctl(
                gui.add_dropdown("Click places", CLICK_MODES, initial_value=CLICK_MODES[0])
            )
            self.via_theta = self._ctl(
                gui.add_number("Via θ (deg)", initial_value=0.0, min=-180.0, max=180.0, step=1.0)
            )
        with gui.add_folder("Planner"):
            self.fsm = self._ctl(gui.add_checkbox("FSM", initial_value=True))
            self.psm = self._ctl(gui.add_checkbox("PSM", initial_value=True))
            self.lsrf = self._ctl(
                gui.add_dropdown("LSRF shape", ("triangle", "cosine"), initial_value="triangle")
            )
            self.fsm_gain = self._ctl(
                gui.add_number(
                    "FSM push gain", initial_value=0.05, **_input_range("fsm_push_gain", 0.01)
                )
            )
            self.psm_rate = self._ctl(
                gui.add_number(
                    "PSM push rate (m/s)",
                    initial_value=0.02,
                    **_input_range("psm_push_rate", 0.005),
                )
            )
            self.safety = self._ctl(
                gui.add_number(
                    "Safety distance (m)",
                    initial_value=0.1,
                    **_input_range("safety_distance", 0.01),
                )
            )
        for handle, field in (
            (self.fsm, "fsm"),
            (self.psm, "psm"),
            (self.lsrf, "lsrf"),
            (self.fsm_gain, "fsm_push_gain"),
            (self.psm_rate, "psm_push_rate"),
            (self.safety, "safety_distance"),
        ):
            handle.on_update(self._setting(field))
        with gui.add_folder("Display", expand_by_default=False):
            visible = layers if layers is not None else LAYERS
            for name, label in LAYER_LABELS.items():
                box = self._ctl(gui.add_checkbox(label, initial_value=visible[name]))
                box.on_update(self._layer(set_layer, name))
        with gui.add_folder("World", expand_by_default=False):
            names = tuple(scenarios) or ("(none)",)
            self.scenario = self._ctl(gui.add_dropdown("Scenario", names, initial_value=names[0]))
            load = self._ctl(gui.add_button("Load scenario"))
            load.on_click(lambda e: sub(LoadScenario(name=self.scenario.value)))
            self.ob_x = self._ctl(gui.add_number("Obstacle x (m)", initial_value=0.8, step=0.01))
            self.ob_y = self._ctl(gui.add_number("Obstacle y (m)", initial_value=2.5, step=0.01))
            self.ob_r = self._ctl(
                gui.add_number(
                    "Obstacle radius (m)", initial_value=self.spec.default_radius, min=0.01,
                    max=5.0, step=0.01,
                )
            )  # fmt: skip
            add = self._ctl(gui.add_button("Add obstacle"))
            add.on_click(
                lambda e: sub(
                    AddCircle(x=self.ob_x.value, y=self.ob_y.value, radius=self.ob_r.value)
                )
            )
        if recorder is not None:
            with gui.add_folder("Recorder", expand_by_default=False):
                self.recording = gui.add_markdown("not recording")
                for label, action in (("Start recording", "start"), ("Stop recording", "stop")):
                    button = self._ctl(gui.add_button(label))
                    button.on_click(lambda e, a=action: self._record(recorder, a))
        with gui.add_folder("Legend", expand_by_default=False):
            self.legend = gui.add_html(legend_html(self.spec.style))
        with gui.add_folder("Plots"):
            self.plots = LivePlots(gui, self.spec.plot_window, getattr(client, "atomic", None))
        self._keys(gui)
        self.set_control(False)

    # -- construction helpers -------------------------------------------------------------
    def _ctl(self, handle):
        self._controls.append(handle)
        return handle

    def _button(self, label: str, cls: type, **kw) -> None:
        b = self._ctl(self.client.gui.add_button(label, **kw))
        b.on_click(lambda e: self._submit(cls()))

    def _submit(self, cmd: Command) -> Ack:
        return self._command(self.client, cmd)

    def _keys(self, gui) -> None:
        """Hotkeys (viser's command palette): each one is the same path as its button."""
        add = getattr(gui, "add_command", None)
        if add is None:
            return

        def mode(value: str):
            def go(event) -> None:
                if not self.click_mode.disabled:
                    self.click_mode.value = value

            return go

        for label, key, action in (
            ("E-STOP", "space", lambda e: self._submit(EStop())),
            ("Pause", "P", lambda e: self._submit(Pause())),
            ("Resume", "R", lambda e: self._submit(Resume())),
            ("Clicks place via points", "V", mode("via point")),
            ("Clicks place obstacles", "O", mode("obstacle")),
            ("Help", "H", lambda e: self.show_help()),
        ):
            add(label, hotkey=key).on_trigger(action)

    def show_help(self) -> None:
        """The help as an overlay (the H key), closed by its button."""
        gui = self.client.gui
        with gui.add_modal("How to use the console") as modal:
            gui.add_markdown(HELP_MD)
            gui.add_button("Close").on_click(lambda e: modal.close())

    def _clear_alarm(self) -> None:
        """The banner's button: reset the faults first if any, then re-arm."""
        alarm = self._alarm
        if alarm is not None and alarm[0] == "fault":
            if not self._submit(ResetFaults()).ok:
                return
        self._submit(Rearm())

    def set_cursor(self, xy: tuple[float, float] | None, what: str = "") -> None:
        """Show the plane point under the last click or drag (m)."""
        if xy is None:
            return
        extra = f" · {what}" if what else ""
        self.cursor.content = f"cursor **x = {xy[0]:+.3f} m, y = {xy[1]:+.3f} m**{extra}"

    def _take(self, take) -> None:
        why = take(self.client, self.token.value if self.token is not None else "")
        if why:
            self.client.add_notification(
                "Control refused", why, color="yellow", auto_close_seconds=8.0
            )

    def _record(self, recorder, action: str) -> None:
        """Start or stop the live recording; the panel says what happened."""
        self.recording.content = recorder(self.client, action)

    def _setting(self, field: str):
        def on_update(event) -> None:
            if event.client is None:  # set by the panel itself from a snapshot
                return
            value = event.target.value
            if isinstance(value, float) and not math.isfinite(value):
                return
            self._submit(PlannerSettings(**{field: value}))

        return on_update

    def _layer(self, set_layer, name: str):
        def on_update(event) -> None:
            if event.client is not None:
                set_layer(name, bool(event.target.value))

        return on_update

    # -- updates from the console -------------------------------------------------------
    def set_control(self, held: bool) -> None:
        """Enable the controls iff this browser holds the operator lease."""
        if held == self._held:
            return
        self._held = held
        for h in self._controls:
            h.disabled = not held
        self.take.disabled = held
        self.release.disabled = not held

    def update(
        self, snap: Snapshot, lease_text: str, *, plots: bool, estop_reason: str = ""
    ) -> None:
        """Refresh banner, status, settings and (when ``plots``) the live plots from ``snap``.

        ``estop_reason`` says what the console knows about the latched e-stop (who, when).
        Safe to call from several threads at once.
        """
        with self._lock:
            self._update(snap, lease_text, plots, estop_reason)

    def _update(self, snap: Snapshot, lease_text: str, plots: bool, estop_reason: str) -> None:
        self._set_alarm(snap, estop_reason)
        mode = "**E-STOP LATCHED**" if snap.estop else f"mode **{snap.mode}**"
        faults = ", ".join(f"{f.name} ({f.source})" for f in snap.faults) or "none"
        err = float(np.hypot(snap.end_error[0], snap.end_error[1]))
        clear = snap.min_clearance
        clear_txt = f"{100 * clear:.1f} cm" if math.isfinite(clear) else "—"
        self.status.content = (
            f"{mode} · t = {snap.t:.1f} s · {lease_text}  \n"
            f"via {snap.via_index}/{snap.via_points.shape[0]} · |e| = {1000 * err:.1f} mm · "
            f"clearance {clear_txt}  \nfaults: {faults}"
        )
        self._sync_settings(snap.settings)
        self.plots.update(snap, draw=plots)

    def _set_alarm(self, snap: Snapshot, estop_reason: str) -> None:
        """Show, change or hide the banner and its one clearing button."""
        if snap.faults:
            lines = [
                f"{f.name} ({f.source}) at t = {f.t:.2f} s: {f.message}"
                + (f" [bays {', '.join(map(str, f.bays))}]" if f.bays else "")
                for f in snap.faults
            ]
            if snap.estop:
                lines.append("The e-stop is latched too. " + estop_reason)
            alarm = ("fault", "\n".join(lines) + "\nThe arm holds its legs.")
        elif snap.estop:
            alarm = ("estop", (estop_reason or "The e-stop is latched.") + "\nThe arm holds.")
        else:
            alarm = None
        if alarm == self._alarm:
            return
        self._alarm = alarm
        if alarm is None:
            self.banner.visible = False
            self.clear.visible = False
            return
        self.banner.content = banner_html(*alarm)
        self.banner.visible = True
        self.clear.label = "Reset faults and re-arm" if alarm[0] == "fault" else "Re-arm"
        self.clear.visible = True

    def _sync_settings(self, settings: dict) -> None:
        for handle, field in (
            (self.fsm, "fsm"),
            (self.psm, "psm"),
            (self.lsrf, "lsrf"),
            (self.fsm_gain, "fsm_push_gain"),
            (self.psm_rate, "psm_push_rate"),
            (self.safety, "safety_distance"),
        ):
            if field in settings and self._settings_seen.get(field) != settings[field]:
                self._settings_seen[field] = settings[field]
                handle.value = settings[field]

    def notify(self, title: str, body: str, color: str) -> None:
        self.client.add_notification(title, body, color=color, auto_close_seconds=10.0)
