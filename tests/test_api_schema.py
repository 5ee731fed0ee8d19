"""schemathesis against the app's own OpenAPI document, in-process (ASGI, the fake service).

Every operation is exercised with generated valid and invalid requests, then a stateful run
chains operations through the links schemathesis infers from the document. Each request
carries the operator token and a live lease (re-acquired when a generated
``DELETE /api/lease`` gave it back), so the command paths are reached, not only the 401 and
409 guards. Checks: no 5xx, every status code documented, every response body matching the
schema documented for its status code and content type.
"""

from __future__ import annotations

import schemathesis
from _bounds import assert_in_bounds
from _fake_service import unthrottled_app
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from console.control.wire import to_domain
from console.protocol import Rearm

TOKEN = "schema-test-token"
#: Generated requests per operation (31 operations, valid and invalid modes).
EXAMPLES_PER_OPERATION = 10
#: Stateful scenarios and the most steps in each.
STATEFUL_EXAMPLES = 15
STATEFUL_STEPS = 6

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
SETTINGS = {"suppress_health_check": list(HealthCheck), "deadline": None}

service, app = unthrottled_app(TOKEN)  # the lease never goes stale, however loaded
ctx = app.state.console


def _on_loopback(asgi_app):
    """The app as a loopback client reaches it (its Host check refuses schemathesis's
    default test host name)."""

    async def wrapped(scope, receive, send):
        if scope["type"] in ("http", "websocket"):
            headers = [(k, v) for k, v in scope.get("headers", ()) if k != b"host"]
            scope = {**scope, "headers": [*headers, (b"host", b"127.0.0.1")]}
        await asgi_app(scope, receive, send)

    return wrapped


schema = schemathesis.openapi.from_asgi("/openapi.json", _on_loopback(app))
_lease: list[str | None] = [None]


def operator_headers() -> dict[str, str]:
    """The token and the live lease (acquired again if a generated request released it)."""
    grant = ctx.lease.acquire("schemathesis", _lease[0])
    _lease[0] = grant.lease_id
    if service._estop:  # a generated e-stop would make every later command a refusal
        service.submit(to_domain(Rearm()))
    return {"Authorization": f"Bearer {TOKEN}", "X-Lease-Id": grant.lease_id}


_checked = [0]


def nothing_invalid_reached_the_service() -> None:
    """Every command the service received is finite and inside its documented bounds."""
    for c in service.commands[_checked[0] :]:
        assert_in_bounds(c)
    _checked[0] = len(service.commands)


@schema.parametrize()
@settings(max_examples=EXAMPLES_PER_OPERATION, **SETTINGS)
def test_every_operation_conforms(case):
    case.call_and_validate(headers=operator_headers(), checks=CHECKS)
    nothing_invalid_reached_the_service()


class Workflow(schema.as_state_machine()):
    def setup(self):
        # Every scenario starts from the same service state: the links it follows (an
        # obstacle id from a previous response) must not depend on earlier scenarios.
        service.reset()

    def get_call_kwargs(self, case):
        return {"headers": operator_headers()}

    def validate_response(self, response, case, additional_checks=None, **kwargs):
        case.validate_response(response, checks=CHECKS)


def test_stateful_workflows_conform():
    assert schema.statistic.transitions.total > 0  # links were found to chain operations
    before = len(service.commands)
    Workflow.run(
        settings=settings(
            max_examples=STATEFUL_EXAMPLES, stateful_step_count=STATEFUL_STEPS, **SETTINGS
        )
    )
    nothing_invalid_reached_the_service()
    assert len(service.commands) > before  # the workflows reached the service
