"""Recording from the browser view: the lease holder starts and stops the live recording
(the same code as the REST routes and the sockets); anyone else is told to take control."""

from __future__ import annotations

import pytest

pytest.importorskip("mcap")

from mcap.reader import make_reader

from console.control.lease import LeaseManager
from console.runtime.clock import VirtualClock
from console.runtime.live import LiveService
from console.view.app import ConsoleView


class Browser:
    def __init__(self, client_id: int):
        self.client_id = client_id


@pytest.fixture
def view(tmp_path, monkeypatch):
    monkeypatch.setenv("CONSOLE_RECORDINGS_DIR", str(tmp_path))
    service = LiveService(clock=VirtualClock())
    view = ConsoleView(service, port=0, host="127.0.0.1", lease=LeaseManager(30.0))
    view.start()
    yield service, view
    view.stop()


def test_the_lease_holder_records_from_the_view_and_others_are_refused(view, tmp_path):
    service, view = view
    operator, viewer = Browser(101), Browser(102)
    assert "take control first" in view.record(viewer, "start")
    assert view.take_control(operator) == ""
    started = view.record(operator, "start")
    assert started.startswith("recording to"), started
    assert "take control first" in view.record(viewer, "stop")
    service.advance(0.2)  # 100 fast cycles recorded
    stopped = view.record(operator, "stop")
    assert stopped.startswith("stopped"), stopped
    (path,) = tmp_path.glob("live-*.mcap")
    with path.open("rb") as f:
        topics = [channel.topic for _, channel, _ in make_reader(f).iter_messages()]
    assert topics.count("/snakebed/cycle") >= 100
