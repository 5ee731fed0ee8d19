"""Obstacle memory (fast loop): the obstacle map fed with every cycle's readings, and what
it means for the PSM and the FSM.

Each fast cycle the readings the sensor intake polled in that cycle become evidence in a
:class:`planner.obstacle_map.ObstacleMap` (ultrasonic arcs and free cones, IR points and
free segments), at the poses the emulated beams were read from on the realised arm (the
ones sensing uses). Then:

* **PSM**: a mapped point in an IR station's strip counts as a detection for that station
  (:meth:`ObstacleMap.station_hits`, asked through a :class:`StationWatch`, which skips
  the stations no point can have entered since it last looked): the rectangle from the
  station's surface out to its threshold (its reach) and along the arm half-way to the
  neighbouring stations on the same side. An IR sensor sees only its narrow cone; the
  strip between two stations is watched by none of them, and an obstacle that slid there
  (or that the arm slid past) is remembered by the map for its decay time. The test is
  conservative in the sense that matters: a station pushes only while a point the map
  still holds lies in its strip, so once later readings see the place free (or the point
  ages out) the push is released as after any detection (held ``ir_hold_s``, then
  relaxed). A silent station's own cone is the one part of its strip it watches itself,
  and its reading now is fresher than the map there: a point in that cone (the station's
  own detection of a cycle ago, which the map forgets over a few free readings) does not
  count for it. Otherwise each detection at the edge of the IR range would go on growing
  the push for those cycles after the sensor reads free (on the §5 experiment the end
  effector then moved 1.2 mm).
* **FSM**: :meth:`ObstacleMemory.points` are the job's ``obstacle_points``.

``enabled = False`` (the ``obstacle_map`` setting off) feeds nothing and changes nothing:
the detections pass through as they are and the job has no obstacle points, so runs are
bit-identical to a controller without the map.
"""

from __future__ import annotations

import numpy as np

from planner.obstacle_map import ObstacleMap, ObstacleMapConfig, StationWatch
from planner.sensors import SensorArray


def station_half_lengths(sensors: SensorArray, rows: np.ndarray) -> np.ndarray:
    """Half the larger arc-length gap from each station to its neighbours on the same side.

    Parameters
    ----------
    sensors : SensorArray
        The layout.
    rows : ndarray of int, shape (k,)
        The stations' rows in ``sensors``.

    Returns
    -------
    ndarray, shape (k,)
        h_k (m); 0 for a station alone on its side.
    """
    s, side = sensors.s[rows], sensors.side[rows] + 2.0 * sensors.front[rows]
    half = np.zeros(rows.size)
    for value in np.unique(side):
        group = np.flatnonzero(side == value)
        order = group[np.argsort(s[group], kind="stable")]
        gaps = np.diff(s[order])
        if gaps.size:
            before = np.concatenate([[0.0], gaps])
            after = np.concatenate([gaps, [0.0]])
            half[order] = 0.5 * np.maximum(before, after)
    return half


class ObstacleMemory:
    """The controller's obstacle map and its use (module docstring).

    Parameters
    ----------
    sensors : SensorArray
        The layout (rows as in the sensor intake and the emulated physics).
    enabled : bool
        Feed and use the map.
    decay_s : float
        The map's decay time τ (s, see :class:`ObstacleMapConfig`).
    t0 : float
        Start time (s).
    """

    def __init__(self, sensors: SensorArray, enabled: bool, decay_s: float, t0: float = 0.0):
        self.sensors = sensors
        self._ir_rows = ir = np.flatnonzero(~sensors.us)
        # the IR rows of the pose arrays: a slice (a view, no copy) when they are one block
        block = ir.size and np.array_equal(ir, np.arange(ir[0], ir[0] + ir.size))
        self._ir_take = slice(int(ir[0]), int(ir[0]) + ir.size) if block else ir
        self._reach = sensors.max_range[self._ir_rows]
        self._half = station_half_lengths(sensors, self._ir_rows)
        self._no_hits = np.zeros(ir.size, dtype=bool)  # station_hits when none is hit
        self._no_hits.setflags(write=False)
        self._tan = sensors.sin_a[self._ir_rows] / sensors.cos_a[self._ir_rows]  # tan α
        self.enabled = bool(enabled)
        self._new_map(ObstacleMap(sensors, ObstacleMapConfig(decay_s=decay_s), t0))

    def _new_map(self, obstacle_map: ObstacleMap) -> None:
        self.map = obstacle_map
        self._watch = StationWatch(obstacle_map, self._reach, self._half)
        self.station_hits = self._no_hits

    @property
    def decay_s(self) -> float:
        return self.map.config.decay_s

    def configure(self, enabled: bool | None = None, decay_s: float | None = None) -> None:
        """Switch the map on or off, or change its decay time (s); either starts it empty.

        Raises ValueError (naming ``decay_s`` and its bound) for a decay time the map
        refuses, changing nothing.
        """
        config = self.map.config
        if decay_s is not None and decay_s != config.decay_s:
            config = ObstacleMapConfig(decay_s=decay_s)  # checks the bound
        if enabled is not None and bool(enabled) != self.enabled:
            self.enabled = bool(enabled)
        else:
            if config is self.map.config:
                return
        self._new_map(ObstacleMap(self.sensors, config, self.map.t))

    def step(self, t: float, polled, positions: np.ndarray, axes: np.ndarray,
             detected: np.ndarray) -> np.ndarray:  # fmt: skip
        """Feed this cycle's readings; return the IR detections the PSM acts on.

        Parameters
        ----------
        t : float
            Controller time (s).
        polled : Polled
            The readings the buses delivered in this cycle, one per sensor
            (``console.runtime.sensing.Polled``: layout rows, ranges, detections).
        positions, axes : ndarray, shape (n_sensors, 2)
            Every sensor's position (m) and unit axis when last read (the emulated
            physics' arrays, rows as in the layout).
        detected : ndarray of bool, shape (n_ir,)
            The IR sensors' own detections (the sensor intake's).

        Returns
        -------
        ndarray of bool, shape (n_ir,)
            ``detected``, or where the map holds a point in a station's strip as well.
        """
        if not self.enabled:
            return detected
        rows, ranges, det = polled
        # the unchecked update: rows come from the layout, poses from the emulated beams
        # (finite, unit axes), ranges from the bus (>= 0 m or none), t from the loop clock
        self.map._update(t, rows, positions[rows], axes[rows], ranges, det)
        ir = self._ir_take
        hits = self._watch._hits(positions[ir], axes[ir])
        if hits is None:  # no point in any strip (or no point at all)
            self.station_hits = self._no_hits
            return detected
        silent = (hits > detected).nonzero()[0]  # hit and not detected
        if silent.size:  # a silent station's own cone: its reading is fresher (module doc)
            hits = hits.copy()
            hits[silent] = self._outside_own_cone(silent, positions, axes)
        self.station_hits = hits
        return detected | hits

    def _outside_own_cone(self, stations: np.ndarray, positions: np.ndarray,
                          axes: np.ndarray) -> np.ndarray:  # fmt: skip
        """(k,) bool: a mapped point lies in each station's strip but not in its own cone
        (|across| ≤ along tan α), where its silent reading says free (module doc)."""
        rows = self._ir_rows[stations]
        d = self.map.points()[None, :, :] - positions[rows][:, None, :]  # (k, M, 2)
        a = axes[rows][:, None, :]
        along = d[..., 0] * a[..., 0] + d[..., 1] * a[..., 1]
        across = np.abs(d[..., 1] * a[..., 0] - d[..., 0] * a[..., 1])
        strip = (along >= 0.0) & (along <= self._reach[stations][:, None])
        strip &= across <= self._half[stations][:, None]
        own = across <= along * self._tan[stations][:, None]
        return (strip & ~own).any(axis=1)

    def points(self) -> np.ndarray | None:
        """The job's ``obstacle_points`` (M, 2) m, base frame; None when disabled."""
        return self.map.points() if self.enabled else None

    def table(self) -> np.ndarray | None:
        """(M, 3) x, y (m), weight for the snapshot; None when disabled."""
        return self.map.table() if self.enabled else None
