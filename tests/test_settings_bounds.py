"""Planner settings at the ends of their ranges: what the schema accepts, the planner and the
running loops accept; what it refuses is a 422 naming the field and the bound.

Regression: ``PUT /api/planner-settings {"fsm_push_gain": 0}`` was accepted by the schema
(``ge=0``) but refused by ``FSMConfig`` (``push_gain > 0``) inside the fast tick, which
stopped the control loops for good.

The ranges written here are the documented ones (docs/API.md), not read from the code:
fsm_push_gain in (0, 100], psm_push_rate in [0, 10] m/s, safety_distance in (0, 3] m.
"""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from console.api import create_app
from console.control.wire import to_domain
from console.protocol import COMMAND, SETTING_BOUNDS, PlannerSettings
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.settings import ConsoleSettings
from planner.bounds import Bounds
from planner.fsm import FSM_BOUNDS, FSMConfig
from planner.psm import IR_PUSH_BOUNDS, IRPushModel
from planner.world import Circle, MovingObstacle, Static, World

#: Base URL of the in-process client: the app answers loopback Host names only.
LOOPBACK = "http://127.0.0.1"

TOKEN = "settings-bounds-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

#: field -> (low, high, low inclusive); high is inclusive for all three (docs/API.md).
DOCUMENTED = {
    "fsm_push_gain": (0.0, 100.0, False),
    "psm_push_rate": (0.0, 10.0, True),
    "safety_distance": (0.0, 3.0, False),
}
#: The planner config each setting builds (value -> constructor call that must not raise).
PLANNER = {
    "fsm_push_gain": lambda v: FSMConfig(push_gain=v),
    "psm_push_rate": lambda v: IRPushModel(growth_rate=v),
    "safety_distance": lambda v: FSMConfig(safe_distance=v),
}


def _inside(field: str) -> list[float]:
    """The extreme values the schema must accept: inclusive ends, and the next float inside
    an exclusive end."""
    low, high, low_inclusive = DOCUMENTED[field]
    return [low if low_inclusive else math.nextafter(low, math.inf), high]


def _outside(field: str) -> list[tuple[float, float]]:
    """(value, the bound it breaks): the next float outside each end."""
    low, high, low_inclusive = DOCUMENTED[field]
    below = low if not low_inclusive else math.nextafter(low, -math.inf)
    return [(below, low), (math.nextafter(high, math.inf), high)]


INSIDE = [(f, v) for f in DOCUMENTED for v in _inside(f)]
OUTSIDE = [(f, v, b) for f in DOCUMENTED for v, b in _outside(f)]


def _world() -> World:
    # A circle beside bay 5: IR sensor 10 (ir-5R) detects it and sonar 24 (us-5R) reads it
    # inside the testbed's safety distance, so the PSM push and the FSM both act.
    return World((MovingObstacle(Circle("c", (0.3, 2.684), 0.1), Static()),))


def _service() -> LiveService:
    svc = LiveService(ControllerConfig.testbed(_world()), VirtualClock())
    svc.advance(0.1)
    snap = svc.snapshot()
    assert 10 in snap.psm_active and 24 in snap.fsm_active  # the planners are working
    return svc


def _assert_cycling(svc: LiveService, before: int, seconds: float) -> None:
    snap = svc.advance(seconds)  # a tick that raised would raise here
    fast_hz = svc.controller.config.fast_hz
    assert snap.cycle - before >= math.floor(seconds * fast_hz)
    assert snap.mode not in ("fault", "estop"), snap.mode
    assert snap.faults == () and not svc.crashed, snap.faults


# -- the planner's bounds are the ones it checks ------------------------------------------


def _probe(b: Bounds) -> tuple[list[float], list[float]]:
    """(values inside, values outside) at both ends of ``b``."""
    inside, outside = [], []
    for end, inclusive, inward in ((b.low, b.low_inclusive, math.inf),
                                   (b.high, b.high_inclusive, -math.inf)):  # fmt: skip
        if inclusive:
            inside.append(end)
            if math.isfinite(end):
                outside.append(math.nextafter(end, -inward))
        else:
            outside.append(end)
            inside.append(math.nextafter(end, inward))
    return inside, outside


CONFIG_FIELDS = [(FSMConfig, name, b) for name, b in FSM_BOUNDS.items()] + [
    (IRPushModel, name, b) for name, b in IR_PUSH_BOUNDS.items()
]


@pytest.mark.parametrize(("cls", "name", "bounds"), CONFIG_FIELDS, ids=lambda x: str(x))
def test_each_config_field_accepts_its_bounds_and_refuses_just_outside(cls, name, bounds):
    kwargs = {"relax_rate": None} if name == "relax_time_constant" else {}
    inside, outside = _probe(bounds)
    for v in inside:
        assert getattr(cls(**kwargs, **{name: v}), name) == v
    for v in [*outside, math.nan]:
        with pytest.raises(ValueError, match=f"`{name}`"):
            cls(**kwargs, **{name: v})


def test_bounds_value():
    unit = Bounds(0.0, 1.0, low_inclusive=False)
    values = (0.0, 5e-324, 1.0, math.nextafter(1.0, 2.0), math.nan, True, "0.5")
    assert [unit.contains(v) for v in values] == [False, True, True, False, False, False, False]
    assert unit.describe() == "a number in (0, 1]"
    assert Bounds.positive().describe() == "a finite number > 0"
    assert Bounds.non_negative().describe() == "a finite number >= 0"
    assert Bounds.positive(allow_inf=True).describe() == "a number > 0 (inf allowed)"
    assert Bounds.positive(allow_inf=True).contains(math.inf)
    assert not Bounds.positive().contains(math.inf)
    assert Bounds.positive().capped(3.0) == Bounds(0.0, 3.0, False, True)
    assert unit.capped(2.0) is unit
    with pytest.raises(ValueError, match=r"Expected `spring` to be a number in \(0, 1\], got 0"):
        unit.check("spring", 0)
    with pytest.raises(ValueError, match="`low` <= `high`"):
        Bounds(1.0, 0.0)


# -- what the schema accepts, the planner accepts -----------------------------------------


@pytest.mark.parametrize("field", DOCUMENTED)
def test_schema_range_is_the_documented_one_and_within_the_planners(field):
    low, high, low_inclusive = DOCUMENTED[field]
    assert SETTING_BOUNDS[field] == Bounds(low, high, low_inclusive, True)
    for v in _inside(field):
        assert getattr(PlannerSettings(**{field: v}), field) == v
        PLANNER[field](v)  # the planner builds its config from it
    below, _ = _outside(field)[0]
    with pytest.raises(ValueError):  # at the low end the planner's bound is the schema's
        PLANNER[field](below)


@pytest.mark.parametrize(("field", "value", "bound"), OUTSIDE, ids=str)
def test_just_outside_is_a_validation_error_naming_field_and_bound(field, value, bound):
    with pytest.raises(ValidationError) as info:
        COMMAND.validate_python({"type": "planner_settings", field: value})
    errors = info.value.errors()
    assert len(errors) == 1
    assert errors[0]["loc"][-1] == field
    assert f"{bound:g}" in errors[0]["msg"], errors[0]["msg"]


def test_openapi_states_the_bounds():
    app = create_app(LiveService(clock=VirtualClock()), ConsoleSettings(token=TOKEN))
    props = app.openapi()["components"]["schemas"]["PlannerSettings"]["properties"]
    gain = props["fsm_push_gain"]["anyOf"][0]
    assert gain["exclusiveMinimum"] == 0.0 and gain["maximum"] == 100.0
    assert "minimum" not in gain
    rate = props["psm_push_rate"]["anyOf"][0]
    assert rate["minimum"] == 0.0 and rate["maximum"] == 10.0
    dist = props["safety_distance"]["anyOf"][0]
    assert dist["exclusiveMinimum"] == 0.0 and dist["maximum"] == 3.0


# -- the running loops take every accepted value ------------------------------------------


@pytest.mark.parametrize(("field", "value"), INSIDE, ids=str)
def test_extreme_setting_keeps_the_loops_cycling(field, value):
    svc = _service()
    before = svc.snapshot().cycle
    ack = svc.submit(to_domain(COMMAND.validate_python({"type": "planner_settings", field: value})))
    assert ack.ok, ack.message
    _assert_cycling(svc, before, 0.5)
    assert svc.snapshot().settings[field] == value


@pytest.mark.parametrize("end", [0, 1], ids=["low", "high"])
def test_all_settings_at_one_end_together_keep_the_loops_cycling(end):
    svc = _service()
    before = svc.snapshot().cycle
    values = {f: _inside(f)[end] for f in DOCUMENTED}
    assert svc.submit(to_domain(PlannerSettings(**values))).ok
    _assert_cycling(svc, before, 0.5)
    settings = svc.snapshot().settings
    assert {f: settings[f] for f in values} == values


def test_zero_psm_push_rate_holds_the_push_exactly():
    # Zero growth is "no growth" (planner.psm.IRPushModel): while sensor 10 keeps detecting,
    # A <- min(cap, A + 0 dt) = A, bit for bit (a tiny positive floor would still grow it).
    svc = _service()
    held = svc.snapshot().psm_amplitudes.copy()
    assert held.max() > 0.0
    # the FSM off, so that the arm does not deform away from the circle and sensor 10
    # keeps detecting (the default FSM clears it within the 0.5 s)
    assert svc.submit(to_domain(PlannerSettings(psm_push_rate=0.0, fsm=False))).ok
    snap = svc.advance(0.5)
    assert 10 in snap.psm_active
    assert snap.psm_amplitudes.tolist() == held.tolist()


# -- through the REST app -----------------------------------------------------------------


def test_rest_fsm_push_gain_zero_is_422_naming_the_bound_and_the_loops_go_on():
    svc = _service()
    settings = ConsoleSettings(token=TOKEN, line_enabled=False, lease_timeout_s=30.0)
    with TestClient(create_app(svc, settings), base_url=LOOPBACK) as client:
        r = client.post("/api/lease", headers=AUTH)
        assert r.status_code == 200, r.text
        headers = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
        before = svc.snapshot().cycle
        r = client.put("/api/planner-settings", json={"fsm_push_gain": 0}, headers=headers)
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["loc"] == ["body", "fsm_push_gain"]
        assert err["msg"] == "Input should be greater than 0"
        _assert_cycling(svc, before, 0.5)
        assert svc.snapshot().settings["fsm_push_gain"] == 0.05  # unchanged (the default)
        r = client.put("/api/planner-settings", json={"fsm_push_gain": 5e-324}, headers=headers)
        assert r.status_code == 200 and r.json()["ok"], r.text
        _assert_cycling(svc, svc.snapshot().cycle, 0.5)
        assert client.get("/api/planner-settings").json()["fsm_push_gain"] == 5e-324
