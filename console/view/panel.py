"""The operator panel of one browser: buttons, planner settings, display, world, plots.

Every connected browser gets its own :class:`Panel` (built on ``client.gui``), so each one
can show its own lease state: controls are disabled unless this browser holds the
operator lease; E-STOP is never disabled (it needs no lease). Buttons do not talk to the
controller themselves: they hand a typed command from :mod:`console.protocol` to the
console's ``command(client, cmd)`` (the lease check and ``service.submit`` live there), so
the panel is the same path as the API.
"""

from __future__ import annotations

import math
from collections import deque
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
from console.view.scene import LAYERS

LAYER_LABELS = {
    "truss": "Truss",
    "reference": "Reference backbone",
    "modified": "PSM backbone",
    "us_cones": "Ultrasonic cones",
    "us_fields": "Ultrasonic fields",
    "ir_arcs": "IR detections",
    "obstacles": "Obstacles",
    "labels": "Labels",
    "via": "Via points and path",
    "poses": "End poses",
    "faults": "Fault / escalation bays",
}
CLICK_MODES = ("via point", "obstacle")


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
    """

    plot_window: int = 300
    default_radius: float = 0.1
    need_token: bool = False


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
        gui = client.gui
        sub = self._submit

        self.status = gui.add_markdown("**connecting…**")
        with gui.add_folder("Operator lease"):
            self.token = (
                gui.add_text("Operator token", initial_value="") if self.spec.need_token else None
            )
            self.take = gui.add_button("Take control", icon=None)
            self.release = gui.add_button("Release control", disabled=True)
        self.take.on_click(lambda e: self._take(take))
        self.release.on_click(lambda e: release(client))

        self.estop = gui.add_button("E-STOP", color="red")
        self.estop.on_click(lambda e: sub(EStop()))
        with gui.add_folder("Motion"):
            self._button("Execute", Execute, color="green")
            self._button("Pause", Pause)
            self._button("Resume", Resume)
            self._button("Clear via points", ClearViaPoints)
            self._button("Home (straight)", Home)
            self._button("Re-arm", Rearm, color="orange")
            self._button("Reset faults", ResetFaults)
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
                    initial_value=0.3,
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
        with gui.add_folder("Plots"):
            n = self.spec.plot_window
            self._t: deque[float] = deque(maxlen=n)
            self._cols: dict[str, deque[float]] = {
                k: deque(maxlen=n) for k in ("e_xy", "e_th", "clear", "servo", "fast", "slow")
            }
            empty = (np.zeros(1), np.zeros(1))
            self.plot_error = gui.add_uplot(
                (*empty, np.zeros(1)),
                (
                    {"label": "t (s)"},
                    {"label": "|e xy| (mm)", "stroke": "#d62728", "width": 2},
                    {"label": "|e θ| (mrad)", "stroke": "#1f77b4", "width": 2},
                ),
                title="End-effector error",
                aspect=2.0,
            )
            self.plot_clear = gui.add_uplot(
                empty,
                ({"label": "t (s)"}, {"label": "min clearance (cm)", "stroke": "#2ca02c"}),
                title="Minimum clearance",
                aspect=2.0,
            )
            self.plot_rates = gui.add_uplot(
                (*empty, np.zeros(1), np.zeros(1)),
                (
                    {"label": "t (s)"},
                    {"label": "servo (Hz)", "stroke": "#9467bd"},
                    {"label": "fast (Hz)", "stroke": "#ff7f0e"},
                    {"label": "slow (Hz)", "stroke": "#17becf"},
                ),
                title="Loop rates",
                aspect=2.0,
            )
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

    def update(self, snap: Snapshot, lease_text: str, *, plots: bool) -> None:
        """Refresh status, settings and (when ``plots``) the live plots from ``snap``."""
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
        self._t.append(snap.t)
        c = self._cols
        c["e_xy"].append(1000.0 * err)
        c["e_th"].append(1000.0 * abs(float(snap.end_error[2])))
        c["clear"].append(100.0 * clear if math.isfinite(clear) else float("nan"))
        rates = {lt.name: lt.rate_hz for lt in snap.timing}
        for k in ("servo", "fast", "slow"):
            c[k].append(float(rates.get(k, float("nan"))))
        if plots and len(self._t) > 1:
            t = np.asarray(self._t)
            self.plot_error.data = (t, np.asarray(c["e_xy"]), np.asarray(c["e_th"]))
            self.plot_clear.data = (t, np.asarray(c["clear"]))
            self.plot_rates.data = (
                t, np.asarray(c["servo"]), np.asarray(c["fast"]), np.asarray(c["slow"])
            )  # fmt: skip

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
