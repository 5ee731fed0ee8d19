"""The audit trail: what each transport did, in JSON lines, durable before the reply."""

from __future__ import annotations

import json
import time

from _fake_service import LOOPBACK, FakeService
from _server import ServerProcess
from fastapi.testclient import TestClient
from test_line_server import Line

from console.api import create_app
from console.settings import ConsoleSettings

TOKEN = "audit-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_commands_refusals_and_lease_changes_are_recorded(tmp_path):
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_port=0, state_dir=str(tmp_path),
                               audit_stderr_level="off", lease_timeout_s=30.0)  # fmt: skip
    app = create_app(service, settings)
    with TestClient(app, base_url=LOOPBACK) as client:
        lease = client.post("/api/lease", headers=AUTH).json()["lease_id"]
        op = {**AUTH, "X-Lease-Id": lease}
        assert client.post("/api/jog", json={"vx": 0.1, "id": "r1"}, headers=op).status_code == 200
        assert client.post("/api/jog", json={"vx": True}, headers=op).status_code == 422
        assert client.post("/api/estop", headers={"Authorization": "Bearer no"}).status_code == 401
        assert client.post("/api/estop", json={"id": "e1"}, headers=AUTH).status_code == 200
        client.delete("/api/lease", headers=op)
        line = Line(app.state.console.line_port)
        line.ask({"type": "auth", "token": TOKEN})
        assert line.ask({"type": "jog", "vx": 0.1, "id": "l1"})["code"] == 409  # no lease
        assert line.ask({"type": "estop", "id": "l2"})["ok"]
        line.close()
        time.sleep(0.3)  # the lease watcher notices the changes
        r = client.get("/api/audit")
        assert r.status_code == 401
        recent = client.get("/api/audit", headers=AUTH).json()
        since = client.get("/api/audit", params={"since": time.time() + 60}, headers=AUTH)
        assert since.json()["records"] == []
    records = _records(tmp_path / "audit.jsonl")
    assert recent["records"] and recent["file"] == str(tmp_path / "audit.jsonl")
    by_id = {r.get("id"): r for r in records if r.get("id")}
    jog = by_id["r1"]
    assert (jog["event"], jog["transport"], jog["command"], jog["ok"]) == (
        "command",
        "rest",
        "jog",
        True,
    )
    assert jog["client"].startswith("testclient:") and jog["lease"] == lease[:12]
    assert by_id["e1"]["event"] == "estop" and by_id["e1"]["level"] == "warning"
    assert by_id["l2"]["event"] == "estop" and by_id["l2"]["transport"] == "line"
    refused = [r for r in records if r["event"] == "refused"]
    assert {(r["transport"], r["code"]) for r in refused} >= {
        ("rest", 422),
        ("rest", 401),
        ("line", 409),
    }
    assert any("vx" in r["reason"] for r in refused if r["code"] == 422)
    leases = [r for r in records if r["event"] == "lease"]
    assert any(r["held"] and r["owner"].startswith("rest") for r in leases)
    assert all(isinstance(r["ts"], float) for r in records)


def test_a_kill_right_after_an_ack_keeps_the_command(tmp_path):
    srv = ServerProcess(service="fake", view_enabled=False, state_dir=str(tmp_path))
    try:
        line = Line(srv.line_port)
        assert line.ask({"type": "auth", "token": srv.token})["type"] == "auth_ok"
        assert line.ask({"type": "lease_acquire"})["held"]
        ack = line.ask({"type": "jog", "vx": 0.05, "id": "acked-then-killed"})
        srv.proc.kill()  # SIGKILL, the instant the ack is read
        srv.proc.wait(10)
        assert ack["type"] == "ack" and ack["ok"], ack
        line.close()
    finally:
        srv.close()
    records = _records(tmp_path / "audit.jsonl")
    mine = [r for r in records if r.get("id") == "acked-then-killed"]
    assert len(mine) == 1 and mine[0]["ok"] is True and mine[0]["transport"] == "line"
