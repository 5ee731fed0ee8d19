"""Contact is a fault: the truss (bays with the mechanism's width) against the obstacles.

Reference values are closed forms on the straight arm: its bays are the rectangles
|x| <= w/2, i h <= y <= (i + 1) h (w plate width, h bay height), so a circle of radius r
centred at x = w/2 + r - d overlaps by d, and a square pushed in by d overlaps by d.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from console.headless.runner import run_scenario
from console.runtime.clock import VirtualClock
from console.runtime.commands import Home, MoveObstacle, RemoveObstacle, ResetFaults
from console.runtime.contact import ContactMonitor
from console.runtime.controller_config import ControllerConfig
from console.runtime.live import LiveService
from planner.contact import bay_overlaps, bay_triangles, screen_gaps
from planner.mechanism import VGTSpec, chain_forward, plate_nodes
from planner.world import Circle, ConvexPolygon, Linear, Periodic, PlacedWorld, Wall, World

SPEC = VGTSpec.paper()
W, H = SPEC.plate_width, SPEC.bay_height
STRAIGHT = chain_forward(np.tile(SPEC.nominal_legs, (SPEC.n_bays, 1)), SPEC)


def test_bay_triangles_cover_the_straight_bays():
    tri = bay_triangles(STRAIGHT.nodes)
    assert tri.shape == (SPEC.n_bays, 2, 3, 2)
    # the two triangles of a rectangle w x h have area w h / 2 each
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    area = 0.5 * np.abs(e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0])
    np.testing.assert_allclose(area, 0.5 * W * H)


@pytest.mark.parametrize("d", [0.02, 0.001])
def test_circle_pushed_into_a_bay_overlaps_by_its_depth(d):
    r = 0.1
    y = 3.5 * H  # the middle of bay 3
    placed = PlacedWorld.of(Circle("c", (0.5 * W + r - d, y), r))
    depth = bay_overlaps(STRAIGHT.nodes, placed)
    assert depth.shape == (SPEC.n_bays, 1)
    assert depth[3, 0] == pytest.approx(d, abs=1e-12)
    assert np.count_nonzero(depth) == 1  # only bay 3


def test_square_pushed_into_the_left_side_overlaps_by_its_depth():
    d, y = 0.03, 5.5 * H
    x = -0.5 * W + d  # the square's right edge is d inside the left side
    corners = [(x - 0.2, y - 0.05), (x, y - 0.05), (x, y + 0.05), (x - 0.2, y + 0.05)]
    sq = ConvexPolygon("sq", corners)
    depth = bay_overlaps(STRAIGHT.nodes, PlacedWorld.of(sq))
    assert depth[5, 0] == pytest.approx(d, abs=1e-12)
    assert np.count_nonzero(depth) == 1


def test_a_segment_reaching_into_a_bay_overlaps_by_its_reach():
    # a zero-thickness wall square to the arm, 5 cm above the plate between bays 1 and 2,
    # reaching 1 cm into bay 2: the shortest way out is back 1 cm along it
    wall = Wall("w", (0.5 * W - 0.01, 2 * H + 0.05), (1.0, 2 * H + 0.05))
    depth = bay_overlaps(STRAIGHT.nodes, PlacedWorld.of(wall))
    assert depth[2, 0] == pytest.approx(0.01, abs=1e-12)
    assert np.count_nonzero(depth) == 1


def test_a_segment_on_the_plate_between_two_bays_only_touches():
    wall = Wall("w", (0.5 * W - 0.01, 2 * H), (1.0, 2 * H))
    assert not bay_overlaps(STRAIGHT.nodes, PlacedWorld.of(wall)).any()


@pytest.mark.parametrize(
    "shape",
    [
        Circle("c", (0.5 * W + 0.1 + 0.002, 2.2), 0.1),  # 2 mm off the side
        ConvexPolygon("p", [(0.5 * W + 0.001, 1.0), (0.6, 1.0), (0.6, 1.2)]),
        Wall("w", (-0.5 * W - 0.001, 0.5), (-0.5 * W - 0.001, 4.0), thickness=0.0),
        Circle("tip", (0.0, SPEC.length + 0.1 + 1e-4), 0.1),  # just beyond the end plate
    ],
)
def test_near_misses_do_not_overlap(shape):
    assert not bay_overlaps(STRAIGHT.nodes, PlacedWorld.of(shape)).any()


def test_a_sheared_bay_is_tested_as_its_two_triangles():
    # A bay bent hard: its quadrilateral is the union of the two leg triangles; a point just
    # inside one triangle's edge is in contact, one just outside the bay is not.
    legs = np.tile(SPEC.nominal_legs, (SPEC.n_bays, 1))
    legs[0] = (SPEC.side_min + 0.01, SPEC.side_max - 0.01, SPEC.nominal_legs[2])
    chain = chain_forward(legs, SPEC)
    tri = bay_triangles(chain.nodes)[0, 1]  # (BL, TR, TL)
    mid = 0.5 * (tri[0] + tri[2])  # the middle of the left leg BL-TL
    out = np.array([-(tri[2] - tri[0])[1], (tri[2] - tri[0])[0]])  # its outward normal
    out /= np.hypot(*out)
    if np.dot(out, mid - tri[1]) < 0:
        out = -out
    r = 0.05
    touching = PlacedWorld.of(Circle("c", mid + (r - 0.004) * out, r))
    clear = PlacedWorld.of(Circle("c", mid + (r + 0.004) * out, r))
    assert bay_overlaps(chain.nodes, touching)[0, 0] == pytest.approx(0.004, abs=1e-9)
    assert bay_overlaps(chain.nodes, clear)[0, 0] == 0.0


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="PlacedWorld"):
        bay_overlaps(STRAIGHT.nodes, World())
    with pytest.raises(ValueError, match=r"shape \(n_bays \+ 1, 2, 2\)"):
        bay_overlaps(np.zeros((4, 2)), PlacedWorld.of())


# -- in the controller -----------------------------------------------------------------


def live(world: World) -> LiveService:
    config = ControllerConfig.testbed(world, fsm_enabled=False, psm_enabled=False)
    return LiveService(config, VirtualClock())


def contact_faults(snap):
    return [f for f in snap.faults if f.name == "contact"]


def test_an_obstacle_driven_into_the_arm_latches_contact_and_holds():
    # A circle brought against bay 4 from the right, 1 cm into the arm (planners off, so
    # nothing avoids it): the contact fault names the obstacle, the bay and the overlap.
    svc = live(World.static(Circle("rock", (1.0, 4.5 * H), 0.1)))
    snap = svc.advance(0.1)
    assert not contact_faults(snap) and snap.safety != "faulted"
    assert svc.submit(MoveObstacle("rock", (0.5 * W + 0.1 - 0.01, 4.5 * H))).ok
    snap = svc.advance(0.05)
    (fault,) = contact_faults(snap)
    assert fault.source == "obstacle rock" and fault.bays == (4,)
    assert "'rock'" in fault.message and "10.0 mm" in fault.message
    assert snap.safety == "faulted" and snap.mode == "fault"
    assert svc.controller.latch.holding
    assert not svc.submit(Home()).ok  # motion refused while the contact is latched
    assert svc.controller.contact.contacts == 1
    assert svc.controller.contact.max_depth == pytest.approx(0.01, abs=1e-4)


def test_a_near_miss_does_not_latch():
    svc = live(World.static(Circle("rock", (1.0, 4.5 * H), 0.1)))
    assert svc.submit(MoveObstacle("rock", (0.5 * W + 0.1 + 0.003, 4.5 * H))).ok
    snap = svc.advance(0.3)
    assert not contact_faults(snap) and snap.safety != "faulted"
    assert svc.controller.contact.contacts == 0


def test_reset_and_rearm_recover_once_the_obstacle_is_gone():
    svc = live(World.static(Circle("rock", (0.5 * W + 0.09, 2.5 * H), 0.1)))
    snap = svc.advance(0.05)
    assert contact_faults(snap)
    # still touching: a reset latches it again at once
    assert svc.submit(ResetFaults()).ok
    assert contact_faults(svc.advance(0.05))
    assert svc.controller.contact.contacts == 2
    assert svc.submit(RemoveObstacle("rock")).ok
    assert svc.submit(ResetFaults()).ok
    snap = svc.advance(0.05)
    assert not snap.faults and snap.safety == "held"
    assert svc.submit(Home()).ok  # a motion command re-arms the arm
    snap = svc.advance(0.05)
    assert snap.safety == "armed" and not snap.faults


def test_the_run_summary_records_contacts_and_the_deepest_overlap():
    text = """
[scenario]
name = "contact"
duration = 1.0
allow_refused = true
[planner]
fsm = false
psm = false
[[obstacles]]
kind = "circle"
id = "ram"
center = [0.6, 1.708]
radius = 0.10
[obstacles.motion]
kind = "linear"
velocity = [-0.5, 0.0]
start_time = 0.0
stop_time = 0.7
"""
    # The circle's near edge is at x = 0.5 - 0.5 t until it stops: at t = 0.74 it rests at
    # x = 0.13, 2 cm inside the arm's right side (x = w/2 = 0.15); stopped at t = 0.6 it
    # stays 5 cm clear.
    text = text.replace("stop_time = 0.7", "stop_time = 0.74")
    summary = run_scenario(text)
    assert summary.contacts == 1
    assert summary.max_contact_depth == pytest.approx(0.02, abs=2e-3)
    assert any(f.startswith("contact (obstacle ram)") for f in summary.faults)
    assert "contacts 1, deepest overlap" in summary.text()
    clear = run_scenario(text.replace("stop_time = 0.74", "stop_time = 0.6"))
    assert clear.contacts == 0 and clear.max_contact_depth == 0.0


# -- skipping the test while nothing can have changed ------------------------------------
#
# The monitor skips the test on cycles where neither the arm nor the obstacles moved far
# enough since the last clear test to close its clearance (console.runtime.contact). The
# reference is the same monitor testing every cycle (skip=False: the screen and, for the
# pairs it keeps, the exact test, each cycle): both must latch the same faults on the
# same cycles.


class Recorder:
    """Stands for the safety latch: records every latch with the cycle it happened on."""

    def __init__(self):
        self.cycle = 0
        self.events = []
        self.faults = set()

    def latch(self, name, source, message, bays):
        self.faults.add((name, source))
        self.events.append((self.cycle, source, bays, message))

    def latched(self, name, source):
        return (name, source) in self.faults


def monitors():
    """(skipping monitor, its recorder), (every-cycle monitor, its recorder)."""
    out = []
    for skip in (True, False):
        rec = Recorder()
        out.append((ContactMonitor(SPEC, rec.latch, rec.latched, skip=skip), rec))
    return out


def run_both(legs_at, world, n_cycles, dt=0.002, readback=0.0, seed=0):
    """Both monitors on the arm of ``legs_at(t)`` (n_bays, 3) m (true legs; the measured
    ones ``readback`` m of noise off) in ``world`` for ``n_cycles`` fast cycles."""
    rng = np.random.default_rng(seed)
    (fast, fast_rec), (ref, ref_rec) = monitors()
    for k in range(n_cycles):
        t = k * dt
        true_legs = legs_at(t)
        measured = true_legs + readback * rng.standard_normal(true_legs.shape)
        chain = chain_forward(measured, SPEC)
        placed = world.at(t)
        fast_rec.cycle = ref_rec.cycle = k
        kind, skips = fast.certificate, fast.skips
        got = fast.check(chain, true_legs, placed)
        want = ref.check(chain, true_legs, placed)
        if got is not None:  # when it tests, it finds what the every-cycle test finds
            np.testing.assert_array_equal(got, want)
        else:  # a skip (or nothing near): no overlap
            assert want is None or not want.any(), k
        if fast.skips > skips and kind == "screened":  # the screen would keep no pair
            assert want is None, k
    assert fast.max_depth == ref.max_depth and fast.contacts == ref.contacts
    return fast, fast_rec.events, ref_rec.events


def straight_legs(t):
    return np.tile(SPEC.nominal_legs, (SPEC.n_bays, 1))


@pytest.mark.parametrize("speed", [0.5, 5.0, 50.0])
def test_an_obstacle_driven_straight_in_is_caught_on_the_cycle_it_touches(speed):
    # A circle 40 cm off the right side of bay 6 runs straight at the arm and on through
    # it. It first touches when its near edge reaches x = w/2: at t = 0.4 m / speed; the
    # first cycle at or after that is where the every-cycle test latches. At 50 m/s it
    # moves 10 cm per cycle: farther than any clearance the monitor could have kept.
    r, y = 0.1, 6.5 * H
    x0 = 0.5 * W + 0.4 + r
    world = World.of((Circle("ram", (x0, y), r), Linear((0.0, 0.0), (-speed, 0.0))))
    dt = 0.002
    n = int(0.5 / speed / dt) + 5
    fast, got, want = run_both(straight_legs, world, n, dt)
    first = int(np.ceil((0.4 / speed) / dt - 1e-9))
    first += (x0 - r - speed * first * dt) >= 0.5 * W  # exactly touching is no overlap
    assert [e[0] for e in want] == [first]
    assert got == want
    assert want[0][2] == (6,)
    if speed == 0.5:  # the approach took 400 cycles: most of them were skipped
        assert fast.skips > 0.8 * first


def test_an_obstacle_moved_by_the_operator_into_the_arm_is_caught_at_once():
    # The operator holds the circle 30 cm off, then (in one step) 2 cm into bay 2.
    r, y = 0.1, 2.5 * H
    far, into = (0.5 * W + 0.3 + r, y), (0.5 * W + r - 0.02, y)
    base = World.of(Circle("rock", (0.0, 0.0), r))
    (fast, fast_rec), (ref, ref_rec) = monitors()
    legs = straight_legs(0.0)
    for k, where in enumerate([far] * 20 + [into] * 3):
        placed = base.with_moved("rock", where).at(k * 0.002)
        fast_rec.cycle = ref_rec.cycle = k
        fast.check(STRAIGHT, legs, placed)
        ref.check(STRAIGHT, legs, placed)
    assert fast.skips >= 18  # the far cycles after the first were skipped
    assert [e[0] for e in ref_rec.events] == [20]
    assert fast_rec.events == ref_rec.events
    assert fast.max_depth == pytest.approx(0.02, abs=1e-12)


def test_an_arm_bending_into_a_static_obstacle_is_caught_on_the_cycle_it_touches():
    # The arm bends to the right (every bay's left leg lengthening, the right one
    # shortening) into a circle held beside bay 8; the measured legs are a few µm off.
    lo, hi = SPEC.side_min + 0.01, SPEC.side_max - 0.01

    def legs_at(t):
        legs = straight_legs(t).copy()
        a = min(t / 0.6, 1.0) * 0.5 * (hi - lo)
        legs[:, 0] += a
        legs[:, 1] -= a
        return legs

    world = World.static(Circle("post", (0.5 * W + 0.1 + 0.45, 8.5 * H), 0.1))
    fast, got, want = run_both(legs_at, world, 400, readback=3e-6)
    assert want, "the arm reaches the post"
    assert got == want
    assert fast.skips > 50 and fast.exact_tests > 0


def random_world(rng, n=4):
    """Obstacles around the arm running at it at up to 3 m/s (6 mm per 2 ms cycle) or
    swinging across it."""
    items = []
    for i in range(n):
        y = rng.uniform(0.3, 4.6)
        side = rng.choice([-1.0, 1.0])
        x = side * rng.uniform(0.25, 0.7)
        kind = i % 3
        if kind == 0:
            shape = Circle(f"c{i}", (x, y), rng.uniform(0.05, 0.15))
        elif kind == 1:
            ang = np.linspace(0, 2 * np.pi, 5, endpoint=False) + rng.uniform(0, 1)
            shape = ConvexPolygon(f"p{i}", np.c_[x + 0.08 * np.cos(ang), y + 0.08 * np.sin(ang)])
        else:
            d = rng.uniform(-0.3, 0.3, 2)
            shape = Wall(f"w{i}", (x, y), (x + d[0], y + d[1]), thickness=0.02 * (i % 2))
        if rng.uniform() < 0.7:
            speed = rng.uniform(0.05, 3.0)
            motion = Linear((0.0, 0.0), (-side * speed, rng.uniform(-0.2, 0.2)),
                            start_time=rng.uniform(0.0, 0.3))  # fmt: skip
        else:
            motion = Periodic((0.0, 0.0), (-side * rng.uniform(0.1, 0.4), 0.05),
                              rng.uniform(0.3, 1.5))  # fmt: skip
        items.append((shape, motion))
    return World.of(*items)


@pytest.mark.parametrize("seed", range(6))
def test_skipping_latches_what_testing_every_cycle_latches_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    world = random_world(rng)
    amp = rng.uniform(0.0, 0.04, (SPEC.n_bays, 3))  # m: the legs swing (within strokes)
    omega, phase = rng.uniform(2.0, 12.0, (SPEC.n_bays, 3)), rng.uniform(0, 6.3, (SPEC.n_bays, 3))

    def legs_at(t):
        return straight_legs(t) + amp * np.sin(omega * t + phase)

    fast, got, want = run_both(legs_at, world, 300, readback=3e-6, seed=seed)
    assert got == want
    assert fast.skips > 0


@pytest.mark.parametrize("readback", [3e-6, 1e-3])
@pytest.mark.parametrize("seed", range(4))
def test_skipping_holds_for_an_arm_jerking_beside_obstacles_at_the_screen_margin(seed, readback):
    # Obstacles rest 3-8 cm off the straight arm's sides (about where the screen starts
    # keeping them) while every leg takes random steps of ~0.2 mm per cycle, bending and
    # twisting the bays: the certificates are used up to their limits, and a bound too
    # loose in any term lets a skip through where the every-cycle screen keeps a pair or
    # the exact test finds an overlap.
    rng = np.random.default_rng(100 + seed)
    shapes = []
    for i in range(4):
        side, y = (-1.0) ** i, rng.uniform(0.5, 4.5)
        gap, r = rng.uniform(0.03, 0.08), rng.uniform(0.05, 0.15)
        if i % 2:
            shapes.append(Circle(f"c{i}", (side * (0.5 * W + gap + r), y), r))
        else:
            x = side * (0.5 * W + gap)
            shapes.append(Wall(f"w{i}", (x, y - 0.2), (x + side * 0.1, y + 0.2)))
    world = World.static(*shapes)
    lo = np.array([SPEC.side_min, SPEC.side_min, SPEC.diagonal_min]) + 0.01
    hi = np.array([SPEC.side_max, SPEC.side_max, SPEC.diagonal_max]) - 0.01
    walk = [straight_legs(0.0)]
    for _ in range(300):
        walk.append(np.clip(walk[-1] + 2e-4 * rng.standard_normal(walk[-1].shape), lo, hi))

    def legs_at(t):
        return walk[round(t / 0.002)]

    fast, got, want = run_both(legs_at, world, 300, readback=readback, seed=seed)
    assert got == want
    assert fast.skips > 20


def test_a_plate_turning_about_its_centre_counts_as_motion():
    # The measured tip plate turns about its own centre (its frame's position fixed): its
    # corners swing, the last bay's upper half reaches farther, and a circle resting
    # 3 mm beyond the screen's reach above it is kept once the plate has turned ~0.1 rad.
    # A skip on a screened certificate must never hide that from the screen.
    def measured(theta):
        f = STRAIGHT.frames.copy()
        f[-1, 2] += theta
        return SimpleNamespace(frames=f, nodes=plate_nodes(f, SPEC))

    above = Circle("lid", (0.0, SPEC.length + 0.5), 0.1)
    gap0 = screen_gaps(STRAIGHT.nodes, PlacedWorld.of(above), 0.01)[-1, 0]
    placed = PlacedWorld.of(Circle("lid", (0.0, SPEC.length + 0.5 - gap0 + 0.003), 0.1))
    (fast, _), (ref, _) = monitors()
    legs = straight_legs(0.0)
    kept = 0
    for k in range(200):
        chain = measured(-0.002 * k)  # clockwise: the right corner rises
        kind, skips = fast.certificate, fast.skips
        fast.check(chain, legs, placed)
        want = ref.check(chain, legs, placed)
        kept += want is not None
        if fast.skips > skips and kind == "screened":
            assert want is None, k
    assert 0 < kept < 200 and fast.skips > 0


def test_an_arm_stretching_into_an_obstacle_beyond_its_tip_is_caught_on_the_cycle_it_touches():
    # Every bay lengthens (straight: sides h, diagonal sqrt(h^2 + w^2)) from 0.45 m to
    # 0.55 m in 0.4 s, the tip rising 1 m into a circle 0.5 m above its start.
    def legs_at(t):
        h = 0.45 + 0.1 * min(t / 0.4, 1.0)
        return np.tile([h, h, np.hypot(h, W)], (SPEC.n_bays, 1))

    y_tip = SPEC.n_bays * 0.45
    world = World.static(Circle("ceiling", (0.0, y_tip + 0.5 + 0.2), 0.2))
    fast, got, want = run_both(legs_at, world, 250, readback=3e-6)
    assert [e[0] for e in want] and want[0][2] == (SPEC.n_bays - 1,)
    assert got == want
    assert fast.skips > 20
