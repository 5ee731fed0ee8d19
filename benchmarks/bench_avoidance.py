"""Avoidance rate: seeded random three-obstacle scenes, each sensor layout, the targets.

Each scene (``console.headless.sweep_scenes.generate_scene``) brings three circles of
radius 8-15 cm in from random sides, aimed at random points along a straight or a bent
arm (half the scenes each), to stop 5-15 cm from its surface. Every scene is run on the
virtual clock with each sensor layout (the same seeds, hence the same scenes) and measured:

* never touched: every obstacle's least clearance to the realised truss stayed > 0 (sampled
  every 10 fast cycles) and no `contact` fault latched (tested every cycle);
* the distribution of each run's minimum clearance (mm);
* for each obstacle a sensor saw (ground truth: it lay in a cone or on an IR axis of a
  sensor that reported something, checked every 10 fast cycles with the planner's own
  sensor model), how much closer than its stopping gap the arm came: gap − least
  clearance (mm; the gap is measured independently, from the obstacle's final position
  to the rest shape's surface);
* the end effector's max error to its target while it holds the rest shape (from the
  moment the target has reached it, the bent arm's settle time, to the end; every 2nd fast
  cycle, from the true legs): the target applies to this; and the max error over the whole
  run (the runner's, every 10 cycles), which adds the lag behind the moving target on the
  way to a bent rest shape;
* the max stroke usage, the faults;
* for the triage of a sensed obstacle approached beyond its gap: when a sensor last saw it
  (and which), when it stopped, until when the controller's obstacle map held a point
  within ``MAPPED_WITHIN`` of it (every 10 fast cycles), and how fast the arm still
  approached it at the end (its least clearance over the last ``END_WINDOW_S``, mm/s;
  only obstacles that had stopped by then). An arm that still approaches a stopped
  obstacle at the end of the run has not settled: a longer run (``--duration``) would
  bring it closer still.

Targets (issue 14, at the default settings): with the paper's layout >= 99 % of runs
never touch and no sensed obstacle is approached more than 10 mm beyond its gap; with the
skin 100 % never touch; end-effector max error <= 5 mm in every run and <= 1 mm median;
§5 still holds the end effector < 1 mm (printed last).

``python benchmarks/bench_avoidance.py [--scenes 200] [--layouts testbed skin]
[--workers 2] [--duration 10]``
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import print_table

from console.headless import scenario as sc
from console.headless.runner import run_scenario
from console.headless.sweep_scenes import (
    SceneSpec,
    dump_toml,
    generate_scene,
    rest_shape,
    stopping_gaps,
)
from planner.mechanism import chain_forward

BENDS = (0.0, 0.25)  # the straight arm, and the arm bent 0.25 m to the right
MAPPED_WITHIN = 0.05  # m: a map point this close to an obstacle's surface maps it
END_WINDOW_S = 2.0  # s: the end of the run over which the approach rate is measured


def scene_data(layout: str, bend: float, seed: int, duration: float) -> dict:
    """The scenario data of one scene (as parsed TOML) on ``layout``."""
    spec = SceneSpec(obstacles=3, radius=[0.08, 0.15], gap=[0.05, 0.15], bend=bend,
                     duration=duration)  # fmt: skip
    tables = {} if layout == "testbed" else {"sensors": {"layout": layout}}
    data = generate_scene(spec, seed, tables)
    data["scenario"].update(name=f"avoid-{layout}-{bend:g}-{seed}", seed=seed)
    data.update(tables)
    return data


def run_one(job: tuple[str, float, int, float]) -> dict:
    """Run one scene; returns its measures (SI units) or its error."""
    layout, bend, seed, duration = job
    try:
        data = scene_data(layout, bend, seed, duration)
        gaps = stopping_gaps(data, bend)
        seen: set[str] = set()
        last_seen: dict[str, tuple[float, str]] = {}  # id -> (t s, "us 26"), last sighting
        last_mapped: dict[str, float] = {}  # id -> last t (s) the map held a point near it
        rng = np.random.default_rng(0)
        mech = sc.Mechanism.model_validate(data.get("mechanism", {}))
        planner = sc.Planner.model_validate(data.get("planner", {}))
        settle = rest_shape(mech.n_bays * mech.bay_height, bend, planner)[2]
        hold = [0.0]  # the end's largest error to its target once the rest shape is reached

        def watch(f) -> None:
            if f.cycle % 2 == 0 and f.t >= settle:
                end = chain_forward(f.true_legs.reshape(-1, 3), f.chain.spec).frames[-1]
                hold[0] = max(hold[0], math.hypot(f.target[0] - end[0], f.target[1] - end[1]))
            if f.cycle % 10:
                return
            sweep = f.sensors.measure(f.placed, f.positions, f.axes, rng)
            hit = sweep.detected & (sweep.obstacle >= 0)
            seen.update(sweep.world_ids[j] for j in np.unique(sweep.obstacle[hit]).tolist())
            for i in np.flatnonzero(hit).tolist():
                last_seen[sweep.world_ids[sweep.obstacle[i]]] = (
                    f.t,
                    f"{sweep.kinds[i]} {int(sweep.ids[i])}",
                )
            table = f.obstacle_map  # (M, 3) x, y (m), weight; None without a map
            if table is not None and table.shape[0]:
                near = f.placed.obstacle_distances(table[:, :2]) < MAPPED_WITHIN  # (M, n)
                for j in np.flatnonzero(near.any(axis=0)).tolist():
                    last_mapped[f.placed.ids[j]] = f.t

        s = run_scenario(dump_toml(data), source=data["scenario"]["name"], observers=[watch])
    except Exception as exc:  # a failed run is a row with its error, the study goes on
        return {"layout": layout, "bend": bend, "seed": seed, "error": repr(exc)}
    clear = s.min_clearance
    stops = {ob["id"]: ob["motion"]["stop_time"] for ob in data["obstacles"]}
    rates = end_approach(s.samples["t"], s.samples["clearance"], stops)
    triage = {
        o: {"last_seen": last_seen.get(o), "stopped": stops[o],
            "last_mapped": last_mapped.get(o), "end_approach": rates.get(o)}
        for o in clear if o in seen
    }  # fmt: skip
    return {
        "layout": layout, "bend": bend, "seed": seed, "error": None,
        # touched: a sampled clearance <= 0 (every 10 fast cycles) or a contact fault (the
        # contact monitor tests every cycle)
        "never_touched": all(c > 0.0 for c in clear.values()) and not s.contacts,
        "contact_runs": bool(s.contacts),
        "min_clearance": min(clear.values()),
        "closer": [gaps[o] - clear[o] for o in clear if o in seen],
        "closer_ids": [o for o in clear if o in seen],
        "triage": triage,
        "unseen_obstacles": sum(o not in seen for o in clear),
        "max_end_error": s.max_end_error, "hold_end_error": hold[0],
        "max_stroke_usage": s.max_stroke_usage,
        "faults": list(s.faults), "wall": s.wall_time,
    }  # fmt: skip


def end_approach(
    t: list[float], clearance: list[dict[str, float]], stops: dict[str, float]
) -> dict[str, float]:
    """How fast the arm approached each obstacle over the run's last ``END_WINDOW_S``.

    ``t`` (k,) s and ``clearance`` (k dicts: obstacle id -> least clearance, m) are the
    runner's samples; ``stops`` each obstacle's stop time (s). Returns id -> m/s (> 0:
    the clearance shrank) for the obstacles that had stopped by the window's start.
    """
    if len(t) < 2:
        return {}
    t_end = t[-1]
    first = next(i for i, x in enumerate(t) if x >= t_end - END_WINDOW_S)
    span = t_end - t[first]
    if span <= 0.0:
        return {}
    return {
        o: (clearance[first][o] - clearance[-1][o]) / span
        for o in clearance[-1]
        if stops.get(o, math.inf) <= t[first]
    }


def _q(values: list[float], q: float) -> float:
    return float(np.quantile(values, q)) if values else math.nan


def _spread(values: list[float], qs: tuple[float, ...], fmt: str = "{:.1f}") -> str:
    """Quantiles ``qs`` of ``values`` as "a / b / c" (nan for none)."""
    return " / ".join(fmt.format(_q(values, q)) for q in qs)


def report(layout: str, rows: list[dict]) -> list[list[str]]:
    ok = [r for r in rows if r["error"] is None]
    failed = len(rows) - len(ok)
    never = sum(r["never_touched"] for r in ok)
    mc = [1e3 * r["min_clearance"] for r in ok]
    closer = [1e3 * c for r in ok for c in r["closer"]]
    err = [1e3 * r["hold_end_error"] for r in ok]
    err_all = [1e3 * r["max_end_error"] for r in ok]
    usage = [r["max_stroke_usage"] for r in ok]
    faults = [f for r in ok for f in r["faults"]]
    rates = [1e3 * v["end_approach"] for r in ok for v in r["triage"].values()
             if v["end_approach"] is not None]  # fmt: skip
    rate = never / max(len(ok), 1)
    beyond = sum(c > 10.0 for c in closer)
    touch_target = 1.0 if layout == "skin" else 0.99
    ok_err = bool(err) and max(err) <= 5.0 and statistics.median(err) <= 1.0

    def mark(good: bool) -> str:
        return "✓" if good else "✗"

    top = f"≥ {touch_target:.0%} {mark(rate >= touch_target)}"
    lines = [
        ["runs (failed)", f"{len(rows)} ({failed})", ""],
        ["never touched", f"{never} = {rate:.1%}", top],
        ["min clearance mm: min / p5 / median / p95", _spread(mc, (0, 0.05, 0.5, 0.95)), ""],
        ["closer than gap mm (sensed obstacles): median / p95 / max",
         _spread(closer, (0.5, 0.95, 1.0)), ""],
        ["sensed obstacles approached > 10 mm beyond gap", f"{beyond} of {len(closer)}",
         "0 ✓" if beyond == 0 else ("0 ✗" if layout == "testbed" else "")],
        ["obstacles no sensor saw", str(sum(r["unseen_obstacles"] for r in ok)), ""],
        [f"sensed, stopped obstacles still approached over the last {END_WINDOW_S:g} s "
         "(> 1 mm/s)", f"{sum(v > 1.0 for v in rates)} of {len(rates)}", ""],
        ["  their approach mm/s at the end: p95 / max", _spread(rates, (0.95, 1.0), "{:.2f}"),
         ""],
        ["end max error mm while holding: median / max", _spread(err, (0.5, 1.0), "{:.2f}"),
         f"≤ 1 / ≤ 5 {mark(ok_err)}"],
        ["end max error mm incl. the move to the rest shape: median / max",
         _spread(err_all, (0.5, 1.0), "{:.2f}"), ""],
        ["max stroke usage: median / max", _spread(usage, (0.5, 1.0), "{:.2f}"), ""],
        ["runs with a contact fault", str(sum(r["contact_runs"] for r in ok)), ""],
        ["faults", f"{len(faults)} {sorted(set(faults))[:3] if faults else ''}", ""],
    ]  # fmt: skip
    return [[layout, *line] for line in lines]


def _triage(v: dict) -> str:
    """One beyond-gap obstacle's sighting, stop, map and end approach, as text."""
    seen = v["last_seen"]
    text = f"last seen {seen[0]:.2f} s ({seen[1]})" if seen else "never seen"
    text += f", stopped {v['stopped']:.2f} s"
    mapped = v["last_mapped"]
    text += f", mapped until {mapped:.2f} s" if mapped is not None else ", never mapped"
    if v["end_approach"] is not None:
        text += f", approached at {1e3 * v['end_approach']:.1f} mm/s at the end"
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=200, help="scenes per layout (default 200)")
    ap.add_argument("--layouts", nargs="+", default=["testbed", "skin"])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--duration", type=float, default=10.0, help="s after the rest shape")
    ap.add_argument("--seed", type=int, default=14, help="first scene seed")
    args = ap.parse_args()
    jobs = [(lay, BENDS[i % 2], args.seed + i // 2, args.duration)
            for lay in args.layouts for i in range(args.scenes)]  # fmt: skip
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_one, jobs, chunksize=1))
    wall = time.perf_counter() - t0
    table = []
    for lay in args.layouts:
        table += report(lay, [r for r in rows if r["layout"] == lay])
    title = (f"Avoidance rate: {len(jobs)} runs of {args.duration:g} s in {wall:.0f} s "
             f"({len(jobs) / wall * 60:.1f} runs/min, {args.workers} workers)")  # fmt: skip
    print_table(["layout", "measure", "value", "target"], table, title=title)
    for r in rows:
        if r["error"]:
            print(f"failed: {r['layout']} bend {r['bend']} seed {r['seed']}: {r['error']}")
    for r in rows:
        for oid, c in zip(r.get("closer_ids", []), r.get("closer", []), strict=True):
            if c > 0.010:
                why = _triage(r["triage"][oid])
                print(f"beyond gap: {r['layout']} bend {r['bend']:g} seed {r['seed']} {oid}: "
                      f"{1e3 * c:.1f} mm closer than its gap; {why}")  # fmt: skip
    for r in rows:
        if r["error"] is None and not r["never_touched"]:
            print(f"touched: {r['layout']} bend {r['bend']:g} seed {r['seed']}: "
                  f"min clearance {1e3 * r['min_clearance']:.1f} mm")  # fmt: skip
    from console.resources import read_text

    s5 = run_scenario(read_text("scenarios", "section5.toml"), source="section5")
    print(f"§5: end effector max displacement {1e3 * s5.max_end_displacement:.3f} mm "
          f"(target < 1 mm {'✓' if s5.max_end_displacement < 1e-3 else '✗'})")  # fmt: skip


if __name__ == "__main__":
    main()
