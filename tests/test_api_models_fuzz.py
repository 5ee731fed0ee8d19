"""Hypothesis over every message model of ``console.protocol`` and the REST bodies.

Inputs are built field by field from each model's annotations, with junk mixed in at every
level: NaN, ±inf, huge and subnormal floats, integers beyond float range, numeric and
non-numeric strings, very long strings and lists, nested dicts, missing and unknown keys,
wrong tags. Every input is what ``json.loads`` can return (Python's parser, which the
REST routes and both sockets use, turns ``NaN``/``Infinity`` tokens into floats), and is
validated the way the server validates it (``validate_python``). The outcome must be a
``ValidationError`` or a message whose every number is finite and inside its documented
bound (``_bounds.BOUNDS``, written from docs/API.md, not from the models). Then a smaller
run through the REST routes and the control websocket in-process: no 5xx, no broken
connection, and every command the service recorded is in bounds.

Examples: ``EXAMPLES_PER_MODEL`` × 25 models + ``EXAMPLES_PER_UNION`` × 3 unions
= 10,500 hypothesis examples (at least 10,000 asserted by ``test_example_count``).
"""

from __future__ import annotations

import json
import types
import typing
from typing import Literal, get_args, get_origin

import pytest
from _bounds import BOUNDS, assert_in_bounds, numbers
from _fake_service import LOOPBACK, unthrottled_app
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, TypeAdapter, ValidationError

from console import protocol
from console.api.routes_world import NewObstacle

EXAMPLES_PER_MODEL = 360
EXAMPLES_PER_UNION = 500
EXAMPLES_THROUGH_REST = 150
EXAMPLES_THROUGH_WS = 150
MIN_TOTAL_EXAMPLES = 10_000

#: Every inbound message model (commands, session messages, stream subscription, parts).
MODELS: list[type[BaseModel]] = sorted(
    {
        *get_args(get_args(protocol.Command)[0]),
        protocol.Auth,
        protocol.LeaseAcquire,
        protocol.LeaseHeartbeat,
        protocol.LeaseRelease,
        protocol.Subscribe,
        protocol.ViaPoint,
        protocol.Point,
    },
    key=lambda m: m.__name__,
)
#: The tagged unions the transports parse with: sockets, ``POST /api/commands``,
#: ``POST /api/obstacles``.
UNIONS = {
    "control_message": protocol.CONTROL_MESSAGE,
    "command": protocol.COMMAND,
    "new_obstacle": TypeAdapter(NewObstacle),
}

counts: dict[str, int] = {}
#: Generation and shrinking only: no example database to read or write per example.
FAST = {
    "suppress_health_check": list(HealthCheck),
    "database": None,
    "phases": [Phase.explicit, Phase.generate, Phase.shrink],
}

SPECIAL_FLOATS = [
    float("nan"),
    float("inf"),
    float("-inf"),
    1e308,
    -1e308,
    1.7976931348623157e308,
    5e-324,
    -0.0,
    50.0,
    50.000000000001,
    -50.000000000001,
    1.0000000001,
    2.0000000001,
    100.0000001,
    3.0000001,
]
HUGE_TEXT = "x" * 100_000
#: Wrong-typed and hostile values, prebuilt: one draw picks one (cheap next to nested draws).
JUNK = [
    *SPECIAL_FLOATS,
    None,
    True,
    False,
    0,
    -1,
    2**63,
    10**400,
    -(10**300),
    "",
    "NaN",
    "nan",
    "inf",
    "-Infinity",
    "1e999",
    "0x10",
    "1_000",
    " 1 ",
    "\x00",
    "é" * 70,
    HUGE_TEXT,
    [],
    {},
    [1.0, 2.0],
    [None],
    {"x": float("nan")},
    {"type": "estop"},
    [[[[[]]]]],
    {"a": {"b": {"c": [float("inf")]}}},
]
#: List lengths around the documented caps (64 vertices, 256 via points) and far beyond.
LONG_LENGTHS = (63, 64, 65, 255, 256, 257, 5_000)

junk = st.sampled_from(JUNK)


def long_lists(item) -> list[list]:
    """Lists of an item model at and past the length caps, valid or with one bad last item.

    Prebuilt: drawing hundreds of items through hypothesis would cost seconds per model.
    """
    good = {n: 0.5 for n, f in item.model_fields.items() if f.is_required() or n == "theta"}
    bad = dict(good, x=float("nan"))
    return [[good] * n for n in LONG_LENGTHS] + [[good] * (n - 1) + [bad] for n in LONG_LENGTHS]


def strategy_for(annotation) -> st.SearchStrategy:
    """Plausible values of ``annotation``, with junk mixed in (any depth)."""
    origin = get_origin(annotation)
    if origin is typing.Annotated:
        return strategy_for(get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*(strategy_for(a) for a in get_args(annotation) if a is not type(None)))
    if origin is Literal:
        return st.one_of(st.sampled_from(get_args(annotation)), junk)
    if origin is list:
        (item,) = get_args(annotation)
        return st.one_of(
            st.lists(strategy_for(item), max_size=3), st.sampled_from(long_lists(item) + JUNK)
        )
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return st.one_of(model_dict(annotation), junk)
    if annotation is bool:
        return st.one_of(st.booleans(), junk)
    if annotation is int:
        return st.one_of(st.integers(-10, 300), junk)
    if annotation is float:
        # in and around every documented range, any float at all, or junk
        return st.one_of(st.floats(-120.0, 120.0), st.floats(-3.5, 3.5), st.floats(), junk)
    if annotation is str:
        return st.one_of(st.text(alphabet="abc_.-019 ", max_size=70), junk)
    raise AssertionError(f"no strategy for {annotation!r}")


def model_dict(model: type[BaseModel]) -> st.SearchStrategy[dict]:
    """Dicts shaped like ``model``: each field plausible or junk, any of them left out
    (required or not), sometimes an unknown key added."""
    fields = {name: strategy_for(f.annotation) for name, f in model.model_fields.items()}
    return st.one_of(
        st.fixed_dictionaries(fields),
        st.fixed_dictionaries({}, optional={**fields, "unknown": junk}),
    )


def check_parse(parse, data) -> None:
    """Parsing ``data`` either fails validation or gives an in-bounds message."""
    try:
        message = parse(data)
    except ValidationError:
        return
    assert_in_bounds(message)


def _is_number(prop: dict) -> bool:
    kinds = [prop.get("type")] + [alt.get("type") for alt in prop.get("anyOf", [])]
    return bool({"number", "integer"} & set(kinds))


def test_bounds_table_names_every_numeric_field():
    numeric = {
        (model.__name__, name)
        for model in MODELS
        for name, prop in model.model_json_schema()["properties"].items()
        if _is_number(prop)
    }
    assert numeric == set(BOUNDS)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_model_refuses_or_bounds(model):
    counts[model.__name__] = 0

    @settings(max_examples=EXAMPLES_PER_MODEL, **FAST)
    @given(data=model_dict(model))
    def run(data):
        counts[model.__name__] += 1
        check_parse(model.model_validate, data)

    run()


@pytest.mark.parametrize("name", UNIONS)
def test_union_refuses_or_bounds(name):
    adapter = UNIONS[name]
    counts[name] = 0
    any_message = st.one_of(*(model_dict(m) for m in MODELS))

    @settings(max_examples=EXAMPLES_PER_UNION, **FAST)
    @given(data=any_message)
    def run(data):
        counts[name] += 1
        check_parse(adapter.validate_python, data)

    run()


def test_example_count():
    assert len(counts) == len(MODELS) + len(UNIONS), "run the whole file"
    assert sum(counts.values()) >= MIN_TOTAL_EXAMPLES, counts


def test_walker_sees_nested_numbers():
    # The bound check must be able to fail: a nested out-of-bound value is found.
    msg = protocol.AddViaPoints.model_construct(
        points=[protocol.ViaPoint.model_construct(x=0.0, y=float("nan"), theta=0.0)]
    )
    assert [p for *_, p in numbers(msg)] == [
        "AddViaPoints.points[0]/ViaPoint.x",
        "AddViaPoints.points[0]/ViaPoint.y",
        "AddViaPoints.points[0]/ViaPoint.theta",
    ]
    with pytest.raises(AssertionError, match="not finite"):
        assert_in_bounds(msg)
    with pytest.raises(AssertionError, match="outside"):
        assert_in_bounds(protocol.Jog.model_construct(vx=1.5, vy=0.0, omega=0.0))


# -- through the server --------------------------------------------------------------------

TOKEN = "fuzz-test-token"
#: REST route for each body model: (method, path).
ROUTES: dict[str, tuple[str, str]] = {
    "AddViaPoints": ("POST", "/api/via-points"),
    "ViaPoint": ("PUT", "/api/via-points/0"),
    "Jog": ("POST", "/api/jog"),
    "AddCircle": ("POST", "/api/obstacles"),
    "AddPolygon": ("POST", "/api/obstacles"),
    "AddWall": ("POST", "/api/obstacles"),
    "Point": ("PUT", "/api/obstacles/o0"),
    "PlannerSettings": ("PUT", "/api/planner-settings"),
    "LoadScenario": ("POST", "/api/scenario"),
    "Execute": ("POST", "/api/execute"),
    "EStop": ("POST", "/api/estop"),
}


@pytest.fixture(scope="module")
def server():
    service, app = unthrottled_app(TOKEN, ws_max_message_bytes=256 * 1024)
    with TestClient(app, base_url=LOOPBACK) as client:
        r = client.post("/api/lease", headers={"Authorization": f"Bearer {TOKEN}"})
        headers = {
            "Authorization": f"Bearer {TOKEN}",
            "X-Lease-Id": r.json()["lease_id"],
            "content-type": "application/json",
        }
        yield service, client, headers


def assert_service_saw_only_valid(service) -> None:
    for command in service.commands:
        assert_in_bounds(command)


def _body_text(data) -> str | None:
    try:
        return json.dumps(data)
    except (ValueError, OverflowError):
        return None


rest_case = st.sampled_from(sorted(ROUTES)).flatmap(
    lambda name: st.tuples(st.just(name), model_dict(next(m for m in MODELS if m.__name__ == name)))
)


@settings(max_examples=EXAMPLES_THROUGH_REST, **FAST)
@given(case=st.one_of(rest_case, st.tuples(st.just("commands"), junk)))
def test_rest_bodies_never_5xx_and_never_reach_the_service_invalid(server, case):
    service, client, headers = server
    name, data = case
    method, path = ROUTES.get(name, ("POST", "/api/commands"))
    text = _body_text(data)
    if text is None or len(text) > 200_000:
        return
    r = client.request(method, path, content=text, headers=headers)
    assert r.status_code < 500, r.text
    assert r.status_code in (200, 400, 409, 413, 422), (r.status_code, r.text)
    if service._estop:
        service._estop, service._mode = False, "idle"
    assert_service_saw_only_valid(service)


@pytest.fixture(scope="module")
def control(server):
    _, client, _ = server
    with client.websocket_connect(f"/ws/control?token={TOKEN}") as ws:
        yield ws


@settings(max_examples=EXAMPLES_THROUGH_WS, **FAST)
@given(data=st.one_of(*(model_dict(m) for m in MODELS), junk))
def test_control_frames_get_one_reply_and_never_reach_the_service_invalid(server, control, data):
    service = server[0]
    text = _body_text(data)
    if text is None or len(text) > 200_000:
        return
    control.send_text(text)
    reply = json.loads(control.receive_text())
    assert reply["type"] in ("ack", "error", "auth_ok", "lease"), reply
    if reply["type"] == "error":
        assert reply["code"] in (400, 401, 409, 413, 422, 429), reply
    if reply["type"] == "error" and reply["code"] == 401:
        pytest.fail(f"the connection would close: {reply}")  # a wrong token in an auth message
    if service._estop:
        service._estop, service._mode = False, "idle"
    assert_service_saw_only_valid(service)
