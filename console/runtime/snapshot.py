"""The state record: one immutable snapshot per fast cycle.

The snapshot is the single source for the API, the browser view and the recorder. Arrays
are read-only numpy arrays (SI units); :meth:`Snapshot.to_public` turns one into the JSON
contract of ``GET /api/state`` (see docs/API.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from operator import attrgetter

import numpy as np


def _quick_pickle(cls):
    """Give a frozen slotted dataclass a ``__getstate__`` / ``__setstate__`` on its field
    names taken once: the dataclasses' own look the fields up on every call, most of the
    time a snapshot (some 40 of these records) takes to pickle 30 times a second. The state
    is the same list of field values, in field order."""
    names = tuple(f.name for f in fields(cls))
    values = attrgetter(*names)
    setattr_ = object.__setattr__

    def __getstate__(self):
        return list(values(self)) if len(names) > 1 else [values(self)]

    def __setstate__(self, state):
        for name, value in zip(names, state, strict=True):
            setattr_(self, name, value)

    cls.__getstate__, cls.__setstate__ = __getstate__, __setstate__
    return cls


@_quick_pickle
@dataclass(frozen=True, slots=True)
class Fault:
    """A latched fault: stays until the operator resets it.

    Attributes
    ----------
    name : str
        Stable machine-readable name, e.g. ``sensor_silent``, ``actuator_stall``,
        ``bus_stuck_bit``, ``module_missing``, ``solver_nan``, ``loop_overrun``.
    source : str
        What raised it, e.g. ``sensor 23``, ``axis 7``, ``fsm``, ``fast loop``.
    message : str
        What happened, for a person.
    t : float
        Controller time it latched (s).
    bays : tuple[int, ...]
        Bays involved (for highlighting), possibly empty.
    """

    name: str
    source: str
    message: str
    t: float
    bays: tuple[int, ...] = ()


@_quick_pickle
@dataclass(frozen=True, slots=True)
class Escalation:
    """PSM could not do the deformation locally; the FSM was asked to redistribute."""

    sensor_ids: tuple[int, ...]
    bays: tuple[int, ...]
    reason: str
    t: float


@_quick_pickle
@dataclass(frozen=True, slots=True)
class SensorState:
    """One sensor's pose on the realised arm and its latest reading.

    ``reading`` is the ultrasonic range (m) or None for no echo; ``detected`` the IR flag.
    ``t`` is when that reading completed (s), ``age`` how old it is at the snapshot (s);
    both are None before the first reading. ``fault`` names a latched sensor fault.
    """

    id: int
    name: str
    kind: str
    s: float
    side: int
    position: tuple[float, float]
    axis: tuple[float, float]
    half_angle: float
    max_range: float
    reading: float | None
    detected: bool | None
    t: float | None
    age: float | None
    fault: str | None = None


@_quick_pickle
@dataclass(frozen=True, slots=True)
class ObstacleState:
    """An obstacle where it is now: ``kind`` is circle, polygon or wall.

    ``points`` is (1, 2) centre for a circle, (k, 2) vertices for a polygon, (2, 2) end
    points for a wall; ``size`` the radius (circle) or thickness (wall), 0 for a polygon.
    ``clearance`` is the distance from the realised arm's backbone (m, negative = contact).
    """

    id: str
    kind: str
    points: np.ndarray
    size: float
    moving: bool
    clearance: float


@_quick_pickle
@dataclass(frozen=True, slots=True)
class LoopTiming:
    """Achieved rate and lateness of one loop over a recent window."""

    name: str
    period: float
    rate_hz: float
    cycles: int
    overruns: int
    lateness_p50: float
    lateness_p99: float
    lateness_max: float


@_quick_pickle
@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything about one fast cycle (m, rad, s).

    Attributes
    ----------
    t : float
        Controller time (s).
    cycle : int
        Fast-cycle counter.
    mode : str
        ``idle``, ``executing``, ``paused``, ``jogging``, ``homing``, ``estop`` or ``fault``.
    estop : bool
        The e-stop is latched.
    faults : tuple[Fault, ...]
        Latched faults.
    safety : str
        The safety latch: ``armed`` (the planners move the arm), ``held`` (re-armed, holding
        until a motion command: execute, resume, home or jog), ``estopped`` or ``faulted``.
    estops : int
        E-stop requests applied so far (a snapshot with ``estops >= n`` shows the n-th).
    end_pose : ndarray, shape (3,)
        Realised end pose (x, y, θ) from the measured legs.
    end_target : ndarray, shape (3,)
        Current end-pose target of the task planner.
    end_error : ndarray, shape (3,)
        end_target − end_pose (angle wrapped).
    reference : ndarray, shape (n+1, 2)
        FSM reference backbone.
    modified : ndarray, shape (n+1, 2)
        PSM-modified backbone (equal to ``reference`` when PSM is idle).
    frames : ndarray, shape (n_bays+1, 3)
        Realised plate frames (x, y, θ) from the measured legs.
    truss : ndarray, shape (n_segments, 2, 2)
        Realised truss line segments (plates, then legs bay-major: left, right, diagonal).
    legs_commanded, legs_measured, stroke_usage : ndarray, shape (n_bays, 3)
        Leg commands and ADC read-backs (m); usage of the measured legs (0 mid, 1 limit).
    sensors : tuple[SensorState, ...]
    psm_amplitudes : ndarray, shape (n_ir,)
        PSM push per IR sensor (m).
    psm_active, fsm_active : tuple[int, ...]
        Sensor ids whose detections currently deform the shape (PSM) / push the FSM.
    escalations : tuple[Escalation, ...]
        Escalations raised in the last window.
    via_points : ndarray, shape (k, 3)
        Queued via points (x, y, θ); ``via_index`` is the next one to reach.
    obstacles : tuple[ObstacleState, ...]
    min_clearance : float
        Smallest obstacle clearance of the realised arm (m); inf without obstacles.
    timing : tuple[LoopTiming, ...]
    settings : dict
        Planner settings in force (FSM/PSM on, LSRF, gains).
    applied : int
        Commands the controller had applied by this cycle (counted from its start, in the
        order accepted): a snapshot with ``applied >= n`` shows the n-th accepted command.
    obstacle_map : ndarray, shape (M, 3), or None
        The obstacle map's points: x, y (m, base frame) and weight in [0, 1]; None when
        the map is off (the public state then has no ``obstacle_map`` key).
    """

    t: float
    cycle: int
    mode: str
    estop: bool
    faults: tuple[Fault, ...]
    safety: str
    estops: int
    end_pose: np.ndarray
    end_target: np.ndarray
    end_error: np.ndarray
    reference: np.ndarray
    modified: np.ndarray
    frames: np.ndarray
    truss: np.ndarray
    legs_commanded: np.ndarray
    legs_measured: np.ndarray
    stroke_usage: np.ndarray
    sensors: tuple[SensorState, ...]
    psm_amplitudes: np.ndarray
    psm_active: tuple[int, ...]
    fsm_active: tuple[int, ...]
    escalations: tuple[Escalation, ...]
    via_points: np.ndarray
    via_index: int
    obstacles: tuple[ObstacleState, ...]
    min_clearance: float
    timing: tuple[LoopTiming, ...] = ()
    settings: dict = field(default_factory=dict)
    applied: int = 0
    obstacle_map: np.ndarray | None = None

    def to_public(self, *, detail: bool = True) -> dict:
        """The JSON-ready dict of ``GET /api/state`` (lists and plain numbers only).

        ``detail=False`` leaves out the heavy arrays (backbones, truss) for light clients.
        """
        ex, ey, et = (float(v) for v in self.end_pose)
        out = {
            "t": self.t,
            "cycle": self.cycle,
            "mode": self.mode,
            "estop": self.estop,
            "safety": self.safety,
            "faults": [
                {
                    "name": f.name,
                    "source": f.source,
                    "message": f.message,
                    "t": f.t,
                    "bays": list(f.bays),
                }
                for f in self.faults
            ],
            "end_effector": {"x": ex, "y": ey, "theta": et},
            "end_target": dict(zip(("x", "y", "theta"), map(float, self.end_target), strict=True)),
            "end_error": dict(zip(("x", "y", "theta"), map(float, self.end_error), strict=True)),
            "legs": _rounded(self.legs_measured),
            "legs_commanded": _rounded(self.legs_commanded),
            "stroke_usage": _rounded(self.stroke_usage),
            "sensors": [
                {
                    "id": s.id,
                    "name": s.name,
                    "kind": s.kind,
                    "s": s.s,
                    "side": s.side,
                    "position": [round(v, PUBLIC_DECIMALS) for v in s.position],
                    "axis": [round(v, PUBLIC_DECIMALS) for v in s.axis],
                    "reading": _round_or_none(s.reading) if s.kind == "us" else s.detected,
                    "t": _round_or_none(s.t),
                    "age": _round_or_none(s.age),
                    "fault": s.fault,
                }
                for s in self.sensors
            ],
            "psm_active": list(self.psm_active),
            "fsm_active": list(self.fsm_active),
            "escalations": [
                {
                    "sensor_ids": list(e.sensor_ids),
                    "bays": list(e.bays),
                    "reason": e.reason,
                    "t": e.t,
                }
                for e in self.escalations
            ],
            "via_points": [
                {"x": float(v[0]), "y": float(v[1]), "theta": float(v[2])} for v in self.via_points
            ],
            "via_index": self.via_index,
            "obstacles": [
                {
                    "id": o.id,
                    "kind": o.kind,
                    "points": _rounded(o.points),
                    "size": o.size,
                    "moving": o.moving,
                    "clearance": _finite_or_none(o.clearance),
                }
                for o in self.obstacles
            ],
            "min_clearance": _finite_or_none(self.min_clearance),
            "timing": [
                {
                    "name": lt.name,
                    "period": lt.period,
                    "rate_hz": lt.rate_hz,
                    "cycles": lt.cycles,
                    "overruns": lt.overruns,
                    "lateness_p50": lt.lateness_p50,
                    "lateness_p99": lt.lateness_p99,
                    "lateness_max": lt.lateness_max,
                }
                for lt in self.timing
            ],
            "settings": dict(self.settings),
        }
        if self.obstacle_map is not None:
            out["obstacle_map"] = _rounded(self.obstacle_map)
        if detail:
            out["backbone"] = _rounded(self.modified)
            out["reference"] = _rounded(self.reference)
            out["frames"] = _rounded(self.frames)
            out["truss"] = _rounded(self.truss)
        return out


PUBLIC_DECIMALS = 5
"""Numbers in the public JSON state are rounded to 1e-5 (10 µm, 10 µrad): far below the
sensor noise and the servo's resolution, and it cuts every state frame from 18 KB to about
10 KB, which is what 50 viewers at 30 Hz cost the server."""


def _rounded(a: np.ndarray) -> list:
    return np.round(a, PUBLIC_DECIMALS).tolist()


def _round_or_none(x: float | None) -> float | None:
    return None if x is None else round(x, PUBLIC_DECIMALS)


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None
