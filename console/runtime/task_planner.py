"""The task planner: where the end effector should be, cycle by cycle (slow loop).

It moves the end-pose target along the queued via points at a bounded speed, follows a
jog velocity with a watchdog (a stream that stops ramps to zero), or returns the rest
shape to the straight backbone (homing). Modes: ``idle``, ``executing``, ``paused``,
``jogging``, ``homing``. The via points themselves are the command book's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.fsm import FSMState
from planner.kinematics import ModalKinematics
from planner.pose import Pose


@dataclass(frozen=True)
class TaskTuning:
    """Fixed parameters (see ``ControllerConfig``): speeds m/s and rad/s, times s."""

    task_speed: float
    task_rate: float
    via_tolerance: float
    jog_timeout_s: float
    jog_stop_s: float
    jog_reach: float


@dataclass
class _Jog:
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = -math.inf


class TaskPlanner:
    """Target motion for one arm of length ``length`` (m).

    Parameters
    ----------
    book : CommandBook
        Holds the via points (``via``, a list of ViaTarget) and ``via_index``.
    kin : ModalKinematics
        The rest shape's kinematics (homing maps its shape to an end pose).
    length : float
        Arm length L (m).
    tuning : TaskTuning
    """

    def __init__(self, book, kin: ModalKinematics, length: float, tuning: TaskTuning):
        self.book, self.kin, self.length, self.tuning = book, kin, float(length), tuning
        self.target = Pose(0.0, self.length, 0.0)
        self.mode = "idle"
        self._jog = _Jog()

    # -- commands (loop thread, from the handlers) ---------------------------------------
    def execute(self) -> None:
        book = self.book
        if book.via_index >= len(book.via):
            book.via_index = 0
        if book.via:
            self.mode = "executing"

    def pause(self) -> None:
        if self.mode == "executing":
            self.mode = "paused"
        elif self.mode == "homing":
            self.mode = "idle"

    def resume(self) -> None:
        if self.mode == "paused":
            self.mode = "executing"

    def home(self) -> None:
        self.mode = "homing"

    def jog(self, velocity: np.ndarray, t: float) -> None:
        """Jog at ``velocity`` (3,) (m/s, m/s, rad/s), given at time ``t`` (s)."""
        self._jog = _Jog(np.asarray(velocity, dtype=float), t)
        self.mode = "jogging"

    @property
    def jog_time(self) -> float:
        """When the newest jog command was given (s; -inf before any)."""
        return self._jog.t

    def via_cleared(self) -> None:
        if self.mode in ("executing", "paused"):
            self.mode = "idle"

    def hold(self) -> None:
        """The arm is held: a trajectory pauses, a jog or homing ends."""
        self._jog = _Jog()
        if self.mode == "executing":
            self.mode = "paused"
        elif self.mode in ("jogging", "homing"):
            self.mode = "idle"

    def replan_from(self, end_pose) -> None:
        """After a hold: the target becomes the realised end pose (3,)."""
        self.target = Pose(*(float(v) for v in end_pose))

    def via_solution(self) -> np.ndarray | None:
        """The reachability shape of the via point the target stands on, if any."""
        book = self.book
        if self.mode == "executing" and book.via_index < len(book.via):
            via = book.via[book.via_index]
            if via.pose == self.target:
                return via.solution
        return None

    # -- slow tick ----------------------------------------------------------------------
    def step(self, t: float, dt: float, rate_limited: bool, end, fsm_state: FSMState):
        """Move the target by one slow cycle of ``dt`` (s); ``end`` (3,) is the realised
        end pose. Returns the new FSM state when homing changed the rest shape, else None.
        """
        tu = self.tuning
        book = self.book
        if self.mode == "executing" and book.via_index < len(book.via):
            goal = book.via[book.via_index].pose
            d = self.target.error_to(goal)
            # The target waits while the legs cannot reach the last shape within a slow
            # cycle (ShapeCommander.rate_limited), so the path is paced by what the
            # actuators can do.
            step = np.zeros(3) if rate_limited else _limit(d, tu.task_speed * dt, tu.task_rate * dt)
            self.target = Pose.from_array(self.target.as_array() + step)
            if np.allclose(step, d) and math.hypot(goal.x - end[0], goal.y - end[1]) < (
                tu.via_tolerance
            ):
                book.via_index += 1
                if book.via_index >= len(book.via):
                    self.mode = "idle"
        elif self.mode == "jogging":
            age = t - self._jog.t
            ramp = 1.0 - (age - tu.jog_timeout_s) / (tu.jog_stop_s - tu.jog_timeout_s)
            scale = min(1.0, max(0.0, ramp))
            v = self._jog.velocity * scale
            if scale == 0.0:
                self.mode = "idle"
            else:
                self.target = Pose.from_array(self._jog_step(v, dt))
        elif self.mode == "homing":
            a_rest = fsm_state.a_rest
            norm = float(np.linalg.norm(a_rest))
            rate = tu.task_rate * dt
            a_new = a_rest * max(0.0, 1.0 - rate / norm) if norm > rate else np.zeros_like(a_rest)
            self.target = Pose.from_array(self.kin.end_pose(a_new))
            if norm <= rate:
                self.mode = "idle"
            return FSMState.from_parts(a_new, fsm_state.offset)
        return None

    def _jog_step(self, v: np.ndarray, dt: float) -> np.ndarray:
        """The next jog target (3,): at the edge of the workspace (``jog_reach`` of the arm's
        length from the base) the outward part of the velocity is dropped, so a sideways jog
        of the straight arm slides along the edge instead of stopping or leaving it."""
        p = self.target.as_array()
        r = math.hypot(p[0], p[1])
        edge = self.tuning.jog_reach * self.length
        v = v.copy()
        if r > 0.0 and r >= edge:
            radial = (v[0] * p[0] + v[1] * p[1]) / r
            if radial > 0.0:
                v[0] -= radial * p[0] / r
                v[1] -= radial * p[1] / r
        q = p + v * dt
        rq = math.hypot(q[0], q[1])
        if rq > max(r, edge):  # the tangential step's second-order outward drift
            q[:2] *= max(r, edge) / rq
        return q


def _limit(d: np.ndarray, max_dist: float, max_angle: float) -> np.ndarray:
    """Scale a pose step (3,) so that |Δxy| ≤ max_dist and |Δθ| ≤ max_angle."""
    scale = 1.0
    dist = math.hypot(d[0], d[1])
    if dist > max_dist:
        scale = min(scale, max_dist / dist)
    if abs(d[2]) > max_angle:
        scale = min(scale, max_angle / abs(d[2]))
    return d * scale
