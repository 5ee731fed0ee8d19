"""An idle console pays nothing for the browser view: with no browser connected the view
draws nothing; the first browser that connects is drawn within a redraw period."""

from __future__ import annotations

import time

import pytest

from console.runtime.clock import VirtualClock
from console.runtime.live import LiveService
from console.view.app import ConsoleView


class Viewer:
    """Stands in for a connected browser in the viser server's client table."""


@pytest.fixture
def view():
    service = LiveService(clock=VirtualClock())
    view = ConsoleView(service, port=0, host="127.0.0.1")
    view.start()
    yield service, view
    view.stop()


def test_no_browser_no_redraw_and_a_connected_one_is_drawn(view, monkeypatch):
    service, view = view
    time.sleep(0.3)
    base = len(view.update_stamps)
    service.advance(0.1)  # a new snapshot that a watched view would draw
    time.sleep(0.4)  # > 10 redraw periods
    assert len(view.update_stamps) == base
    monkeypatch.setattr(view.server, "get_clients", lambda: {1: Viewer()})
    deadline = time.monotonic() + 5.0
    while len(view.update_stamps) == base and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(view.update_stamps) > base
