"""A small ControlService test double for transport tests (no controller, no physics).

It keeps the queue, obstacles, mode and e-stop latch that commands change, records every
command it receives (so tests can check nothing invalid got through), refuses via points
farther than ``reach`` from the base, and, once started, publishes a new snapshot object at
``rate_hz`` from its own thread like the real fast loop does.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from console.runtime.commands import Command, Reply, kind_of
from console.runtime.snapshot import LoopTiming, ObstacleState, SensorState, Snapshot

#: Base URL of in-process test clients: the app answers loopback Host names only.
LOOPBACK = "http://127.0.0.1"

N_BAYS = 10
BAY_HEIGHT = 0.488


class FakeService:
    def __init__(self, *, reach: float = 4.8, rate_hz: float = 200.0) -> None:
        self.reach = reach
        self.rate_hz = rate_hz
        self.commands: list[Command] = []
        self.started = 0
        self.stopped = 0
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._cycle = 0
        self._mode = "idle"
        self._estop = False
        self._via: list[tuple[float, float, float]] = []
        self._obstacles: dict[str, ObstacleState] = {}
        self._settings = {"fsm": True, "psm": True, "lsrf": "triangle"}
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._snap = self._build()

    def reset(self) -> None:
        """Back to the state at construction (no via points, obstacles or e-stop)."""
        with self._lock:
            self._mode, self._estop = "idle", False
            self._via.clear()
            self._obstacles.clear()
            self._settings = {"fsm": True, "psm": True, "lsrf": "triangle"}
            self._snap = self._build()

    # ControlService -------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        return self._snap

    def fresh_snapshot(self, timeout_s: float = 0.0) -> Snapshot:
        return self._snap  # commands apply at once here

    def scenario_names(self) -> list[str]:
        return ["default", "obstacle_course"]

    def start(self) -> None:
        with self._lock:
            self.started += 1
            if self._thread is None and self.rate_hz > 0:
                self._halt.clear()
                self._thread = threading.Thread(target=self._run, daemon=True)
                self._thread.start()

    def stop(self) -> None:
        with self._lock:
            self.stopped += 1
            thread, self._thread = self._thread, None
        self._halt.set()
        if thread is not None:
            thread.join(timeout=2.0)

    def submit(self, command: Command) -> Reply:
        with self._lock:
            self.commands.append(command)
            ok, message = self._apply(command)
            self._snap = self._build()
            return Reply(command.id, kind_of(command), ok, message, self._snap.t, 1 if ok else None)

    def health(self) -> dict:
        snap = self._snap
        return {"status": "ok", "reasons": [], "cycle": snap.cycle, "t": snap.t,
                "safety": snap.safety, "faults": []}  # fmt: skip

    # internals ------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._halt.wait(period):
            with self._lock:
                self._cycle += 1
                self._snap = self._build()

    def _apply(self, c: Command) -> tuple[bool, str]:
        kind = kind_of(c)
        if kind == "estop":
            self._estop, self._mode = True, "estop"
            return True, "e-stop latched"
        if kind == "rearm":
            self._estop, self._mode = False, "idle"
            return True, ""
        if self._estop and kind not in {"reset_faults", "clear_via_points"}:
            return False, "e-stop latched: re-arm first"
        if kind == "via_points":
            for i, p in enumerate(c.points):
                if math.hypot(p.x, p.y) > self.reach or p.y < 0:
                    return False, f"via point {i} ({p.x:g}, {p.y:g}) is out of reach"
            if c.replace:
                self._via.clear()
            self._via.extend((p.x, p.y, p.theta) for p in c.points)
            return True, f"{len(c.points)} queued"
        if kind == "clear_via_points":
            self._via.clear()
            return True, ""
        if kind == "execute":
            if not self._via:
                return False, "no via points queued"
            self._mode = "executing"
            return True, ""
        if kind == "add_circle":
            oid = c.obstacle_id or f"o{len(self._obstacles)}"
            pts = np.array([c.shape.center])
            self._obstacles[oid] = ObstacleState(oid, "circle", pts, c.shape.radius, False, 1.0)
            return True, oid
        if kind == "move_obstacle":
            if c.obstacle_id not in self._obstacles:
                return False, f"no obstacle {c.obstacle_id!r}"
            o = self._obstacles[c.obstacle_id]
            pts = np.array([c.xy])
            self._obstacles[o.id] = ObstacleState(o.id, o.kind, pts, o.size, False, 1.0)
            return True, ""
        if kind == "remove_obstacle":
            if self._obstacles.pop(c.obstacle_id, None) is None:
                return False, f"no obstacle {c.obstacle_id!r}"
            return True, ""
        if kind == "load_scenario":
            if c.name not in self.scenario_names():
                return False, f"no scenario {c.name!r}"
            return True, ""
        if kind == "jog":
            self._mode = "jogging"
        if kind == "pause":
            self._mode = "paused"
        return True, ""

    def _build(self) -> Snapshot:
        n = N_BAYS
        y = np.linspace(0.0, n * BAY_HEIGHT, 2 * n + 1)
        backbone = np.stack([np.zeros_like(y), y], axis=1)
        frames = np.stack([np.zeros(n + 1), np.arange(n + 1) * BAY_HEIGHT, np.zeros(n + 1)], 1)
        legs = np.full((n, 3), 0.5)
        sensors = tuple(
            SensorState(
                id=i,
                name=f"s{i}",
                kind="us" if i % 2 else "ir",
                s=0.4 * i,
                side=1 if i % 4 < 2 else -1,
                position=(0.15, 0.4 * i),
                axis=(1.0, 0.0),
                half_angle=0.2,
                max_range=1.5,
                reading=1.0 if i % 2 else None,
                detected=None if i % 2 else False,
                t=0.0,
                age=0.0,
            )
            for i in range(8)
        )
        end = np.array([0.0, n * BAY_HEIGHT, 0.0])
        via = np.array(self._via, dtype=float).reshape(-1, 3)
        t = time.monotonic() - self._t0
        timing = (LoopTiming("fast", 0.002, 500.0, self._cycle, 0, 1e-5, 5e-5, 1e-4),)
        return Snapshot(
            t=t,
            cycle=self._cycle,
            mode=self._mode,
            estop=self._estop,
            faults=(),
            safety="estopped" if self._estop else "armed",
            estops=0,
            end_pose=end,
            end_target=end,
            end_error=np.zeros(3),
            reference=backbone,
            modified=backbone,
            frames=frames,
            truss=np.zeros((4 * n + 1, 2, 2)),
            legs_commanded=legs,
            legs_measured=legs,
            stroke_usage=np.zeros((n, 3)),
            sensors=sensors,
            psm_amplitudes=np.zeros(4),
            psm_active=(),
            fsm_active=(),
            escalations=(),
            via_points=via,
            via_index=0,
            obstacles=tuple(self._obstacles.values()),
            min_clearance=math.inf,
            timing=timing,
            settings=dict(self._settings),
        )


def unthrottled_app(token: str, **settings):
    """(service, app): a FakeService behind an app whose lease never goes stale and whose
    rate limit never bites, for tests that send thousands of generated requests."""
    from console.api import create_app
    from console.settings import ConsoleSettings

    service = FakeService(rate_hz=0)
    base = dict(token=token, line_enabled=False, lease_timeout_s=3600.0, rate_limit_hz=1e6,
                rate_limit_burst=100_000)  # fmt: skip
    return service, create_app(service, ConsoleSettings(**{**base, **settings}))
