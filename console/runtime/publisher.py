"""The publisher: one immutable frame per fast cycle, snapshots built from it on demand.

Each fast cycle publishes a :class:`Frame` of references to values no one mutates
afterwards; the full :class:`~console.runtime.snapshot.Snapshot` (sensor states, truss,
clearances) is derived from the newest frame on first request and cached, so the loop
never pays for snapshots nobody reads. Observers (runner, recorder) register with
:meth:`Publisher.subscribe` and are called with every frame, in the loop thread.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from console.runtime.snapshot import ObstacleState, SensorState, Snapshot
from planner.mechanism import stroke_usage
from planner.obstacle_map import table_of
from planner.pose import wrap_angle
from planner.sensors import SensorArray
from planner.world import Circle, ConvexPolygon, PlacedWorld, World


class Publisher:
    """The newest frame, its snapshot (thread-safe reads) and the frame observers."""

    def __init__(self) -> None:
        self.frame: Frame | None = None
        self._snapshot: tuple[Frame, Snapshot] | None = None
        self._observers: list[Callable[[Frame], None]] = []
        self._lock = threading.Lock()

    def subscribe(self, observer: Callable[[Frame], None]) -> Callable[[], None]:
        """Call ``observer(frame)`` after every fast cycle (loop thread; keep it short).
        Returns a function that unsubscribes it."""
        with self._lock:
            self._observers = [*self._observers, observer]

        def unsubscribe() -> None:
            with self._lock:
                self._observers = [o for o in self._observers if o is not observer]

        return unsubscribe

    def publish(self, frame: Frame) -> None:
        """Make ``frame`` the newest (loop thread) and hand it to the observers."""
        self.frame = frame
        for observer in self._observers:
            observer(frame)

    def snapshot(self) -> Snapshot:
        """The snapshot of the newest frame (any thread; built once per frame)."""
        frame = self.frame
        cached = self._snapshot
        if cached is not None and cached[0] is frame:
            return cached[1]
        snap = build_snapshot(frame)
        self._snapshot = (frame, snap)
        return snap


@dataclass(frozen=True)
class Frame:
    """What one fast cycle publishes: references to values no one mutates afterwards.

    ``safety`` is the latch's state (armed, held, estopped, faulted), ``estops`` the e-stop
    requests applied so far, ``fit`` the commanded shape's FitResult (legs, usage),
    ``obstacle_map`` the mapped points (M, 3): x, y (m), weight (None: no map). A composed
    frame builds ``obstacle_map`` on first read, from the map's parts as they were in its
    cycle (:meth:`planner.obstacle_map.ObstacleMap.table_parts`): the same values, and
    no cost for the frames no snapshot reads.
    """

    t: float
    cycle: int
    applied: int
    mode: str
    estop: bool
    faults: tuple
    safety: str
    estops: int
    fit: object
    chain: object
    true_legs: np.ndarray
    target: np.ndarray
    reference: np.ndarray
    modified: np.ndarray
    legs_cmd: np.ndarray
    latest: dict
    sensors: SensorArray
    positions: np.ndarray
    axes: np.ndarray
    psm_amplitudes: np.ndarray
    psm_active: tuple
    fsm_active: tuple
    escalations: tuple
    via: tuple
    via_index: int
    world: World
    placed: object
    timing: tuple
    settings: dict
    obstacle_map: np.ndarray | None = None


class _MapTable:
    """``Frame.obstacle_map`` of a composed frame: the table made from the map parts the
    frame holds (``_map_parts``) on first read, then kept in the frame (a frame made by
    ``Frame(...)`` holds its table from the start and never gets here)."""

    def __get__(self, frame, owner=None):
        if frame is None:
            return None  # the field's default
        parts = frame.__dict__.get("_map_parts")
        table = None if parts is None else table_of(parts)
        if table is not None:
            table.setflags(write=False)
        frame.__dict__["obstacle_map"] = table  # an instance value wins from now on
        return table


Frame.obstacle_map = _MapTable()


def build_snapshot(f: Frame) -> Snapshot:
    chain = f.chain
    spec = chain.spec
    end = chain.frames[-1]
    err = f.target - end
    err[2] = wrap_angle(err[2])
    faulted = {fault.source: fault.name for fault in f.faults}
    sensors = []
    positions, axes = f.positions.tolist(), f.axes.tolist()  # Python floats, as float()
    for k, sp in enumerate(f.sensors.specs):
        r = f.latest.get(sp.id)
        sensors.append(
            SensorState(
                sp.id, sp.name, sp.kind, sp.s, 0 if sp.side == "front" else int(sp.side),
                tuple(positions[k]), tuple(axes[k]),
                sp.half_angle, sp.max_range,
                None if r is None else r.distance,
                None if r is None else r.detected,
                None if r is None else r.t,
                None if r is None else f.t - r.t,
                faulted.get(f"sensor {sp.id}"),
            )
        )  # fmt: skip
    truss = chain.segments()
    obstacles = []
    min_clear = math.inf
    for shape, c in zip(f.placed.obstacles, clearances(f.placed, truss), strict=True):
        min_clear = min(min_clear, c)
        obstacles.append(_obstacle_state(shape, f.world, c))
    return Snapshot(
        t=f.t,
        cycle=f.cycle,
        applied=f.applied,
        mode=f.mode,
        estop=f.estop,
        faults=f.faults,
        safety=f.safety,
        estops=f.estops,
        end_pose=_ro(end),
        end_target=_ro(f.target),
        end_error=_ro(err),
        reference=_ro(f.reference),
        modified=_ro(f.modified),
        frames=_ro(chain.frames),
        truss=_ro(truss),
        legs_commanded=_ro(f.legs_cmd),
        legs_measured=_ro(chain.legs),
        stroke_usage=_ro(stroke_usage(chain.legs, spec)),
        sensors=tuple(sensors),
        psm_amplitudes=_ro(f.psm_amplitudes),
        psm_active=f.psm_active,
        fsm_active=f.fsm_active,
        escalations=f.escalations,
        via_points=_ro(np.array([v.as_array() for v in f.via]).reshape(-1, 3)),
        via_index=f.via_index,
        obstacles=tuple(obstacles),
        min_clearance=min_clear,
        timing=f.timing,
        settings=dict(f.settings),
        obstacle_map=None if f.obstacle_map is None else _ro(f.obstacle_map),
    )


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def truss_samples(truss: np.ndarray, per_segment: int = 4) -> np.ndarray:
    """Points along every truss segment (m), shape (n_seg·(per_segment+1), 2)."""
    w = np.linspace(0.0, 1.0, per_segment + 1)[None, :, None]
    pts = truss[:, None, 0, :] * (1.0 - w) + truss[:, None, 1, :] * w
    return pts.reshape(-1, 2)


def clearances(placed: PlacedWorld, truss: np.ndarray) -> list[float]:
    """Each obstacle's clearance (m, world order) to the truss (n_seg, 2, 2): the least
    signed distance over :func:`truss_samples` (negative: inside a solid obstacle)."""
    return placed.obstacle_distances(truss_samples(truss)).min(axis=0).tolist()


def _obstacle_state(placed_shape, world: World, clearance: float) -> ObstacleState:
    moving = not world.obstacles[world.index(placed_shape.id)].motion.is_static
    if isinstance(placed_shape, Circle):
        return ObstacleState(
            placed_shape.id, "circle", _ro([placed_shape.center]), placed_shape.radius, moving,
            clearance,
        )  # fmt: skip
    if isinstance(placed_shape, ConvexPolygon):
        return ObstacleState(
            placed_shape.id, "polygon", _ro(placed_shape.vertices), 0.0, moving, clearance
        )
    return ObstacleState(
        placed_shape.id, "wall", _ro([placed_shape.a, placed_shape.b]), placed_shape.thickness,
        moving, clearance,
    )  # fmt: skip


def compose_frame(ctl, chain, placed) -> Frame:
    """The frame of controller ``ctl``'s current cycle, on the realised arm ``chain`` in
    the world ``placed`` (references to the parts' current values, a few copies)."""
    return FrameComposer().compose(ctl, chain, placed)


class FrameComposer:
    """Composes one controller's frames, cycle after cycle (loop thread).

    What a frame holds that changes only on a command or a slow cycle (the target pose as
    an array, the planner settings) is built when it changes and shared, read-only, by the
    frames that follow; the frame itself is built without the dataclass's per-field
    ``__setattr__`` of a frozen ``__init__``.
    """

    def __init__(self) -> None:
        self._target: tuple = (None, None)  # (the task's target Pose, its array)
        self._settings: tuple = (None, None)  # (what the settings are made of, the dict)

    def compose(self, ctl, chain, placed) -> Frame:
        """The frame of controller ``ctl``'s current cycle (see :func:`compose_frame`)."""
        book, shape, latch = ctl.book, ctl.shape, ctl.latch
        physics = ctl.testbed.physics
        pose = ctl.task.target
        if pose is not self._target[0]:
            target = pose.as_array()
            target.setflags(write=False)
            self._target = (pose, target)
        fsm_config, ir_push = book.fsm_config, shape.ir_push
        memory = ctl.memory
        key = (book.fsm_enabled, book.psm_enabled, shape.lsrf, fsm_config, ir_push,
               memory.enabled, memory.decay_s)  # fmt: skip
        if key != self._settings[0]:
            self._settings = (key, {
                "fsm": book.fsm_enabled, "psm": book.psm_enabled, "lsrf": shape.lsrf,
                "fsm_push_gain": fsm_config.push_gain,
                "safety_distance": fsm_config.safe_distance,
                "psm_push_rate": ir_push.growth_rate,
                "obstacle_map": memory.enabled, "obstacle_map_decay_s": memory.decay_s,
            })  # fmt: skip
        frame = object.__new__(Frame)
        frame.__dict__.update(
            t=ctl.t, cycle=ctl.cycle, applied=ctl.applied, mode=ctl.mode(),
            estop=latch.estop, faults=tuple(latch.faults.values()), safety=latch.state.value,
            estops=latch.estops_applied, fit=shape.fit, chain=chain,
            true_legs=ctl.testbed.axes.true_lengths.copy(),
            target=self._target[1], reference=shape.reference.points,
            modified=shape.modified.points,
            legs_cmd=shape.legs_cmd.reshape(ctl.spec.n_bays, 3), latest=ctl.sensing.latest,
            sensors=ctl.sensors, positions=physics.positions, axes=physics.axes,
            psm_amplitudes=shape.psm_state.amplitudes,
            psm_active=ctl.psm_active_ids(), fsm_active=ctl.fsm_active_ids(),
            escalations=tuple(shape.escalator.escalations),
            via=tuple(v.pose for v in book.via), via_index=book.via_index, world=book.world,
            placed=placed, timing=ctl.timing, settings=self._settings[1],
        )  # fmt: skip
        _set_map_table(frame.__dict__, memory)
        return frame


#: The table of an empty obstacle map, (0, 3), shared read-only by the frames.
_EMPTY_TABLE = np.empty((0, 3))
_EMPTY_TABLE.setflags(write=False)


def _set_map_table(fields: dict, memory) -> None:
    """A frame's ``obstacle_map`` (into its ``fields``): None when the map is off, the
    shared empty table for an empty map (an idle console maps nothing), else the map's
    parts, made into ``memory.table()``'s (M, 3) x, y (m), weight on first read."""
    if not memory.enabled:
        fields["obstacle_map"] = None
    elif len(memory.map) == 0:
        fields["obstacle_map"] = _EMPTY_TABLE
    else:
        fields["_map_parts"] = memory.map.table_parts()
