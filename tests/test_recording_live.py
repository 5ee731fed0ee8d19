"""Recording the live console: frames from the controller's hook, written off the loop
thread, in-process and in the control process; the REST routes (token)."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("mcap")
pytest.importorskip("foxglove_schemas_protobuf")

from mcap.reader import make_reader

from console.headless.recorder import RecordingError, read_recording
from console.headless.runner import replay
from console.recording.live import RecordingStatus, StartRecording, StopRecording, control
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService


def _counts(path):
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}


def test_in_process_recording_holds_every_frame_and_is_not_replayable(tmp_path):
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    path = tmp_path / "live.mcap"
    seen = []
    svc.controller.subscribe(lambda f: seen.append(f.cycle))
    reply = control(svc, StartRecording(str(path)))
    assert reply["ok"] and reply["active"]
    assert not control(svc, StartRecording(str(path)))["ok"]  # one at a time
    n0 = len(seen)
    svc.advance(0.5)
    n = len(seen) - n0
    stopped = control(svc, StopRecording())
    assert stopped["ok"] and not stopped["active"]
    assert stopped["frames"] == n == 251 and stopped["dropped"] == 0
    assert not control(svc, StopRecording())["ok"]
    assert control(svc, RecordingStatus())["active"] is False
    counts = _counts(path)
    assert counts["/snakebed/cycle"] == n and counts["/scene"] >= 5
    rec = read_recording(path)
    assert rec.complete and rec.header["live"] is True
    with pytest.raises(RecordingError, match="live console"):
        replay(path)


@pytest.mark.slow
def test_the_control_process_records_on_request(tmp_path):
    from console.runtime.process import ProcessService

    svc = ProcessService(realtime=None, slow_thread=False)
    path = tmp_path / "child.mcap"
    try:
        svc.start()
        assert svc.recorder(StartRecording(str(path)))["ok"]
        time.sleep(1.0)
        assert svc.recorder(RecordingStatus())["active"]
        stopped = svc.recorder(StopRecording())
    finally:
        svc.stop()
    assert stopped["ok"] and stopped["frames"] > 100
    counts = _counts(path)
    assert counts["/snakebed/cycle"] == stopped["frames"]
    assert counts["/snakebed/header"] == 1


def test_rest_routes_start_stop_list_download(tmp_path, monkeypatch):
    from fastapi.testclient import TestClient

    from console.api.routes_recorder import router

    monkeypatch.setenv("CONSOLE_RECORDINGS_DIR", str(tmp_path))
    from fastapi import FastAPI

    from console.api import deps

    app = FastAPI()
    app.include_router(router)
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())

    class _Ctx:
        service = svc

    app.dependency_overrides[deps.get_context] = lambda: _Ctx()
    app.dependency_overrides[deps.require_token] = lambda: None
    app.dependency_overrides[deps.require_lease] = lambda: None  # start/stop: the holder
    client = TestClient(app)
    r = client.post("/api/recorder/start")
    assert r.status_code == 200, r.text
    assert client.post("/api/recorder/start").status_code == 409
    svc.advance(0.2)
    r = client.post("/api/recorder/stop")
    assert r.status_code == 200 and r.json()["frames"] == 101  # t = 0 to 0.2 s at 500 Hz
    listed = client.get("/api/recordings").json()
    assert [x["name"] for x in listed] == [r.json()["file"]]
    got = client.get(f"/api/recordings/{listed[0]['name']}")
    assert got.status_code == 200 and got.content[:8] == b"\x89MCAP0\r\n"
    assert client.get("/api/recordings/..%2Fsecret.mcap").status_code == 404
    assert client.get("/api/recordings/foxglove-layout.json").json()["configById"]


def test_recorder_routes_need_the_token(tmp_path, monkeypatch):
    from console.api.app import create_app  # noqa: F401  (the routes are registered)
    from console.api.routes_recorder import router

    paths = {r.path for r in router.routes}
    assert {"/api/recorder/start", "/api/recorder/stop", "/api/recordings"} <= paths

    def names(dependant):  # every dependency, however deep (the lease needs the token)
        for d in dependant.dependencies:
            yield getattr(d.call, "__name__", type(d.call).__name__)
            yield from names(d)

    for route in router.routes:
        assert "require_token" in set(names(route.dependant)), route.path


def _recorder_conversation(ask, svc, token: str, folder) -> None:
    """Drive the recorder over one authenticated-later socket connection ``ask``."""
    assert ask({"type": "auth", "token": token})["type"] == "auth_ok"
    status = ask({"type": "recorder_status", "id": "s"})
    assert status == {"type": "recorder", "id": "s", "ok": True, "message": "not recording",
                      "active": False, "file": None, "frames": None, "dropped": None,
                      "started": None}  # fmt: skip
    refused = ask({"type": "recorder_start"})
    assert refused["type"] == "error" and refused["code"] == 409  # no lease
    assert not list(folder.glob("*.mcap"))
    assert ask({"type": "lease_acquire"})["held"]
    started = ask({"type": "recorder_start", "id": "r"})
    assert started["type"] == "recorder" and started["id"] == "r", started
    assert started["active"] and started["file"].endswith(".mcap")
    again = ask({"type": "recorder_start"})
    assert again["type"] == "error" and again["code"] == 409
    assert "already running" in again["message"]
    svc.advance(0.2)
    assert ask({"type": "recorder_status"})["active"] is True
    stopped = ask({"type": "recorder_stop"})
    assert stopped["type"] == "recorder" and stopped["active"] is False
    assert stopped["frames"] == 101  # t = 0 to 0.2 s at 500 Hz
    gone = ask({"type": "recorder_stop"})
    assert gone["type"] == "error" and gone["code"] == 409
    assert _counts(folder / started["file"])["/snakebed/cycle"] == 101


@pytest.mark.parametrize("transport", ["ws", "line"])
def test_sockets_start_stop_and_report_a_recording(tmp_path, monkeypatch, transport):
    import json
    import socket

    from fastapi.testclient import TestClient

    from console.api import create_app
    from console.settings import ConsoleSettings

    monkeypatch.setenv("CONSOLE_RECORDINGS_DIR", str(tmp_path))
    token = "recorder-socket-token"
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    settings = ConsoleSettings(token=token, line_port=0, line_enabled=transport == "line",
                               lease_timeout_s=30.0)  # fmt: skip
    app = create_app(svc, settings)
    with TestClient(app, base_url="http://127.0.0.1") as client:  # a loopback Host
        if transport == "ws":
            with client.websocket_connect("/ws/control") as ws:
                ws.send_text(json.dumps({"type": "recorder_status"}))
                assert json.loads(ws.receive_text())["code"] == 401  # the token comes first
            with client.websocket_connect("/ws/control") as ws:

                def ask(msg: dict) -> dict:
                    ws.send_text(json.dumps(msg))
                    return json.loads(ws.receive_text())

                _recorder_conversation(ask, svc, token, tmp_path)
            return
        port = app.state.console.line_port
        with socket.create_connection(("127.0.0.1", port), 5.0) as sock:
            lines = sock.makefile("rb")
            sock.sendall(b'{"type": "recorder_status"}\n')
            assert json.loads(lines.readline())["code"] == 401
        with socket.create_connection(("127.0.0.1", port), 5.0) as sock:
            lines = sock.makefile("rb")

            def ask(msg: dict) -> dict:
                sock.sendall((json.dumps(msg) + "\n").encode())
                return json.loads(lines.readline())

            _recorder_conversation(ask, svc, token, tmp_path)
