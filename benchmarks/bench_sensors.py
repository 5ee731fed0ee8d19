"""Sensor sweeps: beam-cone queries and measurement models on a world of obstacles.

Target (issue 4): one IR sweep on a world of 50 obstacles, including the bus emulation, in
<= 200 µs (median), so the fast loop can run at >= 1 kHz. The first table times exactly
what the fast loop does every 1 ms tick on the emulated testbed (``Testbed.build``: 31
sensors, 20 IR on five bus modules): ``EmulatedPhysics.update(..., ultrasonic=False)``
(poses of the 20 IR on the realised arm, one cone query of the IR only, noise and IR
model) then ``BusDriver.poll`` over the next 1 ms (every IR read through the wires, plus
the sonar trigger when one falls due), with 10 / 50 / 100 / 1000 obstacles and with the 24
optional extra IR. Then: the cone-query sweeps alone (IR 20, US 11, all 31), scaling with
obstacles (10, 100, 1000) and sensors (31, 300), and a baseline measured in the same run:
a naive per-sensor, per-obstacle Python loop doing the same exact math.

Last, the whole fast cycle with the paper's layout and with the 300-IR skin (two buses),
in the same run (``--fast-cycle`` runs only that; ``--baseline PATH`` also times the
paper's layout on another checkout, e.g. main, for the "no slower than 20 %" check), and
one PSM deformation with 20 and with 300 IR (target <= 100 µs).

Run: ``python benchmarks/bench_sensors.py [--fast-cycle [--baseline PATH [--rounds N]]]``
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import math
import statistics
import time

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

from console.testbed.emulated import Testbed
from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.mechanism import VGTSpec, chain_forward
from planner.sensors import SensorArray, SensorSpec
from planner.world import (
    Circle,
    ConvexPolygon,
    Linear,
    Periodic,
    Wall,
    World,
)

L = 4.88
TARGET_US = 200.0  # IR sweep including the bus, median per 1 ms tick
TICK = 1e-3  # s: the fast loop's period
BACKBONE = Backbone.from_shape_functions(lambda s: 0.25 * np.sin(2 * np.pi * s / L), L)


def random_world(n: int, seed: int = 0, moving: bool = False) -> World:
    """n obstacles (circles, convex polygons, walls in turn) around the arm's workspace."""
    rng = np.random.default_rng(seed)
    items = []
    for i in range(n):
        c = rng.uniform([-1.5, 0.0], [1.5, 5.5])
        if i % 3 == 0:
            shape = Circle(f"c{i}", c, rng.uniform(0.03, 0.2))
        elif i % 3 == 1:
            k = int(rng.integers(3, 7))
            ang = np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 1)
            shape = ConvexPolygon(
                f"p{i}", c + rng.uniform(0.03, 0.2) * np.c_[np.cos(ang), np.sin(ang)]
            )
        else:
            shape = Wall(f"w{i}", c, c + rng.uniform(-0.6, 0.6, 2), thickness=0.02 * (i % 2))
        motion = None
        if moving and i % 4 == 0:
            motion = Periodic((0, 0), (0.1, 0.05), 2.0) if i % 8 else Linear((0, 0), (0.02, 0))
        items.append(shape if motion is None else (shape, motion))
    return World.of(*items)


def crowded_world(n: int) -> World:
    """Two walls 8 cm either side of the arm (every IR sensor in range) plus n − 2 others."""
    walls = [Wall("left", (-0.08, -1.0), (-0.08, 6.0)), Wall("right", (0.08, -1.0), (0.08, 6.0))]
    shapes = [o.shape for o in random_world(n - 2, seed=1).obstacles]
    return World.static(*walls, *shapes)


def sensors_300() -> SensorArray:
    """150 IR and 150 US sensors spread along the arm (beyond the bus's 256: a stress test)."""
    s = np.linspace(0.0, L, 150)
    ir = [SensorSpec.infrared(i, x, 1 if i % 2 else -1) for i, x in enumerate(s)]
    us = [SensorSpec.ultrasonic(150 + i, x, 1 if i % 2 else -1) for i, x in enumerate(s)]
    return SensorArray.from_specs(ir + us, L, max_sensors=300)


def cpu_median(fn, *, repeat: int = 21, number: int = 200) -> float:
    """Median thread CPU seconds per call: robust to other processes sharing the cores."""
    fn()
    runs = []
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(number):
            fn()
        runs.append((time.thread_time() - t0) / number)
    return statistics.median(runs)


# -- the naive baseline: the same candidates, one sensor and one obstacle at a time --------


def naive_cone(obstacles, apex, axis, half_angle, max_range, tol=1e-9):
    """Nearest obstacle point in one cone: Python loops over obstacles and edges."""
    ax_, ay_ = apex
    ux, uy = axis
    ca, sa = math.cos(half_angle), math.sin(half_angle)
    rays = ((ux * ca - uy * sa, ux * sa + uy * ca), (ux * ca + uy * sa, -ux * sa + uy * ca))
    best, best_id = math.inf, None
    for o in obstacles:
        if isinstance(o, Circle):
            wx, wy = o.center[0] - ax_, o.center[1] - ay_
            w = math.hypot(wx, wy)
            cc = w * w - o.radius**2
            cands = [0.0] if cc <= 0 else []
            if cc > 0 and wx * ux + wy * uy >= w * (ca - tol):
                cands.append(w - o.radius)
            for vx, vy in rays:
                b = vx * wx + vy * wy
                disc = b * b - cc
                if disc >= 0 and b > 0 and cc >= 0:
                    cands.append(cc / (b + math.sqrt(disc)))
        else:
            if isinstance(o, Wall):
                verts, solid = o.outline(), o.thickness > 0
            else:
                verts, solid = o.vertices, True
            n = len(verts) if solid else 1
            cands, inside = [], solid
            for e in range(n):
                p0, p1 = verts[e], verts[(e + 1) % len(verts)]
                dx, dy = p1[0] - p0[0], p1[1] - p0[1]
                wx, wy = p0[0] - ax_, p0[1] - ay_
                t = min(max(-(wx * dx + wy * dy) / (dx * dx + dy * dy), 0.0), 1.0)
                qx, qy = wx + t * dx, wy + t * dy
                q = math.hypot(qx, qy)
                if qx * ux + qy * uy >= q * (ca - tol):
                    cands.append(q)
                cwd = wx * dy - wy * dx
                inside = inside and cwd >= 0
                for vx, vy in rays:
                    den = vx * dy - vy * dx
                    if den != 0:
                        s, te = cwd / den, (wx * vy - wy * vx) / den
                        if -tol <= te <= 1 + tol and s >= 0:
                            cands.append(s)
            if inside:
                cands.append(0.0)
        if cands and min(cands) < best:
            best, best_id = min(cands), o.id
    return (best, best_id) if best <= max_range else (math.inf, None)


def naive_sweep(placed, specs, pos, ax):
    return [
        naive_cone(placed.obstacles, pos[i], ax[i], sp.half_angle, sp.max_range)
        for i, sp in enumerate(specs)
    ]


def check_agreement(placed, arr, pos, ax):
    hits = placed.cone_query(pos, ax, [s.half_angle for s in arr.specs], arr.max_range)
    ref = naive_sweep(placed, arr.specs, pos, ax)
    for i, (d, oid) in enumerate(ref):
        assert hits.obstacle_ids[i] == oid, (i, hits.obstacle_ids[i], oid)
        assert (math.isinf(d) and math.isinf(hits.distance[i])) or abs(d - hits.distance[i]) < 1e-9


def ir_tick(world, *, extra_ir=False):
    """Callables (physics, bus, both) for one fast-loop tick of the emulated testbed."""
    spec = VGTSpec.paper()
    sensors = SensorArray.testbed(spec.length, extra_ir=extra_ir)
    tb = Testbed.build(spec, sensors, extra_ir=extra_ir)
    arm = chain_forward(fit_backbone(BACKBONE, spec).legs, spec).backbone()  # realised shape
    placed, clock = world.at(0.0), {"t": 0.0}

    def physics():
        tb.physics.update(arm, placed, ultrasonic=False)

    def bus():
        clock["t"] += TICK
        return tb.driver.poll(clock["t"])

    def both():
        physics()
        return bus()

    n_ir = int(np.count_nonzero(~sensors.us))
    return physics, bus, both, n_ir


def bench_ir_tick():
    rows, headline = [], None
    cases = [(n, False) for n in (10, 50, 100, 1000)] + [(50, True)]
    for n, extra in cases:
        physics, bus, both, n_ir = ir_tick(random_world(n), extra_ir=extra)
        t_phys, t_bus, t_both = median_time(physics), median_time(bus), median_time(both)
        c_both = cpu_median(both)
        rows.append([
            n, n_ir, format_time(t_phys), format_time(t_bus), format_time(t_both),
            format_time(c_both), f"{1 / t_both / 1e3:.1f} kHz",
        ])  # fmt: skip
        if n == 50 and not extra:
            headline = t_both, c_both
    t_both, c_both = headline
    status = "OK" if t_both * 1e6 <= TARGET_US else "ABOVE TARGET"
    print(
        f"IR sweep incl. bus (20 IR, 50 obstacles, testbed): {t_both * 1e6:.1f} µs median "
        f"(thread CPU {c_both * 1e6:.1f} µs) (target ≤ {TARGET_US:g} µs): {status}"
    )
    print()
    print_table(
        ["obstacles", "IR", "physics", "bus", "IR sweep incl. bus", "(cpu)", "max rate"],
        rows,
        title="Fast-loop tick on the emulated testbed: IR physics + bus poll over 1 ms",
    )


def main():
    bench_ir_tick()
    rng = np.random.default_rng(0)
    full = SensorArray.testbed()
    ir, us = full.select("ir"), full.select("us")
    rows = []
    for label, world in (("random 50", random_world(50)), ("crowded 50", crowded_world(50))):
        placed = world.at(0.0)
        for name, arr in (("IR sweep (20)", ir), ("US sweep (11)", us), ("all (31)", full)):
            pos, ax = arr.poses(BACKBONE)
            check_agreement(placed, arr, pos, ax)

            def fast(a=arr, w=placed, p=pos, x=ax):
                return a.measure(w, p, x, rng)

            def posed(a=arr, w=placed):
                return a.sweep(w, BACKBONE, rng)

            def naive(a=arr, w=placed, p=pos, x=ax):
                return naive_sweep(w, a.specs, p, x)

            t_fast, t_pose = median_time(fast), median_time(posed)
            t_naive = median_time(naive, repeat=5)
            hits = int(np.count_nonzero(fast().obstacle >= 0))
            rows.append([
                label, name, hits, format_time(t_fast), format_time(cpu_median(fast)),
                format_time(t_pose), format_time(t_naive), format_ratio(t_naive / t_fast),
            ])  # fmt: skip
    print_table(
        ["world", "sweep", "hits", "measure", "(cpu)", "poses+measure", "naive loop", "speed-up"],
        rows,
        title="Cone-query sweeps on 50 obstacles (planner.sensors measure, no bus)",
    )

    rows = []
    big = sensors_300()
    for n in (10, 100, 1000):
        placed = random_world(n).at(0.0)
        for arr in (full, big):
            pos, ax = arr.poses(BACKBONE)

            def fast(a=arr, w=placed, p=pos, x=ax):
                return a.measure(w, p, x, rng)

            def naive(a=arr, w=placed, p=pos, x=ax):
                return naive_sweep(w, a.specs, p, x)

            t = median_time(fast, repeat=11)
            t_naive = median_time(naive, repeat=3, number=1)
            rows.append([
                n, len(arr), format_time(t), format_time(cpu_median(fast, repeat=11, number=20)),
                format_time(t_naive), format_ratio(t_naive / t),
            ])  # fmt: skip
    print_table(
        ["obstacles", "sensors", "measure", "(cpu)", "naive loop", "speed-up"],
        rows,
        title="Scaling (random worlds)",
    )

    rows = []
    for n in (10, 50, 1000):
        world = random_world(n, moving=True)
        rows.append([n, format_time(median_time(lambda w=world: w.at(1.234)))])
    print_table(["obstacles", "World.at(t)"], rows, title="Placing a world (1/4 moving)")


# -- the whole fast cycle: the paper's layout vs the 300-sensor skin ---------------------

FAST_PERIOD_US = 2000.0  # the fast loop's period at its default 500 Hz
PSM_TARGET_US = 100.0  # issue 14: the PSM with 300 sensors


def _cycle_world() -> World:
    """The §5 scene with a circle resting 5 cm off the right side at bay 3 (IR see it)."""
    return World.static(
        Wall("wall-left", (-1.2, 0.0), (-1.2, 5.5)),
        Wall("wall-right", (1.2, 0.0), (1.2, 5.5)),
        Circle("near", (0.15 + 0.05 + 0.1, 1.708), 0.1),
        Circle("far", (-0.9, 3.66), 0.1),
    )


def fast_cycle_times(layout: str, cycles: int = 600) -> dict[str, float]:
    """Median µs per fast cycle of a controller with ``layout`` (and of its stages).

    The controller runs on the virtual clock (servo and slow ticks interleaved as the
    scheduler would, not timed); after a 1 s warm-up (the PSM pushing against the circle
    near the arm), every fast tick is timed with the thread CPU clock, and around it the
    sensor intake (physics + every bus polled + readings kept), the contact check and the
    shape commander. Works on older checkouts too (missing parts are left out).
    """
    from console.runtime.controller import Controller, ControllerConfig

    try:
        config = ControllerConfig.testbed(_cycle_world(), layout=layout)
    except TypeError:  # a checkout without layouts: only the paper's
        if layout != "testbed":
            raise
        config = ControllerConfig.testbed(_cycle_world())
    ctl = Controller(config)
    parts = {"intake": (ctl.sensing, "sense"), "shape": (ctl.shape, "step")}
    if hasattr(ctl, "contact"):
        parts["contact"] = (ctl.contact, "check")
    spent = dict.fromkeys(parts, 0.0)

    def timed(name, fn):
        def run(*a, **k):
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += time.thread_time() - t0

        return run

    for name, (obj, attr) in parts.items():
        setattr(obj, attr, timed(name, getattr(obj, attr)))
    t, k = 0.0, 0
    samples: dict[str, list[float]] = {"fast cycle": [], **{n: [] for n in parts}}

    def step(record: bool):
        nonlocal t, k
        t += 0.002
        k += 1
        ctl.servo_tick(t - 0.001)
        ctl.servo_tick(t)
        if k % 8 == 0:
            ctl.slow_tick(t)
        before = dict(spent)
        t0 = time.thread_time()
        ctl.fast_tick(t)
        dt = time.thread_time() - t0
        if record:
            samples["fast cycle"].append(dt)
            for n in parts:
                samples[n].append(spent[n] - before[n])

    for _ in range(500):
        step(False)
    for _ in range(cycles):
        step(True)
    out = {n: statistics.median(v) * 1e6 for n, v in samples.items()}
    out["p90"] = float(np.percentile(samples["fast cycle"], 90)) * 1e6
    out["sensors"] = len(config.sensors)
    contact = getattr(ctl, "contact", None)
    if contact is not None and hasattr(contact, "skips"):  # share of all cycles run
        out["contact skipped"] = contact.skips / max(1, contact.skips + contact.tests)
        out["contact exact"] = contact.exact_tests / max(1, contact.skips + contact.tests)
    out["psm active"] = float(ctl.shape.psm_active.sum())
    out["faults"] = len(ctl.latch.faults)
    return out


def psm_deform_time(layout: str) -> float:
    """Median µs of one PSM deformation (3.4.1)-(3.4.6) with every IR of ``layout``."""
    from planner.psm import PSMPlanner
    from planner.response import ResponseFunction
    from planner.sensors import named_layout

    arr = SensorArray(named_layout(layout, L))
    ir = ~arr.us
    planner = PSMPlanner(BACKBONE, arr.s[ir], arr.side[ir], ResponseFunction.triangle(0.537))
    amps = np.zeros(int(ir.sum()))
    amps[amps.size // 3 : amps.size // 3 + max(2, amps.size // 30)] = 0.02  # a few push
    return cpu_median(lambda: planner.deform(amps), number=500) * 1e6


def bench_fast_cycle(baseline: str | None = None, rounds: int = 3) -> None:
    """Fast cycle with the paper's layout and with the 300-IR skin (same run); with
    ``baseline`` (another checkout's root) the paper's layout is also timed there, and
    in ``rounds`` interleaved pairs of fresh processes (here, there, there, here, ...)."""
    import json
    import subprocess

    rows, res = [], {}
    for layout in ("testbed", "skin"):
        res[layout] = r = fast_cycle_times(layout)
        rows.append([
            layout, r["sensors"], f"{r['fast cycle']:.0f} µs", f"{r['p90']:.0f} µs",
            f"{r['intake']:.0f} µs", f"{r.get('contact', 0.0):.0f} µs", f"{r['shape']:.0f} µs",
            f"{r['fast cycle'] / FAST_PERIOD_US:.0%}", int(r["psm active"]),
        ])  # fmt: skip
    script_dir = os.path.dirname(os.path.abspath(__file__))
    here_root = os.path.dirname(script_dir)

    def in_checkout(root: str) -> dict:
        """fast_cycle_times('testbed') in a fresh process on the checkout at ``root``."""
        code = (
            "import json, sys; sys.path.insert(0, SCRIPTS); import bench_sensors as b; "
            "print(json.dumps(b.fast_cycle_times('testbed')))"
        ).replace("SCRIPTS", repr(script_dir))
        env = {**os.environ, "PYTHONPATH": root, "OPENBLAS_NUM_THREADS": "1"}
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root,
                             capture_output=True, text=True, check=True)  # fmt: skip
        return json.loads(out.stdout.strip().splitlines()[-1])

    if baseline:
        # Interleaved rounds, each checkout in a fresh process (the order alternating), so
        # a change in the machine's load during the run weighs on both alike.
        pairs = []
        for i in range(rounds):
            order = (here_root, baseline) if i % 2 == 0 else (baseline, here_root)
            got = {root: in_checkout(root) for root in order}
            pairs.append((got[here_root], got[baseline]))
        b = pairs[0][1] | {
            k: statistics.median(p[1][k] for p in pairs) for k in ("fast cycle", "p90", "intake",
                                                                    "shape")
        }  # fmt: skip
        rows.append([
            f"testbed @ {baseline}", b["sensors"], f"{b['fast cycle']:.0f} µs",
            f"{b['p90']:.0f} µs", f"{b['intake']:.0f} µs", "", f"{b['shape']:.0f} µs",
            f"{b['fast cycle'] / FAST_PERIOD_US:.0%}", int(b["psm active"]),
        ])  # fmt: skip
    print_table(
        ["layout", "sensors", "fast cycle", "p90", "intake", "contact", "shape", "of period",
         "PSM pushing"],
        rows,
        title="Fast cycle (thread CPU, median of 600; 500 Hz: 2 ms period), a circle near bay 3",
    )  # fmt: skip
    tb, sk = res["testbed"]["fast cycle"], res["skin"]["fast cycle"]
    print(f"skin / testbed fast cycle: {format_ratio(sk / tb)}; skin uses "
          f"{sk / FAST_PERIOD_US:.0%} of the 2 ms period")  # fmt: skip
    if baseline:
        print(f"testbed here / testbed at {baseline}: {format_ratio(tb / b['fast cycle'])} "
              "(target: at most 1.2x)")  # fmt: skip
        ratios = [h["fast cycle"] / o["fast cycle"] for h, o in pairs]
        here_med = statistics.median(h["fast cycle"] for h, _ in pairs)
        ratio = statistics.median(ratios)
        status = "OK" if ratio <= 1.2 else "ABOVE TARGET"
        print(f"interleaved, {rounds} rounds in fresh processes: testbed here "
              f"{here_med:.0f} µs, at {baseline} {b['fast cycle']:.0f} µs; ratio per round "
              f"{', '.join(format_ratio(r) for r in ratios)}; median {format_ratio(ratio)} "
              f"(target: at most 1.2x): {status}")  # fmt: skip
    for layout in ("testbed", "skin"):
        r = res[layout]
        if "contact skipped" in r:
            print(f"contact test ({layout}): skipped on {r['contact skipped']:.0%} of the "
                  f"cycles, exact test on {r['contact exact']:.0%}")  # fmt: skip
    p20, p300 = psm_deform_time("testbed"), psm_deform_time("skin")
    status = "OK" if p300 <= PSM_TARGET_US else "ABOVE TARGET"
    print(f"PSM deformation: 20 IR {p20:.1f} µs, 300 IR {p300:.1f} µs "
          f"(target <= {PSM_TARGET_US:g} µs): {status}")  # fmt: skip


if __name__ == "__main__":
    if "--fast-cycle" in sys.argv:
        i = sys.argv.index("--baseline") if "--baseline" in sys.argv else -1
        j = sys.argv.index("--rounds") if "--rounds" in sys.argv else -1
        bench_fast_cycle(sys.argv[i + 1] if i >= 0 else None,
                         int(sys.argv[j + 1]) if j >= 0 else 3)  # fmt: skip
    else:
        main()
        bench_fast_cycle()
