"""Sensor layout, poses on the backbone, and the ultrasonic / infrared measurement models.

References: the paper's figures (§4.2: 20 IR, 11 US, +24 IR; 0.10–2.5 m, 2%, 4 in),
closed-form arc kinematics, and binomial / Gaussian sampling bounds for the seeded noise.
"""

import math

import numpy as np
import pytest

from planner.backbone import Backbone
from planner.sensors import (
    IR_THRESHOLD,
    SensorArray,
    SensorSpec,
    sensor_poses,
    validate_layout,
)
from planner.sensors import testbed_layout as layout
from planner.world import Circle, PlacedWorld, Wall, World

L = 4.88
STRAIGHT = Backbone.straight(L)


def right_wall(x, name="wall"):
    """A wall parallel to the straight backbone at lateral distance x (m)."""
    return PlacedWorld.of(Wall(name, (x, -1.0), (x, L + 1.0)))


def bank(kind, n=200, **kw):
    """n sensors of one kind on side +1 spread along the straight backbone."""
    make = SensorSpec.ultrasonic if kind == "us" else SensorSpec.infrared
    return SensorArray.from_specs(
        [make(i, s, 1, **kw) for i, s in enumerate(np.linspace(0.5, 4.4, n))], L
    )


# -- layout -------------------------------------------------------------------------------


def test_testbed_layout_counts_ids_and_sides():
    specs = layout()
    ir = [s for s in specs if s.kind == "ir"]
    us = [s for s in specs if s.kind == "us"]
    assert (len(ir), len(us)) == (20, 11)
    assert [s.id for s in ir] == list(range(20))
    assert [s.id for s in us] == list(range(20, 31))
    bay = L / 10
    for i in range(10):  # two IR per bay, at the mid-station, facing out on either side
        pair = ir[2 * i : 2 * i + 2]
        assert [p.side for p in pair] == [1, -1]
        assert all(p.s == pytest.approx((i + 0.5) * bay) for p in pair)
        assert all(p.threshold == pytest.approx(0.1016) for p in pair)
    # five US pairs on alternate bays (1, 3, 5, 7, 9), facing outward, plus one at the front
    for j, b in enumerate((1, 3, 5, 7, 9)):
        pair = us[2 * j : 2 * j + 2]
        assert [p.side for p in pair] == [1, -1]
        assert all(p.s == pytest.approx((b + 0.5) * bay) for p in pair)
    assert (us[-1].side, us[-1].s, us[-1].id) == ("front", pytest.approx(L), 30)
    assert all(u.min_range == 0.10 and u.max_range == 2.5 and u.accuracy == 0.02 for u in us)
    assert all(u.half_angle == pytest.approx(math.radians(10)) for u in us)
    assert all(i.half_angle < us[0].half_angle for i in ir)  # the IR cone is narrower
    assert len({s.name for s in specs}) == len(specs)


def test_extra_ir_adds_two_per_bay_and_four_at_the_front():
    specs = layout(extra_ir=True)
    extra = [s for s in specs if s.id >= 31]
    assert len(specs) == 55 and len(extra) == 24
    assert all(s.kind == "ir" for s in extra)
    assert [s.id for s in extra] == list(range(31, 55))
    on_bays, front = extra[:20], extra[20:]
    for i in range(10):
        assert [p.side for p in on_bays[2 * i : 2 * i + 2]] == [1, -1]
        assert all(p.s == pytest.approx(i * L / 10) for p in on_bays[2 * i : 2 * i + 2])
    assert all(f.side == "front" and f.s == pytest.approx(L) for f in front)
    np.testing.assert_allclose(
        [math.degrees(f.mount_angle) for f in front], [-22.5, -7.5, 7.5, 22.5]
    )
    assert sum(s.kind == "ir" for s in specs) == 44


def spec(i, s=1.0):
    return SensorSpec.infrared(i, s, 1)


@pytest.mark.parametrize(
    ("specs", "match"),
    [
        ([spec(0), spec(1), spec(1)], r"duplicates \[1\]"),
        ([spec(i) for i in range(257)], "at most 256"),
        ([spec(0), spec(1, s=L + 0.01)], r"on the mechanism\), got sensors \[1\]"),
        (["sensor"], "SensorSpec"),
    ],
)
def test_bad_layout_is_refused(specs, match):
    with pytest.raises(ValueError, match=match):
        validate_layout(specs, L)
    with pytest.raises(ValueError, match=match):
        SensorArray.from_specs(specs, L)


def test_256_sensors_are_accepted():
    validate_layout([spec(i) for i in range(256)], L)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SensorSpec.infrared(-1, 1.0, 1), "id"),
        (lambda: SensorSpec.infrared("3", 1.0, 1), "id"),
        (lambda: SensorSpec.infrared(True, 1.0, 1), "id"),
        (lambda: SensorSpec(0, "x", "radar", 1.0, 1, 0.1, 0.0, 1.0), "kind"),
        (lambda: SensorSpec.infrared(0, 1.0, 0), "side"),
        (lambda: SensorSpec.infrared(0, 1.0, True), "side"),
        (lambda: SensorSpec.infrared(0, np.nan, 1), "sensor 0 s"),
        (lambda: SensorSpec.infrared(0, -0.1, 1), "sensor 0 s"),
        (lambda: SensorSpec.infrared(0, 1.0, 1, half_angle=math.pi / 2), "half_angle"),
        (lambda: SensorSpec.infrared(0, 1.0, 1, threshold=0.0), "max_range"),
        (lambda: SensorSpec.infrared(0, 1.0, 1, false_positive=1.5), "false_positive"),
        (lambda: SensorSpec.infrared(0, 1.0, 1, false_negative=-0.1), "false_negative"),
        (lambda: SensorSpec.ultrasonic(0, 1.0, 1, min_range=3.0), "max_range"),
        (lambda: SensorSpec.ultrasonic(0, 1.0, 1, accuracy=np.inf), "accuracy"),
        (lambda: SensorSpec.ultrasonic(0, 1.0, 1, mount_angle=np.nan), "mount_angle"),
        (lambda: SensorSpec.ultrasonic(0, 1.0, 1).with_threshold(0.2), "IR sensor"),
    ],
)
def test_bad_sensor_spec_is_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_sensor_off_the_backbone_is_refused_when_posed():
    arr = SensorArray.from_specs([SensorSpec.infrared(0, 4.0, 1)])
    with pytest.raises(ValueError, match=r"\[0, L\]"):
        arr.poses(Backbone.straight(3.0))


# -- poses ----------------------------------------------------------------------------------


def test_poses_on_the_straight_backbone():
    specs = layout(extra_ir=True)
    pos, ax = sensor_poses(STRAIGHT, specs)
    for sp, p, a in zip(specs, pos, ax, strict=True):
        np.testing.assert_allclose(p, (0.0, sp.s), atol=1e-12)
        if sp.side == "front":
            want = (math.sin(sp.mount_angle), math.cos(sp.mount_angle))  # tangent +y, turned cw
        else:
            want = (sp.side, 0.0)  # ±n = ±x
        np.testing.assert_allclose(a, want, atol=1e-12)


def test_poses_follow_a_curved_backbone():
    # θ(s) = κ s: x = (1 − cos κs)/κ, y = sin(κs)/κ; n = (cos θ, −sin θ), u = (sin θ, cos θ).
    kappa = 0.3
    bb = Backbone.from_shape_functions(lambda s: kappa * s, L, n=4000)
    specs = layout()
    pos, ax = sensor_poses(bb, specs)
    for sp, p, a in zip(specs, pos, ax, strict=True):
        th = kappa * sp.s
        np.testing.assert_allclose(p, ((1 - math.cos(th)) / kappa, math.sin(th) / kappa), atol=1e-6)
        want = (math.sin(th), math.cos(th)) if sp.side == "front" else (
            sp.side * math.cos(th), -sp.side * math.sin(th),
        )  # fmt: skip
        np.testing.assert_allclose(a, want, atol=1e-6)


def test_mounted_sensors_on_a_curved_backbone_are_turned_clockwise():
    # Nominal direction (σ n or u) turned clockwise by m: (x cos m + y sin m, −x sin m + y cos m).
    kappa = 0.3
    bb = Backbone.from_shape_functions(lambda s: kappa * s, L, n=4000)
    mounts = (-2.5, -0.4, 0.0, 0.3, 1.2, 3.0)
    sides = (1, -1, "front")
    specs = [
        SensorSpec.infrared(i, 0.2 + 0.2 * i, sides[i % 3], mount_angle=mounts[i % len(mounts)])
        for i in range(18)
    ]
    _, ax = sensor_poses(bb, specs)
    for sp, a in zip(specs, ax, strict=True):
        th, m = kappa * sp.s, sp.mount_angle
        if sp.side == "front":
            x, y = math.sin(th), math.cos(th)
        else:
            x, y = sp.side * math.cos(th), -sp.side * math.sin(th)
        want = (x * math.cos(m) + y * math.sin(m), -x * math.sin(m) + y * math.cos(m))
        np.testing.assert_allclose(a, want, atol=1e-6)


def test_a_sensor_on_a_curved_backbone_measures_along_its_normal():
    kappa = 0.3
    bb = Backbone.from_shape_functions(lambda s: kappa * s, L, n=4000)
    s0 = 2.0
    th = kappa * s0
    p = np.array([(1 - math.cos(th)) / kappa, math.sin(th) / kappa])
    n = np.array([math.cos(th), -math.sin(th)])
    world = PlacedWorld.of(Circle("c", p - 0.8 * n, 0.1))  # on the −n side
    arr = SensorArray([SensorSpec.ultrasonic(0, s0, -1, accuracy=0.0)])
    r = arr.sweep(world, bb, np.random.default_rng(0))[0]
    assert r.distance == pytest.approx(0.7, abs=1e-5)
    np.testing.assert_allclose(r.point, p - 0.7 * n, atol=1e-5)
    assert r.obstacle_id == "c"


# -- the §3.2 measurement: nearest point in the cone ------------------------------------------


def test_sensor_reports_nearest_point_in_cone_not_nearest_overall():
    s0 = 1.0
    near = Circle("near", (0.25, s0 + 0.35), 0.05)  # 0.38 m away, ~54° off the +x axis
    world = PlacedWorld.of(near, Wall("wall", (1.2, -1.0), (1.2, 6.0)))
    assert world.distance((0.0, s0))[1] == "near"
    arr = SensorArray([SensorSpec.ultrasonic(0, s0, 1, accuracy=0.0)])
    r = arr.sweep(world, STRAIGHT, np.random.default_rng(0))[0]
    assert (r.obstacle_id, r.distance, r.true_distance) == ("wall", 1.2, 1.2)
    np.testing.assert_allclose(r.point, (1.2, s0), atol=1e-12)


def test_front_sensor_looks_along_the_end_tangent():
    world = PlacedWorld.of(Circle("ahead", (0.0, L + 1.0), 0.2), Circle("side", (0.5, L), 0.1))
    arr = SensorArray.testbed().select("us")
    sw = arr.sweep(world, STRAIGHT, np.random.default_rng(0))
    front = sw[len(sw) - 1]
    assert front.id == 30 and front.obstacle_id == "ahead"
    assert front.true_distance == pytest.approx(0.8)


# -- ultrasonic model -------------------------------------------------------------------------


@pytest.mark.parametrize("d", [0.5, 2.0])
def test_ultrasonic_error_is_two_percent_one_sigma(d):
    arr = bank("us")
    world = right_wall(d)
    rng = np.random.default_rng(1234)
    samples = np.concatenate([arr.sweep(world, STRAIGHT, rng).distance for _ in range(100)])
    rel = samples / d - 1.0
    n = rel.size  # 20 000
    assert abs(rel.mean()) < 4 * 0.02 / math.sqrt(n)  # unbiased
    assert rel.std(ddof=1) == pytest.approx(0.02, rel=4 / math.sqrt(2 * n))  # σ = 2%
    inside = np.mean(np.abs(rel) <= 0.02)  # Gaussian: 68.27% within 1σ
    assert inside == pytest.approx(0.6827, abs=4 * math.sqrt(0.6827 * 0.3173 / n))


def test_ultrasonic_no_echo_beyond_2_5_m():
    arr = bank("us", n=20)
    rng = np.random.default_rng(0)
    far = arr.sweep(right_wall(2.6), STRAIGHT, rng)
    assert np.all(np.isinf(far.distance)) and not far.detected.any() and far.no_echo.all()
    assert all(r.obstacle_id is None and r.point is None for r in far.readings())
    near = arr.sweep(right_wall(2.45), STRAIGHT, rng)
    assert np.all(np.isfinite(near.distance)) and near.detected.all()
    empty = arr.sweep(World().at(0.0), STRAIGHT, rng)
    assert np.all(np.isinf(empty.distance))


def test_ultrasonic_blind_zone_reports_min_range_flagged():
    arr = bank("us", n=20)
    rng = np.random.default_rng(0)
    sw = arr.sweep(right_wall(0.05), STRAIGHT, rng)
    assert np.all(sw.distance == 0.10) and sw.too_close.all() and sw.detected.all()
    np.testing.assert_allclose(sw.true_distance, 0.05)
    edge = arr.sweep(right_wall(0.10), STRAIGHT, rng)  # at the calibrated minimum: ranged
    assert not edge.too_close.any()


# -- infrared model ---------------------------------------------------------------------------


def test_ir_threshold_is_four_inches_and_adjustable():
    assert IR_THRESHOLD == pytest.approx(0.1016)
    rng = np.random.default_rng(0)
    ir = SensorSpec.infrared(0, 1.0, 1)
    for x, want in [(0.09, True), (0.10, True), (0.11, False), (0.5, False)]:
        r = SensorArray([ir]).sweep(right_wall(x), STRAIGHT, rng)[0]
        assert r.detected is want and math.isnan(r.distance)
    wider = SensorArray([ir.with_threshold(0.12)])
    assert wider.sweep(right_wall(0.11), STRAIGHT, rng)[0].detected


def test_ir_sees_only_its_side():
    arr = SensorArray([SensorSpec.infrared(0, 1.0, 1), SensorSpec.infrared(1, 1.0, -1)])
    sw = arr.sweep(right_wall(-0.05), STRAIGHT, np.random.default_rng(0))
    assert sw.detected.tolist() == [False, True]


@pytest.mark.parametrize(("fp", "fn"), [(0.1, 0.0), (0.0, 0.25), (0.05, 0.3)])
def test_ir_false_reading_rates(fp, fn):
    arr = bank("ir", false_positive=fp, false_negative=fn)
    rng = np.random.default_rng(99)
    clear = np.concatenate([arr.sweep(right_wall(1.0), STRAIGHT, rng).detected for _ in range(100)])
    present = np.concatenate(
        [arr.sweep(right_wall(0.05), STRAIGHT, rng).detected for _ in range(100)]
    )
    n = clear.size
    for rate, want in ((clear.mean(), fp), (1.0 - present.mean(), fn)):
        assert abs(rate - want) <= 4 * math.sqrt(max(want * (1 - want), 1e-12) / n) + 1e-12


# -- randomness -------------------------------------------------------------------------------


def test_seeded_sweeps_are_reproducible_and_draw_a_fixed_amount():
    arr = SensorArray.testbed(extra_ir=True)
    world = right_wall(0.5)
    a = arr.sweep(world, STRAIGHT, np.random.default_rng(7))
    b = arr.sweep(world, STRAIGHT, np.random.default_rng(7))
    np.testing.assert_array_equal(a.distance, b.distance)
    c = arr.sweep(world, STRAIGHT, np.random.default_rng(8))
    assert not np.array_equal(
        a.distance[np.isfinite(a.distance)], c.distance[np.isfinite(c.distance)]
    )
    # the random stream advances by the same amount whatever the world holds
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    arr.sweep(world, STRAIGHT, r1)
    arr.sweep(World().at(0.0), STRAIGHT, r2)
    assert r1.random() == r2.random()


@pytest.mark.parametrize("fp, fn", [(0.0, 0.0), (0.3, 0.2)])
@pytest.mark.parametrize("kinds", ["ir", "both"])
def test_fast_loop_read_is_the_sweep_bit_for_bit(fp, fn, kinds):
    # The fast loop's (distance, detected) read: the same cone distances, random draws and
    # models as a full sweep, and the generator left at the same state.
    specs = [
        SensorSpec.infrared(i, s, 1 if i % 2 else -1, false_positive=fp, false_negative=fn)
        for i, s in enumerate(np.linspace(0.2, 4.6, 20))
    ]
    if kinds == "both":
        specs += [SensorSpec.ultrasonic(20 + i, s, 1) for i, s in enumerate((1.0, 2.0, 3.0))]
    arr = SensorArray.from_specs(specs, L)
    world = PlacedWorld.of(
        Wall("w", (0.06, -1.0), (0.06, 6.0)), Circle("c", (-0.05, 2.0), 0.1),
        Wall("t", (-0.5, 3.5), (0.5, 3.6), thickness=0.05),
    )  # fmt: skip
    pos, ax = arr.poses(STRAIGHT)
    for seed in range(5):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        sweep = arr.measure(world, pos, ax, a)
        distance, detected = arr._read(world, pos, ax, b)
        assert distance.tobytes() == sweep.distance.tobytes()
        assert detected.tobytes() == sweep.detected.tobytes()
        assert a.random() == b.random()


def test_readings_are_values_with_ids_and_kinds():
    arr = SensorArray.testbed()
    sw = arr.sweep(right_wall(0.5), STRAIGHT, np.random.default_rng(0))
    rs = sw.readings()
    assert [r.id for r in rs] == list(range(31))
    assert [r.kind for r in rs] == ["ir"] * 20 + ["us"] * 11
    us_right = [r for r in rs if r.kind == "us" and r.id % 2 == 0 and r.id < 30]
    assert all(r.obstacle_id == "wall" and r.point[0] == pytest.approx(0.5) for r in us_right)
    with pytest.raises(AttributeError):
        rs[0].distance = 1.0  # frozen


def test_measure_validates_inputs():
    arr = SensorArray.testbed()
    pos, ax = arr.poses(STRAIGHT)
    world = right_wall(0.5)
    with pytest.raises(ValueError, match="Generator"):
        arr.measure(world, pos, ax, np.random)
    with pytest.raises(ValueError, match="unit"):
        arr.measure(world, pos, 2 * ax, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"shape \(31, 2\)"):
        arr.measure(world, pos[:3], ax[:3], np.random.default_rng(0))
    with pytest.raises(ValueError, match="PlacedWorld"):
        arr.measure(World(), pos, ax, np.random.default_rng(0))


def test_emulated_physics_reads_the_same_whatever_the_order_of_kinds():
    # The testbed's kinds are contiguous (IR, then US: rows are slices); interleaved, the
    # rows are index arrays. Per sensor id, both must read the same bits, every cycle.
    from console.testbed.emulated import EmulatedPhysics

    specs = layout(L)
    ir = [sp for sp in specs if sp.kind == "ir"]
    us = [sp for sp in specs if sp.kind == "us"]
    mixed = [sp for pair in zip(ir, us, strict=False) for sp in pair]
    mixed += ir[len(us) :]
    world = PlacedWorld.of(
        Circle("c", (0.2, 1.2), 0.08), Wall("w", (-0.25, 0.0), (-0.25, 5.0)),
        Wall("far", (2.0, 0.0), (2.0, 5.0)),
    )  # fmt: skip
    bent = Backbone.from_shape_functions(lambda s: 0.1 * np.sin(s), L)
    blocked = EmulatedPhysics(SensorArray(tuple(ir + us)), 0.15, seed=4)
    scattered = EmulatedPhysics(SensorArray(tuple(mixed)), 0.15, seed=4)
    assert isinstance(blocked._groups[0][1], slice)
    assert not isinstance(scattered._groups[0][1], slice)
    for backbone, sonar in ((STRAIGHT, True), (bent, False), (bent, True)):
        blocked.update(backbone, world, ultrasonic=sonar)
        scattered.update(backbone, world, ultrasonic=sonar)
        for sp in specs:
            i, j = blocked._index[sp.id], scattered._index[sp.id]
            for name in ("positions", "axes", "distance", "detected"):
                a, b = getattr(blocked, name)[i], getattr(scattered, name)[j]
                assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), (sp.id, name)
    assert blocked.detected.any()  # the scene is seen at all
