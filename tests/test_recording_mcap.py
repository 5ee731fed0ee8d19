"""MCAP recordings: channels and schemas as Foxglove reads them, exact replay, cut files,
the checked header, the JSON-lines converter, the shipped layout.

The files are read with the ``mcap`` package's own reader and Foxglove's protobuf classes,
not with the project's reader, wherever a test checks what a viewer would see.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest

pytest.importorskip("mcap")
pytest.importorskip("foxglove_schemas_protobuf")

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.writer import Writer

from console.headless.recorder import (
    RecordingError,
    jsonl_to_mcap,
    read_recording,
)
from console.headless.runner import replay, run_scenario
from console.recording import mcap_io
from console.recording.cycle_pb import Cycle
from console.resources import read_text

SHORT = """
[scenario]
name = "short"
duration = 1.5
seed = 3

[[obstacles]]
kind = "circle"
id = "c"
center = [0.6, 2.0]
radius = 0.1

# beside the arm, clear of it (the truss must not start inside an obstacle: a contact
# fault would refuse the via points)
[[obstacles]]
kind = "wall"
id = "w"
a = [0.5, 3.5]
b = [1.5, 3.5]
thickness = 0.05

[[via_points]]
x = -1.1712
y = 4.6116
theta = -0.45
"""
N_CYCLES = 751  # 1.5 s at 500 Hz, t = 0 included (as tests/test_runtime.py counts)

EXPECTED_SCHEMAS = {
    "/snakebed/header": ("snakebed.Header", "json", "jsonschema"),
    "/snakebed/input": ("snakebed.Input", "json", "jsonschema"),
    "/snakebed/cycle": ("snakebed.Cycle", "protobuf", "protobuf"),
    "/snakebed/metrics": ("snakebed.Metrics", "json", "jsonschema"),
    "/snakebed/summary": ("snakebed.Summary", "json", "jsonschema"),
    "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "short.mcap"
    summary = run_scenario(SHORT, record=path)
    return path, summary


def _messages(path, topic=None):
    with open(path, "rb") as fh:
        return [(s, c, m) for s, c, m in make_reader(fh).iter_messages(topics=topic)]


def test_every_channel_has_its_schema_and_count(recorded):
    path, summary = recorded
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    got = {}
    for _cid, ch in s.channels.items():
        sc = s.schemas[ch.schema_id]
        got[ch.topic] = (sc.name, ch.message_encoding, sc.encoding)
    assert got == EXPECTED_SCHEMAS
    counts = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
    assert counts["/snakebed/cycle"] == N_CYCLES == summary.fast_cycles
    assert counts["/snakebed/header"] == 1 and counts["/snakebed/summary"] == 1
    assert counts["/snakebed/input"] == 2  # the via points queued, then Execute
    # fast cycles are counted from 1: metrics at every METRICS_EVERY-th
    assert counts["/snakebed/metrics"] == N_CYCLES // mcap_io.METRICS_EVERY
    # 10 scenes a second over 1.5 s, t = 0 included
    assert counts["/scene"] == counts["/tf"] == math.floor(1.5 * mcap_io.SCENE_HZ) + 1
    for _, _channel, message in _messages(path, "/snakebed/header") + _messages(
        path, "/snakebed/metrics"
    ):
        json.loads(message.data)  # the JSON channels parse


def test_scene_draws_the_truss_sensors_obstacles_and_via_points_in_base(recorded):
    path, _ = recorded
    scenes = [SceneUpdate.FromString(m.data) for _, _, m in _messages(path, "/scene")]
    last = scenes[-1]
    by_id = {e.id: e for e in last.entities}
    assert set(by_id) == {"truss", "backbone", "sensors", "obstacles", "via"}
    assert {e.frame_id for e in last.entities} == {"base"}
    n_bays = 10  # the testbed's (ControllerConfig.testbed)
    truss_points = sum(len(line.points) for line in by_id["truss"].lines)
    assert truss_points == 2 * ((n_bays + 1) + 3 * n_bays)  # plates and legs, 2 ends each
    assert len(by_id["obstacles"].cylinders) == 1  # the circle, 0.2 m across
    assert by_id["obstacles"].cylinders[0].size.x == pytest.approx(0.2)
    assert len(by_id["obstacles"].triangles) == 1  # the wall: two triangles
    assert len(by_id["obstacles"].triangles[0].points) == 6
    assert len(by_id["via"].arrows) == 1
    arrow = by_id["via"].arrows[0]
    xy = (arrow.pose.position.x, arrow.pose.position.y)
    assert xy == pytest.approx((-1.1712, 4.6116), abs=1e-4)
    # heading θ = −0.45 clockwise from +y: rotation about +z by π/2 − θ
    assert 2 * math.atan2(arrow.pose.orientation.z, arrow.pose.orientation.w) == pytest.approx(
        math.pi / 2 + 0.45
    )
    assert len(by_id["sensors"].lines) >= 2  # ultrasonic cones and infrared arcs
    tf = FrameTransforms.FromString(_messages(path, "/tf")[-1][2].data).transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("base", "end")


def test_cycle_channel_matches_the_json_lines_recording_bit_for_bit(recorded, tmp_path):
    path, _ = recorded
    jsonl = tmp_path / "same.jsonl"
    run_scenario(SHORT, record=jsonl)
    lines = [json.loads(line) for line in jsonl.read_text().splitlines()]
    want = [r for r in lines if r["type"] == "cycle"]
    got = read_recording(path).cycles
    assert got == want
    raw = Cycle.FromString(_messages(path, "/snakebed/cycle")[400][2].data)
    assert list(raw.legs_commanded) == want[400]["legs_commanded"]


def test_mcap_replay_is_bit_identical(recorded):
    path, _ = recorded
    result = replay(path)
    assert result.identical, result.message
    assert result.cycles == N_CYCLES


def test_a_cut_file_is_replayed_as_far_as_it_is_whole(recorded, tmp_path):
    path, _ = recorded
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 3
    for chunk in (chunks[2], chunks[-2]):  # cut in the middle of a chunk (0: the header)
        at = chunk.chunk_start_offset + chunk.chunk_length // 2
        cut = tmp_path / f"cut{at}.mcap"
        cut.write_bytes(data[:at])
        rec = read_recording(cut)
        assert not rec.complete
        assert "was cut" in rec.note
        assert 0 < len(rec.cycles) < N_CYCLES
        result = replay(cut)
        assert result.identical, result.message
        assert result.cycles == len(rec.cycles)
        assert "was cut" in result.message and "whole part" in result.message


def test_a_killed_recording_loses_at_most_the_last_second(tmp_path):
    """What is on disk while the recorder runs is what a kill -9 leaves: copy the file at
    a cycle and read the copy."""
    path, copies = tmp_path / "live.mcap", []

    def snapshot_file(rec):
        if rec["cycle"] in (300, 650):
            copy = tmp_path / f"at{rec['cycle']}.mcap"
            shutil.copyfile(path, copy)
            copies.append((rec["t"], copy))

    run_scenario(SHORT, record=path, cycle_sink=snapshot_file)
    assert len(copies) == 2
    for t_kill, copy in copies:
        rec = read_recording(copy)
        assert not rec.complete
        assert rec.cycles[-1]["t"] >= t_kill - 1.0


def _rewrite(src, dst, edit_header):
    """Copy an MCAP recording message by message with the mcap writer, editing the header."""
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        w = Writer(out)
        w.start()
        ids = {}
        for sid, sc in summary.schemas.items():
            ids[sid] = w.register_schema(sc.name, sc.encoding, sc.data)
        chans = {}
        for cid, ch in summary.channels.items():
            chans[cid] = w.register_channel(ch.topic, ch.message_encoding, ids[ch.schema_id])
        for _, ch, m in reader.iter_messages():
            data = m.data
            if ch.topic == "/snakebed/header":
                header = json.loads(data)
                edit_header(header)
                data = json.dumps(header).encode()
            w.add_message(chans[ch.id], m.log_time, data, m.publish_time)
        w.finish()


@pytest.mark.parametrize(
    "edit",
    [
        lambda h: h.update(seed=h["seed"] + 1),
        lambda h: h["via_points"][0].__setitem__(0, -1.17),
        lambda h: h.update(scenario=h["scenario"].replace("seed = 3", "seed = 4")),
    ],
    ids=["seed", "via point", "scenario text"],
)
def test_a_header_that_fails_its_checksum_is_refused(recorded, tmp_path, edit):
    path, _ = recorded
    same, edited = tmp_path / "same.mcap", tmp_path / "edited.mcap"
    _rewrite(path, same, lambda h: None)
    assert read_recording(same).header["seed"] == 3  # the copy itself is fine
    _rewrite(path, edited, edit)
    with pytest.raises(RecordingError, match="does not match its checksum"):
        replay(edited)


def test_a_json_lines_header_that_fails_its_checksum_is_refused(tmp_path):
    path = tmp_path / "r.jsonl"
    run_scenario(SHORT, record=path, duration=0.1)
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    header["seed"] = 99
    lines[0] = json.dumps(header)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match="seed or via points"):
        read_recording(path)


def test_old_json_lines_recordings_convert_to_mcap_and_replay(tmp_path):
    src, dst = tmp_path / "old.jsonl", tmp_path / "old.mcap"
    run_scenario(SHORT, record=src, duration=0.5)
    jsonl_to_mcap(src, dst)
    assert read_recording(dst).cycles == read_recording(src).cycles
    result = replay(dst)
    assert result.identical and result.cycles == 251, result.message


def test_a_window_is_read_through_the_index(recorded):
    path, _ = recorded
    got = mcap_io.read_window(path, 0.5, 1.0, topics=["/snakebed/cycle"])
    ts = [Cycle.FromString(d).t for d in got["/snakebed/cycle"]]
    assert len(ts) == 250  # 0.5 s at 500 Hz, the end excluded
    assert min(ts) >= 0.5 - 1e-9 and max(ts) < 1.0


def test_the_shipped_layout_plots_and_draws_channels_a_recording_has(recorded):
    path, _ = recorded
    layout = json.loads(read_text("static", "foxglove-layout.json"))
    topics = set(EXPECTED_SCHEMAS)
    metrics = json.loads(_messages(path, "/snakebed/metrics")[-1][2].data)
    for panel, config in layout["configById"].items():
        for p in config.get("paths", []):
            topic, _, field = p["value"].partition(".")
            assert topic in topics, (panel, p)
            head = field.split(".")[0]
            assert head in metrics, (panel, p)
        for topic in config.get("topics", {}):
            assert topic in topics, (panel, topic)


def test_cli_records_mcap_by_suffix_and_refuses_an_edited_header(tmp_path, capsys):
    from console.__main__ import main

    path, edited = tmp_path / "run.mcap", tmp_path / "edited.mcap"
    assert main(["run", "fsm_fig3", "--duration", "0.2", "--record", str(path)]) == 0
    assert mcap_io.is_mcap(path)
    assert main(["replay", str(path)]) == 0
    assert "identical" in capsys.readouterr().out
    _rewrite(path, edited, lambda h: h.update(duration=0.1))
    assert main(["replay", str(edited)]) == 2
    assert "does not match its checksum" in capsys.readouterr().err


def test_entities_encoded_once_match_entities_built_afresh():
    """The builder reuses the obstacles' and via arrows' encodings between scenes (and the
    trail's points); a scene must still equal one built from scratch for the same frame:
    a fresh builder given the same trail, parsed with Foxglove's own classes."""
    from console.control.wire import to_domain
    from console.headless.scenario import parse_scenario
    from console.headless.scenario_build import controller_config
    from console.protocol import AddViaPoints, Execute
    from console.recording.scene import SceneBuilder
    from console.runtime.clock import VirtualClock
    from console.runtime.live import LiveService

    model = parse_scenario(SHORT, "short")
    svc = LiveService(controller_config(model), VirtualClock())
    frames = []
    svc.controller.subscribe(lambda f: frames.append(f) if f.cycle % 50 == 0 else None)
    svc.submit(to_domain(AddViaPoints(points=list(model.via_points))))
    svc.submit(to_domain(Execute()))
    svc.advance(1.0)
    reused = SceneBuilder()
    for k, f in enumerate(frames):
        got = SceneUpdate.FromString(reused.scene_bytes(f))
        fresh = SceneBuilder()
        fresh.trail.extend(list(reused.trail)[:-1])
        want = SceneUpdate.FromString(fresh.scene_bytes(f))
        assert got == want, f"scene {k} differs from one built afresh"
        stamps = [e.timestamp.seconds + e.timestamp.nanos * 1e-9 for e in got.entities]
        assert len(stamps) == 5 and stamps == pytest.approx([f.t] * 5, abs=1e-9)
    assert len(frames) == 10  # cycles 50, 100, ... 500
