"""Live Foxglove: the bridge on a free loopback port, fed by the real service on the
virtual clock, read with a plain websocket client speaking Foxglove's protocol (JSON text
for ``serverInfo`` / ``advertise`` / ``subscribe``, binary ``messageData`` frames: opcode
1, subscription id u32, log time u64, payload); the --foxglove setting and flag."""

from __future__ import annotations

import json
import struct

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("foxglove_schemas_protobuf")

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.sync.client import connect

from console.__main__ import build_parser
from console.recording.foxglove_bridge import StartFoxglove, StopFoxglove
from console.recording.live import control
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.settings import ConsoleSettings, settings_from_args

#: Foxglove's websocket subprotocols: the classic name and the SDK's current one.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
TIMEOUT_S = 5.0


def _text(ws) -> dict:
    while True:
        msg = ws.recv(timeout=TIMEOUT_S)
        if isinstance(msg, str):
            return json.loads(msg)


def test_the_bridge_advertises_the_channels_and_streams_frames():
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    reply = control(svc, StartFoxglove("127.0.0.1", 0))
    assert reply["ok"], reply
    port = reply["port"]
    assert port > 0 and reply["host"] == "127.0.0.1"
    assert not control(svc, StartFoxglove("127.0.0.1", 0))["ok"]  # one at a time
    try:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = _text(ws)
            assert info["op"] == "serverInfo" and info["capabilities"] == []  # read-only
            adv = _text(ws)
            assert adv["op"] == "advertise"
            channels = {c["topic"]: c for c in adv["channels"]}
            assert set(channels) == {"/scene", "/tf", "/snakebed/metrics"}
            assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            assert channels["/scene"]["encoding"] == "protobuf"
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert channels["/snakebed/metrics"]["encoding"] == "json"
            by_sub = {k: topic for k, topic in enumerate(channels, start=1)}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k, "channelId": channels[topic]["id"]} for k, topic in by_sub.items()
            ]}))  # fmt: skip
            got: dict[str, list[bytes]] = {topic: [] for topic in channels}
            svc.advance(0.5)  # 251 fast cycles: a scene every 0.1 s of controller time
            while min(len(v) for v in got.values()) < 3:
                msg = ws.recv(timeout=TIMEOUT_S)
                if isinstance(msg, bytes) and msg[0] == 1:
                    sub, _log_time = struct.unpack_from("<IQ", msg, 1)
                    got[by_sub[sub]].append(msg[13:])
    finally:
        stopped = control(svc, StopFoxglove())
    assert stopped["ok"] and not stopped["active"]
    assert not control(svc, StopFoxglove())["ok"]
    scene = SceneUpdate.FromString(got["/scene"][-1])
    assert {e.id for e in scene.entities} == {"truss", "backbone", "sensors", "obstacles", "via"}
    assert {e.frame_id for e in scene.entities} == {"base"}
    tf = FrameTransforms.FromString(got["/tf"][-1]).transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("base", "end")
    metrics = [json.loads(m) for m in got["/snakebed/metrics"]]
    cycles = [m["cycle"] for m in metrics[:3]]
    assert [cycles[1] - cycles[0], cycles[2] - cycles[1]] == [50, 50]  # 10 Hz of 500 Hz
    assert metrics[1]["period"] == pytest.approx(0.002)


def test_a_taken_port_is_refused_with_a_reason():
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    first = control(svc, StartFoxglove("127.0.0.1", 0))
    try:
        other = LiveService(ControllerConfig.testbed(), VirtualClock())
        from console.recording.foxglove_bridge import FoxgloveBridge

        with pytest.raises(Exception, match=r"(?i)addr|in use|bind"):
            FoxgloveBridge(other.controller, "127.0.0.1", first["port"])
    finally:
        control(svc, StopFoxglove())


def test_the_foxglove_flag_alone_means_8765_and_takes_a_port():
    parse = build_parser().parse_args
    assert settings_from_args(parse([])).foxglove is None
    assert settings_from_args(parse(["--foxglove"])).foxglove == 8765
    assert settings_from_args(parse(["--foxglove", "9100"])).foxglove == 9100
    assert ConsoleSettings(foxglove=0).foxglove == 0


def test_a_public_foxglove_bind_needs_a_configured_token():
    from console.serve import check_bind

    with pytest.raises(ValueError, match="CONSOLE_TOKEN"):
        check_bind(ConsoleSettings(host="0.0.0.0", foxglove=8765))
    check_bind(ConsoleSettings(host="127.0.0.1", foxglove=8765))
