"""Headless runs: a scenario on the virtual clock, with a summary, recording and plots."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from console.control.wire import to_domain
from console.headless.recorder import cycle_record, make_header, open_recorder
from console.headless.scenario import Event, ScenarioError, ScenarioModel, parse_scenario
from console.headless.scenario_build import controller_config
from console.protocol import AddViaPoints, Execute
from console.runtime.clock import VirtualClock
from console.runtime.live import LiveService
from console.runtime.publisher import clearances
from planner.mechanism import chain_forward

#: ``progress(t, t_end, wall)``: simulated seconds reached and to reach, wall seconds so far.
Progress = Callable[[float, float, float], None]
#: Wall-clock seconds between two progress lines of :func:`text_progress`.
PROGRESS_EVERY_S = 2.0


def progress_line(t: float, t_end: float, wall: float) -> str:
    """``t = 12.50 / 40 s (31%), 4.1x real time, 6.7 s left`` (rate and time left once
    there is a rate to tell)."""
    line = f"t = {t:6.2f} / {t_end:g} s ({t / t_end:4.0%})"
    if wall > 0 and t > 0:
        rate = t / wall
        line += f", {rate:.1f}x real time, {(t_end - t) / rate:.1f} s left"
    return line


def text_progress(stream: TextIO | None = None, every_s: float = PROGRESS_EVERY_S) -> Progress:
    """A :data:`Progress` that prints :func:`progress_line` at most every ``every_s`` (s)."""
    last = [0.0]

    def report(t: float, t_end: float, wall: float) -> None:
        if wall - last[0] >= every_s:
            last[0] = wall
            print(f"  {progress_line(t, t_end, wall)}", file=stream or sys.stderr, flush=True)

    return report


@dataclass
class RunSummary:
    """What a headless run measured (SI units). Clearances are to the realised truss."""

    scenario: str
    duration: float
    wall_time: float
    speed: float
    fast_cycles: int
    max_end_displacement: float
    max_end_error: float
    final_end_pose: list[float]
    min_clearance: dict[str, float]
    psm_active_fraction: float
    psm_max_push: float
    fsm_active_fraction: float
    escalations: int
    faults: list[str]
    max_stroke_usage: float
    mode: str
    #: Contact faults latched (the realised truss overlapping an obstacle) and the deepest
    #: overlap seen (m; 0: the arm never touched).
    contacts: int = 0
    max_contact_depth: float = 0.0
    samples: dict = field(default_factory=dict, repr=False)

    def text(self) -> str:
        """A human-readable report."""
        lines = [
            f"scenario {self.scenario}: {self.duration:g} s simulated in {self.wall_time:.2f} s "
            f"({self.speed:.1f}x real time, {self.fast_cycles} fast cycles)",
            f"  end effector: max displacement {self.max_end_displacement * 1e3:.3f} mm, "
            f"max error to target {self.max_end_error * 1e3:.3f} mm, final "
            f"({self.final_end_pose[0]:.4f}, {self.final_end_pose[1]:.4f}, "
            f"{self.final_end_pose[2]:.4f})",
        ]
        for oid, c in self.min_clearance.items():
            lines.append(f"  min clearance {oid}: {c * 1e3:.1f} mm")
        lines += [
            f"  PSM active {self.psm_active_fraction:.0%} of cycles, max push "
            f"{self.psm_max_push * 1e3:.1f} mm; FSM active {self.fsm_active_fraction:.0%}",
            f"  escalations {self.escalations}; faults {self.faults or 'none'}; "
            f"max stroke usage {self.max_stroke_usage:.2f}; final mode {self.mode}",
            f"  contacts {self.contacts}"
            + (f", deepest overlap {self.max_contact_depth * 1e3:.1f} mm" if self.contacts else ""),
        ]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("samples")
        return d


def run_scenario(
    text: str,
    *,
    source: str = "<scenario>",
    duration: float | None = None,
    record: str | Path | None = None,
    progress: bool | Progress | None = False,
    sample_every: int = 10,
    inputs: list[Event] | None = None,
    cycle_sink=None,
    observers=(),
) -> RunSummary:
    """Run a scenario's TOML text on the virtual clock; return what it measured.

    Parameters
    ----------
    text : str
        The scenario file's text.
    duration : float, optional
        Simulated seconds (default: the scenario's).
    record : path, optional
        Write a recording there: MCAP if the name ends in ``.mcap`` (the ``recording``
        extra), JSON lines otherwise (:func:`console.headless.recorder.open_recorder`).
    progress : bool or callable, optional
        True: print a progress line with the rate and the time left to stderr every few
        seconds; a callable is called as ``progress(t, t_end, wall)`` (simulated time
        reached and to reach, s; wall-clock seconds so far) after every half simulated
        second.
    sample_every : int
        Fast cycles between two samples of the true end pose and clearances.
    inputs : list of Event, optional
        Operator commands to issue instead of the scenario's via points and events (replay).
    cycle_sink : callable, optional
        Called with every ``cycle`` record (replay comparison).
    observers : sequence of callables, optional
        Each is subscribed to the controller's frames (``observer(frame)`` every fast
        cycle, :class:`console.runtime.publisher.Frame`), after the run's own bookkeeping:
        for measurements a study needs and the summary does not hold.

    Raises
    ------
    ScenarioError
        The text is not a valid scenario, or the controller refused one of its via points
        or event commands (unless ``[scenario] allow_refused = true``; never on replay,
        whose recorded inputs are re-issued as they were).
    """
    model: ScenarioModel = parse_scenario(text, source)
    config = controller_config(model)
    clock = VirtualClock()
    service = LiveService(config, clock)
    ctl = service.controller
    t_end = model.scenario.duration if duration is None else float(duration)
    recorder = open_recorder(record) if record is not None else None
    events = sorted(model.events, key=lambda e: e.t)
    if model.via_points:  # the scenario's via points are queued and executed at t = 0
        queue = AddViaPoints(points=list(model.via_points))
        events = [Event(t=0.0, command=queue), Event(t=0.0, command=Execute()), *events]
    if inputs is not None:
        events = list(inputs)
    start_pose = chain_forward(ctl.testbed.axes.true_lengths.reshape(-1, 3), ctl.spec).frames[-1]
    samples = {"t": [], "end": [], "target": [], "clearance": [], "psm": [], "modified": [],
               "obstacles": []}  # fmt: skip
    state = {"psm": 0, "usage": 0.0}

    def on_frame(f):
        if recorder is not None or cycle_sink is not None:
            need = cycle_sink is not None or recorder.needs_cycle_record
            rec = cycle_record(f) if need else None
            if recorder is not None:
                recorder.write_frame(f, rec)
            if cycle_sink is not None:
                cycle_sink(rec)
        state["psm"] += bool(f.psm_active)
        if f.fit is not state.get("fit"):  # the fit is refreshed only when it changes
            state["fit"] = f.fit
            state["usage"] = max(state["usage"], float(np.abs(f.fit.usage).max()))
        if f.cycle % sample_every == 0:
            chain = chain_forward(f.true_legs.reshape(-1, 3), ctl.spec)
            samples["t"].append(f.t)
            samples["end"].append(chain.frames[-1].copy())
            samples["target"].append(f.target.copy())
            samples["psm"].append(float(f.psm_amplitudes.max(initial=0.0)))
            lowest = clearances(f.placed, chain.segments())
            samples["clearance"].append(dict(zip(f.placed.ids, lowest, strict=True)))
            if f.cycle % (sample_every * 50) == 0:
                samples["modified"].append((f.t, f.modified.copy(), f.reference.copy()))
                samples["obstacles"].append((f.t, f.placed.obstacles))  # placed shapes

    ctl.subscribe(on_frame)
    for observer in observers:
        ctl.subscribe(observer)
    if recorder is not None:
        via = [(p.x, p.y, p.theta) for p in model.via_points]
        recorder.write_header(make_header(text, source, t_end, model.scenario.seed, via))
    report = text_progress() if progress is True else (progress or None)
    check_refusals = inputs is None and not model.scenario.allow_refused
    wall0 = time.perf_counter()
    try:
        k = 0
        step = min(0.5, t_end)
        t = 0.0
        while t < t_end - 1e-12:
            nxt = min(t + step, t_end)
            while k < len(events) and events[k].t <= nxt:
                service.scheduler.run_until(events[k].t)
                ack = service.submit(to_domain(events[k].command))
                if recorder is not None:
                    recorder.write_input({"t": clock.now(), "ok": ack.ok,
                                          "command": events[k].command.model_dump()})  # fmt: skip
                if check_refusals and not ack.ok:
                    raise ScenarioError(
                        f"{source}: the controller refused the {ack.command} command at "
                        f"t = {events[k].t:g} s: {ack.message} (set `allow_refused = true` "
                        "under [scenario] if the scenario expects it)"
                    )
                k += 1
            service.scheduler.run_until(nxt)
            t = nxt
            if report is not None:
                report(t, t_end, time.perf_counter() - wall0)
        wall = time.perf_counter() - wall0
        summary = _summarise(model, ctl, samples, state, start_pose, t_end, wall)
        if recorder is not None:
            recorder.write_summary(clock.now(), summary.as_dict())
    finally:
        if recorder is not None:
            recorder.close()
    return summary


def _summarise(model, ctl, samples, state, start_pose, t_end, wall) -> RunSummary:
    end = np.array(samples["end"]).reshape(-1, 3)
    target = np.array(samples["target"]).reshape(-1, 3)
    disp = np.hypot(end[:, 0] - start_pose[0], end[:, 1] - start_pose[1]) if end.size else [0.0]
    err = np.hypot(end[:, 0] - target[:, 0], end[:, 1] - target[:, 1]) if end.size else [0.0]
    clear: dict[str, float] = {}
    for row in samples["clearance"]:
        for oid, c in row.items():
            clear[oid] = min(clear.get(oid, math.inf), c)
    snap = ctl.snapshot()
    return RunSummary(
        scenario=model.scenario.name,
        duration=t_end,
        wall_time=wall,
        speed=t_end / wall if wall > 0 else math.inf,
        fast_cycles=ctl.cycle,
        max_end_displacement=float(np.max(disp)),
        max_end_error=float(np.max(err)),
        final_end_pose=[float(v) for v in (end[-1] if end.size else start_pose)],
        min_clearance=clear,
        psm_active_fraction=state["psm"] / max(ctl.cycle, 1),
        psm_max_push=max(samples["psm"], default=0.0),
        fsm_active_fraction=ctl.fsm_active_cycles / max(ctl.slow_cycles, 1),
        escalations=len(ctl.shape.escalator.escalations),
        faults=[f"{f.name} ({f.source})" for f in snap.faults],
        max_stroke_usage=state["usage"],
        mode=snap.mode,
        contacts=ctl.contact.contacts,
        max_contact_depth=ctl.contact.max_depth,
        samples=samples,
    )


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of re-running a recording."""

    cycles: int
    identical: bool
    first_mismatch: int | None
    message: str


def replay(path: str | Path, *, progress: bool | Progress | None = False) -> ReplayResult:
    """Re-run a recording's scenario with its recorded inputs and compare every cycle
    (``progress`` as for :func:`run_scenario`). A recording that lost its end is replayed
    as far as it is whole, and the message says so.

    Raises
    ------
    RecordingError
        The header does not match its checksum.
    ValueError
        Not a recording.
    """
    from console.headless.recorder import RecordingError, read_recording
    from console.protocol import COMMAND

    rec = read_recording(path)
    if rec.header.get("live"):
        raise RecordingError(
            f"{path} is a recording of the live console: its commands came from operators "
            "on the wall clock, so there is no scenario to re-run (open it in Foxglove)"
        )
    inputs = [Event(t=i["t"], command=COMMAND.validate_python(i["command"])) for i in rec.inputs]
    recorded = rec.cycles
    state = {"k": 0, "mismatch": None}

    def compare(cycle: dict) -> None:
        k = state["k"]
        if k >= len(recorded) and not rec.complete:
            return  # past the whole part of a cut recording: nothing to compare with
        if state["mismatch"] is None and (k >= len(recorded) or recorded[k] != cycle):
            state["mismatch"] = k
        state["k"] = k + 1

    duration = rec.header["duration"]
    if not rec.complete:  # up to the last whole cycle (and half a fast period beyond)
        duration = min(duration, recorded[-1]["t"] + 1e-3) if recorded else 1e-3
    run_scenario(
        rec.header["scenario"], source=rec.header.get("source", str(path)),
        duration=duration, inputs=inputs, cycle_sink=compare, progress=progress,
    )  # fmt: skip
    n = state["k"]
    if state["mismatch"] is None and n != len(recorded):
        state["mismatch"] = min(n, len(recorded))
    ok = state["mismatch"] is None
    msg = (
        f"replayed {n} cycles: identical to the recording"
        if ok
        else f"replay diverges from the recording at cycle {state['mismatch']} of {len(recorded)}"
    )
    if not rec.complete:
        msg = f"{rec.note}; {msg} (the whole part, t <= {duration:.3f} s)"
    return ReplayResult(n, ok, state["mismatch"], msg)
