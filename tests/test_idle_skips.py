"""Work skipped at rest gives the bits computing it gives: each skip against its computation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from console.runtime.clock import VirtualClock
from console.runtime.commands import AddViaPoints, Execute
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.runtime.plan_memo import PlanMemo, exact_key
from console.runtime.publisher import build_snapshot
from console.runtime.sensing import Polled
from planner.pose import Pose
from planner.world import Circle, World


def _record(svc: LiveService) -> list:
    """Every fast cycle's outputs as bytes: measured and true legs, commands, reference,
    the commanded curve, the FSM's factors and the target."""
    ctl, out = svc.controller, []

    def on_frame(f) -> None:
        out.append(b"".join(np.ascontiguousarray(a, dtype=float).tobytes() for a in (
            f.chain.legs, f.true_legs, f.legs_cmd, f.reference, f.modified, f.target,
            ctl.fsm_state.a, ctl.fsm_state.a_rest, f.psm_amplitudes)))  # fmt: skip

    ctl.subscribe(on_frame)
    return out


def _run(memo: bool, world: World | None = None) -> tuple[list, PlanMemo]:
    svc = LiveService(ControllerConfig.testbed(world), VirtualClock())
    svc.controller.plans.enabled = memo
    rec = _record(svc)
    svc.advance(2.0)  # at rest: after a second the FSM's factors cycle through four values
    assert svc.submit(AddViaPoints(points=[Pose(0.3, 4.75, 0.1)])).ok
    assert svc.submit(Execute()).ok
    svc.advance(1.0)  # moving, then at rest with an offset that decays: no job comes back
    return rec, svc.controller.plans


@pytest.mark.parametrize("world", [None, World.static(Circle("c", (0.8, 3.5), 0.1))],
                         ids=["empty", "an obstacle"])  # fmt: skip
def test_remembered_slow_plans_give_every_cycle_the_bits_planning_gives(world):
    computed, off = _run(False, world)
    remembered, on = _run(True, world)
    assert off.hits == 0 and off.misses > 100
    assert on.hits > 40  # at rest the jobs come back
    assert on.misses > 100  # the motion planned anew
    assert len(remembered) == len(computed) >= 1500  # 500 fast cycles a second
    first = next(
        (k for k, (a, b) in enumerate(zip(remembered, computed, strict=True)) if a != b), None
    )
    assert first is None, f"fast cycle {first} differs"


def test_exact_key_tells_apart_what_compares_equal_but_differs_in_bits():
    assert exact_key(0.0) != exact_key(-0.0)  # equal as floats, not as bits
    assert exact_key(np.array([0.0])) != exact_key(np.array([-0.0]))
    assert exact_key(np.zeros(2)) != exact_key(np.zeros((2, 1)))  # same bytes, shapes differ
    assert exact_key(np.zeros(2)) != exact_key(np.zeros(2, dtype=np.float32).view(np.int32))
    assert exact_key(1) != exact_key(1.0) != exact_key(True)
    assert exact_key(Pose(1.0, 2.0, 3.0)) == exact_key(Pose(1.0, 2.0, 3.0))
    assert exact_key(Pose(1.0, 2.0, 0.0)) != exact_key(Pose(1.0, 2.0, -0.0))
    assert exact_key((1.0, 2.0, 3.0)) != exact_key(Pose(1.0, 2.0, 3.0))  # types differ
    a, b = object(), object()
    assert exact_key(a) == exact_key(a) != exact_key(b)  # other objects: by identity


def test_exact_key_remembers_only_values_nothing_can_change():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Holder:
        x: np.ndarray
        y: float

    pose = Pose(1.0, 2.0, 3.0)
    assert exact_key(pose) is exact_key(pose)  # remembered for the object
    assert exact_key(pose) == exact_key(Pose(1.0, 2.0, 3.0))  # the key computing gives
    frozen = np.array([1.0, 2.0])
    frozen.setflags(write=False)
    held = Holder(frozen, 0.5)
    assert exact_key(held) is exact_key(held)  # a read-only array that owns its data
    writable = Holder(np.array([1.0, 2.0]), 0.5)
    before = exact_key(writable)
    writable.x[0] = -1.0  # a writable array may change: its key is computed each time
    assert exact_key(writable) != before
    assert exact_key(writable) == exact_key(Holder(np.array([-1.0, 2.0]), 0.5))
    view = np.zeros(4)[:2]
    view.setflags(write=False)  # read-only, but its base can still be written
    on_view = Holder(view, 0.5)
    assert exact_key(on_view) is not exact_key(on_view)  # not remembered


def test_plan_memo_answers_a_job_of_the_same_bits_and_plans_any_other():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Job:
        x: np.ndarray
        config: object

    calls = []

    def plan(job, between):
        calls.append(job)
        return ("result", float(job.x.sum()))

    memo, config = PlanMemo(plan, size=2), object()
    r1 = memo.plan(Job(np.array([1.0, 2.0]), config), lambda: None)
    r2 = memo.plan(Job(np.array([1.0, 2.0]), config), lambda: None)  # equal bits: remembered
    assert r2 is r1 and len(calls) == 1
    memo.plan(Job(np.array([1.0, 2.0]), object()), lambda: None)  # another config object
    memo.plan(Job(np.array([1.0, -0.0]), config), lambda: None)
    assert len(calls) == 3 and (memo.hits, memo.misses) == (1, 3)
    memo.plan(Job(np.array([1.0, 2.0]), config), lambda: None)  # pushed out (size 2)
    assert len(calls) == 4
    with pytest.raises(ValueError, match="`size` to be an integer >= 1"):
        PlanMemo(plan, size=0)


def test_an_empty_world_skips_the_contact_screen_without_building_the_arm_nodes():
    from console.runtime.contact import ContactMonitor
    from planner.mechanism import VGTSpec

    class Chain:  # the arm's nodes cost a forward pass: an empty world needs none
        @property
        def nodes(self):
            raise AssertionError("nodes computed for an empty world")

    spec = VGTSpec.paper()
    latched = []
    monitor = ContactMonitor(spec, lambda *a: latched.append(a), lambda name, src: False)
    placed = World().at(0.0)
    for _ in range(3):
        assert monitor.check(Chain(), np.tile(spec.nominal_legs, spec.n_bays), placed) is None
    assert monitor.tests == 3 and not latched and monitor.certificate is None


def test_one_part_of_distinct_sensors_is_kept_as_is_and_repeated_ones_keep_the_newest():
    part = Polled(np.array([4, 1, 7]), np.array([1.0, np.inf, 2.0]), np.array([1, 0, 1], bool))
    assert Polled.newest([part]) is part
    again = Polled(np.array([4, 1, 4]), np.array([1.0, np.inf, 3.0]), np.array([1, 0, 0], bool))
    got = Polled.newest([again])
    order = np.argsort(got.rows)
    assert got.rows[order].tolist() == [1, 4]
    assert got.ranges[order].tolist() == [np.inf, 3.0]  # the later reading of sensor 4
    assert got.detected[order].tolist() == [False, False]


def test_an_empty_obstacle_map_gives_the_table_the_map_gives():
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    ctl = svc.controller
    memory = ctl.memory
    assert memory.enabled and len(memory.map) == 0
    shared, computed = ctl.frame.obstacle_map, memory.table()
    assert shared.shape == computed.shape == (0, 3) and shared.dtype == computed.dtype
    assert not shared.flags.writeable
    memory.configure(enabled=False)
    svc.advance(0.01)
    assert ctl.frame.obstacle_map is None is memory.table()


def _map_frames(enabled: bool) -> list:
    """Every fast cycle's frame of §5-like obstacles in front of the arm, map on or off."""
    world = World.static(Circle("a", (0.27, 1.7), 0.1), Circle("b", (-0.27, 3.66), 0.1))
    svc = LiveService(replace(ControllerConfig.testbed(world), obstacle_map=enabled),
                      VirtualClock())  # fmt: skip
    frames, tables = [], []

    def on_frame(f) -> None:
        frames.append(f)
        tables.append(None if not enabled else ctl.memory.table())  # the map, computed now

    ctl = svc.controller
    ctl.subscribe(on_frame)
    svc.advance(0.6)
    return frames, tables


def test_a_frame_builds_the_obstacle_map_table_its_cycle_had():
    frames, tables = _map_frames(True)
    assert len(frames) >= 300 and max(t.shape[0] for t in tables) > 0  # the map held points
    for k, (f, table) in enumerate(zip(frames, tables, strict=True)):  # read afterwards
        got = f.obstacle_map
        assert got.tobytes() == table.tobytes() and got.shape == table.shape, f"cycle {k}"
        assert got is f.obstacle_map and not got.flags.writeable  # built once, read-only
    snap = build_snapshot(frames[-1])
    assert snap.obstacle_map.tobytes() == tables[-1].tobytes()
    frames, _ = _map_frames(False)
    assert all(f.obstacle_map is None for f in frames)
