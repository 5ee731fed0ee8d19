"""Contact is a fault: the truss (bays with the mechanism's width) against the obstacles.

Reference values are closed forms on the straight arm: its bays are the rectangles
|x| <= w/2, i h <= y <= (i + 1) h (w plate width, h bay height), so a circle of radius r
centred at x = w/2 + r - d overlaps by d, and a square pushed in by d overlaps by d.
"""

import numpy as np
import pytest

from console.headless.runner import run_scenario
from console.runtime.clock import VirtualClock
from console.runtime.commands import Home, MoveObstacle, RemoveObstacle, ResetFaults
from console.runtime.controller_config import ControllerConfig
from console.runtime.live import LiveService
from planner.contact import bay_overlaps, bay_triangles
from planner.mechanism import VGTSpec, chain_forward
from planner.world import Circle, ConvexPolygon, PlacedWorld, Wall, World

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
