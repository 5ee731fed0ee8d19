"""Sweeps: many headless runs of one spec (``python -m console sweep SPEC.toml``).

:func:`plan_sweep` turns a validated spec into its tasks (every run's scenario text, each
validated before any run starts); :func:`run_sweep` executes those not yet in the results
table and appends a row as each finishes. The parts: :mod:`.sweep_spec` (the spec),
:mod:`.sweep_scenes` (scenarios and random scenes), :mod:`.sweep_exec` (serial, pool, Ray),
:mod:`.sweep_results` (the table and its summary).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from console.headless.scenario import ScenarioError, parse_scenario
from console.headless.sweep_exec import Task
from console.headless.sweep_results import ResultsFile, columns
from console.headless.sweep_scenes import dump_toml, run_scenario_data
from console.headless.sweep_spec import SweepError, SweepSpec

#: ``progress(done, total, wall)``: runs finished (of this invocation and before), runs in
#: the sweep, wall seconds since this invocation started.
SweepProgress = Callable[[int, int, float], None]


@dataclass(frozen=True)
class SweepPlan:
    """The tasks of a sweep, the obstacle ids they contain and the results header."""

    spec: SweepSpec
    tasks: list[Task]
    obstacle_ids: list[str]

    @property
    def header(self) -> list[str]:
        return columns(self.spec.varied, self.obstacle_ids)

    def digest(self) -> str:
        """SHA-256 of every task (index, seed, parameters, scenario text)."""
        h = hashlib.sha256()
        for t in self.tasks:
            h.update(json.dumps([t.index, t.seed, t.params, t.text], sort_keys=True).encode())
        return h.hexdigest()


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Every run's scenario, validated (SweepError naming the run and its values if one is
    not a valid scenario)."""
    m = spec.model
    tasks, ids = [], []
    for p in spec.points():
        source = f"{m.sweep.name}#{p.index}"
        try:
            data = run_scenario_data(
                name=f"{m.sweep.name}-{p.index}", seed=p.seed, params=p.params,
                base_text=spec.base_text, scene=m.scene, duration=m.sweep.duration,
            )  # fmt: skip
            text = dump_toml(data)
            model = parse_scenario(text, source)
        except (ScenarioError, ValueError) as exc:
            values = ", ".join(f"{k} = {v!r}" for k, v in p.params.items()) or "no varied keys"
            raise SweepError(
                f"{spec.source}: run {p.index} ({values}; seed {p.seed}) is not a valid "
                f"scenario: {str(exc).replace(chr(10), '; ')}"
            ) from None
        for o in model.obstacles:
            if o.id not in ids:
                ids.append(o.id)
        tasks.append(Task(p.index, p.repeat, p.seed, dict(p.params), text, source))
    return SweepPlan(spec, tasks, ids)


@dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did: runs in the sweep, done before, done now, failed now."""

    total: int
    resumed: int
    ran: int
    failed: int
    results: Path
    interrupted: bool = False


def run_sweep(
    plan: SweepPlan,
    out_dir: str | Path,
    executor,
    *,
    fresh: bool = False,
    progress: SweepProgress | None = None,
) -> SweepOutcome:
    """Run the plan's tasks missing from ``out_dir/results.csv``, appending a row as each
    finishes; at the end the table is rewritten in run order.

    ``out_dir`` also receives ``spec.toml`` (the spec's text) and ``sweep.json`` (the
    plan's digest): a folder holding another sweep's results is refused (SweepError)
    unless ``fresh`` (then its results are replaced). Ctrl-C stops after the running
    runs are cancelled; every finished row is already on disk, and the same call resumes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results, meta = out / "results.csv", out / "sweep.json"
    digest = plan.digest()
    if fresh:
        results.unlink(missing_ok=True)
    elif results.exists():
        old = json.loads(meta.read_text()) if meta.exists() else {}
        if old.get("digest") != digest:
            raise SweepError(
                f"{out} holds the results of another sweep (or of this spec before it "
                "changed): use another --out folder, or --fresh to replace them"
            )
    meta.write_text(json.dumps({"name": plan.spec.model.sweep.name, "digest": digest,
                                "runs": len(plan.tasks)}, indent=1) + "\n")  # fmt: skip
    (out / "spec.toml").write_text(plan.spec.text, encoding="utf-8")
    try:
        table = ResultsFile(results, plan.header)
    except ValueError as exc:
        raise SweepError(str(exc)) from None
    todo = [t for t in plan.tasks if t.index not in table.done]
    resumed = len(plan.tasks) - len(todo)
    ran = failed = 0
    wall0 = time.perf_counter()
    interrupted = False
    if progress is not None:
        progress(resumed, len(plan.tasks), 0.0)
    rows = executor.map(todo)
    try:
        for row in rows:
            table.write(row)
            ran += 1
            failed += row["status"] != "ok"
            if progress is not None:
                progress(resumed + ran, len(plan.tasks), time.perf_counter() - wall0)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()
        table.close(sort=not interrupted and len(table.done) == len(plan.tasks))
    return SweepOutcome(len(plan.tasks), resumed, ran, failed, results, interrupted)
