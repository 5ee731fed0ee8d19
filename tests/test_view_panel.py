"""The operator panel without a browser: live plots, the alarm banner, thread safety.

The panel is built on a recording stand-in for viser's per-client GUI API; what a browser
makes of it is tested in tests/test_browser_console_ui.py.
"""

from __future__ import annotations

import dataclasses
import gc
import threading
import time

import numpy as np
import pytest

from console.headless.library import ScenarioLibrary
from console.protocol import EStop, Rearm, ResetFaults
from console.runtime.clock import VirtualClock
from console.runtime.commands import LoadScenario
from console.runtime.live import LiveService
from console.runtime.snapshot import Fault, LoopTiming
from console.view.panel import Panel


class FakeGuiHandle:
    """Accepts any property and callback registration, like a viser GUI handle."""

    def __init__(self, kind: str, label=None, **props):
        self.kind, self.label = kind, label
        self.disabled = props.pop("disabled", False)
        self.visible = props.pop("visible", True)
        self.value = props.pop("initial_value", None)
        self.content = props.pop("content", None)
        self.callbacks: list = []
        self.__dict__.update(props)

    def _register(self, fn):
        self.callbacks.append(fn)
        return fn

    on_click = on_update = on_trigger = _register

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def close(self):
        self.visible = False

    def remove(self):
        self.visible = False


class FakeGui:
    def __init__(self):
        self.handles: list[FakeGuiHandle] = []

    def __getattr__(self, name):
        if not name.startswith("add_"):
            raise AttributeError(name)
        kind = name[4:]

        def add(*args, **kw):
            label = args[0] if args and isinstance(args[0], str) else kw.pop("label", None)
            if kind in ("markdown", "html") and args:
                kw["content"] = args[0]
            if kind == "uplot":
                kw["data"], kw["series"] = args[0], args[1]
            h = FakeGuiHandle(kind, label, **kw)
            self.handles.append(h)
            return h

        return add

    def find(self, kind: str, label: str | None = None) -> list[FakeGuiHandle]:
        return [h for h in self.handles if h.kind == kind and (label is None or h.label == label)]


class FakeClient:
    client_id = 7

    def __init__(self):
        self.gui = FakeGui()
        self.notes: list = []

    def add_notification(self, *args, **kw):
        self.notes.append(args)


@pytest.fixture(scope="module")
def snaps():
    service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    service.submit(LoadScenario(name="section5"))
    out = [service.advance(0.1)]
    for _ in range(4):
        out.append(service.advance(0.05))
    return out


def make_panel(sent: list | None = None, **kw) -> tuple[Panel, FakeClient]:
    from console.protocol import Ack

    client = FakeClient()

    def command(c, cmd):
        if sent is not None:
            sent.append(cmd)
        return Ack(command=cmd.type, ok=True, t=0.0, message="")

    panel = Panel(
        client, command=command, take=lambda c, t: "", release=lambda c: None,
        set_layer=lambda n, v: None, scenarios=["section5"], **kw,
    )  # fmt: skip
    return panel, client


def test_concurrent_panel_updates_do_not_race():
    """Regression: "panel N update failed: RuntimeError('deque mutated during iteration')"
    when two threads (the redraw thread and a viser callback thread) update one panel.

    The history is copied to arrays while another thread may append to it; a garbage
    collection inside that copy can run Python code and hand the GIL over. A gc callback
    that yields makes every collection such a point, so the interleaving happens at once
    instead of once in many hours.
    """
    service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    service.submit(LoadScenario(name="section5"))
    frames = [service.advance(0.01) for _ in range(20)]
    panel, _ = make_panel()
    errors: list[BaseException] = []

    def hammer(offset: int) -> None:
        try:
            for k in range(300):
                panel.update(frames[(k + offset) % len(frames)], "x", plots=True)
        except BaseException as exc:  # the race shows as any exception
            errors.append(exc)

    def yield_gil(phase, info) -> None:
        time.sleep(0)

    threshold = gc.get_threshold()
    gc.callbacks.append(yield_gil)
    gc.set_threshold(1)
    try:
        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        gc.set_threshold(*threshold)
        gc.callbacks.remove(yield_gil)
    assert errors == []


def test_plots_run_on_controller_seconds_with_the_newest_values_in_the_legend(snaps):
    panel, client = make_panel()
    timing = (LoopTiming("fast", 0.002, 499.0, 100, 0, 1e-4, 0.00123, 0.002),)
    for snap in snaps[:-1]:
        panel.update(snap, "x", plots=True)
    last = dataclasses.replace(snaps[-1], timing=timing)
    panel.update(last, "x", plots=True)
    charts = client.gui.find("uplot")
    assert [c.title for c in charts] == [
        "End-effector error", "Clearance per obstacle", "Stroke usage per bay",
        "Loop lateness (p99)",
    ]  # fmt: skip
    for chart in charts:
        assert chart.scales["x"] == {"time": False}  # seconds, not a date axis
        assert chart.legend == {"show": False}  # the HTML legend below replaces it
        np.testing.assert_allclose(chart.data[0], [s.t for s in snaps])
    err, clear, usage, late = charts
    assert [s["label"] for s in late.series[1:]] == ["servo", "fast", "slow"]
    # one series per obstacle (and the safety distance), per bay, per loop
    ids = [o.id for o in last.obstacles]
    assert [s["label"] for s in clear.series[1:]] == [*ids, "safety distance"]
    assert [s["label"] for s in usage.series[1:]] == [f"bay {b}" for b in range(10)]
    newest = [d[-1] for d in usage.data[1:]]  # a bay's usage is its worst leg's
    np.testing.assert_allclose(newest, np.max(last.stroke_usage, axis=1))
    e_xy = 1000.0 * float(np.hypot(*last.end_error[:2]))
    assert err.data[1][-1] == pytest.approx(e_xy)
    legends = [h.content for h in client.gui.find("html")]
    text = "".join(legends)
    assert f"{e_xy:.2f} mm" in text
    o = last.obstacles[0]
    assert f"{100 * o.clearance:.1f} cm" in text
    assert "1.230 ms (499 Hz)" in text  # the fast loop's p99 lateness, and its rate
    assert "--" not in text


def test_the_banner_names_the_latch_and_its_one_button_clears_it(snaps):
    sent: list = []
    panel, client = make_panel(sent)
    snap = snaps[-1]
    panel.update(snap, "x", plots=False)
    assert not panel.banner.visible and not panel.clear.visible
    estopped = dataclasses.replace(snap, estop=True, safety="estopped", mode="estop")
    panel.update(estopped, "x", plots=False, estop_reason="E-stop #1 latched by browser 3.")
    assert panel.banner.visible and "E-STOP LATCHED" in panel.banner.content
    assert "browser 3" in panel.banner.content
    assert panel.clear.visible and panel.clear.label == "Re-arm"
    # no other button clears a latch
    labels = [h.label for h in client.gui.find("button")]
    assert not [x for x in labels if x != "Re-arm" and "arm" in x.lower() and "Take" not in x]
    assert "Reset faults" not in labels
    panel.clear.callbacks[0](None)
    assert sent == [Rearm()]
    fault = Fault("sensor_silent", "sensor 25", "no reading for 0.53 s", snap.t, (5,))
    faulted = dataclasses.replace(snap, faults=(fault,), safety="faulted", mode="fault")
    panel.update(faulted, "x", plots=False)
    assert "FAULT LATCHED" in panel.banner.content
    assert "sensor_silent (sensor 25)" in panel.banner.content and "bays 5" in panel.banner.content
    assert panel.clear.label == "Reset faults and re-arm"
    sent.clear()
    panel.clear.callbacks[0](None)
    assert sent == [ResetFaults(), Rearm()]
    panel.update(snap, "x", plots=False)
    assert not panel.banner.visible and not panel.clear.visible


def test_keys_go_the_same_way_as_the_buttons(snaps):
    sent: list = []
    panel, client = make_panel(sent)
    keys = {h.hotkey: h for h in client.gui.find("command")}
    assert {"space", "P", "R", "V", "O", "H"} <= set(keys)
    keys["space"].callbacks[0](None)
    assert sent == [EStop()]
    panel.click_mode.disabled = False
    keys["O"].callbacks[0](None)
    assert panel.click_mode.value == "obstacle"
    keys["H"].callbacks[0](None)
    help_text = [h.content for h in client.gui.find("markdown") if h.content]
    assert sum("shift-click" in t for t in help_text) == 2  # the folder and the overlay
