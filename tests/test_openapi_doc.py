"""The OpenAPI document types what the read routes return and names its operations
readably, so a client generated from it is typed; /metrics also serves Prometheus text."""

from __future__ import annotations

import pytest
from _fake_service import LOOPBACK, FakeService
from fastapi.testclient import TestClient

from console.api import create_app
from console.settings import ConsoleSettings

APP = create_app(FakeService(rate_hz=0), ConsoleSettings(token="t", line_enabled=False))
DOC = APP.openapi()


def _schema_of(path: str, method: str = "get", status: str = "200") -> dict:
    content = DOC["paths"][path][method]["responses"][status]["content"]
    schema = content["application/json"]["schema"]
    ref = schema["$ref"].rsplit("/", 1)[-1]
    return DOC["components"]["schemas"][ref]


@pytest.mark.parametrize(
    ("path", "fields"),
    [
        ("/api/state", {"t", "mode", "end_effector", "legs", "sensors", "obstacles", "timing"}),
        ("/api/health", {"status", "reasons", "mode", "loops", "lease_held"}),
        ("/api/sensors", {"t", "sensors"}),
        ("/api/obstacles", {"obstacles"}),
        ("/api/via-points", {"points", "index"}),
        ("/api/lease", {"held", "timeout_s"}),
        ("/api/scenarios", {"names"}),
    ],
)
def test_read_routes_have_response_models(path, fields):
    schema = _schema_of(path)
    assert fields <= set(schema["properties"]), sorted(schema["properties"])


def test_health_documents_ok_or_unhealthy_with_reasons():
    schema = _schema_of("/api/health")
    assert schema["properties"]["status"]["enum"] == ["ok", "unhealthy"]
    assert schema["properties"]["reasons"]["type"] == "array"
    assert "503" in DOC["paths"]["/api/health"]["get"]["responses"]


def test_operation_ids_are_the_route_names():
    ids = [op["operationId"] for ops in DOC["paths"].values() for op in ops.values()]
    assert len(ids) == len(set(ids))
    assert {"get_state", "get_health", "acquire_lease", "heartbeat", "add_via_points"} <= set(ids)
    assert not [i for i in ids if i.endswith(("_get", "_post", "_put", "_delete"))]


def test_root_metrics_serves_the_prometheus_text():
    with TestClient(APP, base_url=LOOPBACK) as client:
        root, api = client.get("/metrics"), client.get("/api/metrics")
    assert root.status_code == 200 and root.headers["content-type"].startswith("text/plain")
    assert "# TYPE console_fast_cycles_total counter" in root.text
    assert root.text.splitlines()[0] == api.text.splitlines()[0]
