"""Can the arm take an end-effector pose? The modal IK (2.8) plus the legs' strokes.

A pure function of the pose and the (immutable) kinematics and mechanism: it reads no
state the control loops change, so it runs before a command is queued, off the loop
thread. The shapes it finds are kept with the via points (:class:`ViaTarget`) for the
slow planner. A batch is checked point to point, each solve warm-started from the
previous point's shape (the path the arm will take), and from the straight backbone when
that does not converge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from console.runtime import commands as c
from console.runtime.commands import ViaTarget
from planner.fitting import fit_backbone
from planner.ik import solve_ik
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec
from planner.pose import Pose

#: End position tolerance (m) of the reachability solve.
REACH_TOLERANCE_M = 1e-6


class Reachability:
    """Reachability of end poses for one mode set and mechanism.

    Parameters
    ----------
    kin : ModalKinematics
        The slow planner's kinematics without sensor points (length L, grid).
    spec : VGTSpec
        The mechanism whose strokes the fitted legs must respect.
    tolerance : float
        End position tolerance (m).
    """

    def __init__(self, kin: ModalKinematics, spec: VGTSpec, tolerance: float = REACH_TOLERANCE_M):
        self.kin, self.spec, self.tolerance = kin, spec, float(tolerance)

    def check(self, pose: Pose, start: np.ndarray | None = None) -> tuple[str, np.ndarray | None]:
        """('', shape (N,)) if ``pose`` can be a target, else (why not, None). Never
        raises: a shape that cannot be fitted is a reason too."""
        result = solve_ik(self.kin, pose, start, tolerance=self.tolerance)
        if not result.converged and start is not None:
            result = solve_ik(self.kin, pose, tolerance=self.tolerance)
        if not result.converged:
            return f"is not reachable by the arm ({result.message})", None
        try:
            fit = fit_backbone(self.kin.backbone(result.a), self.spec)
        except ValueError as exc:  # e.g. a local length l(s) <= 0 (2.2): no backbone at all
            return f"is not reachable by the arm (its shape cannot be fitted: {exc})", None
        if fit.demand.max() > 1.0:
            return "is not reachable within the legs' strokes (it needs legs beyond them)", None
        return "", result.a

    def check_batch(self, poses: Sequence[Pose]) -> tuple[str, tuple[ViaTarget, ...]]:
        """('', targets) when every pose is reachable, else (why the first is not, ())."""
        targets = []
        start = None
        for i, p in enumerate(poses):
            why, a = self.check(p, start)
            if why:
                return f"via point {i} ({p.x:g}, {p.y:g}, {p.theta:g}) {why}", ()
            targets.append(ViaTarget(p, a))
            start = a
        return "", tuple(targets)

    def prepare(self, command: c.Command) -> tuple[str, c.Command]:
        """``command`` with its via points' shapes filled in, or (why not, command); other
        commands pass unchanged."""
        if isinstance(command, c.AddViaPoints):
            why, targets = self.check_batch(command.points)
            return why, c.AddViaPoints(points=command.points, replace=command.replace,
                                       targets=targets, id=command.id)  # fmt: skip
        if isinstance(command, c.MoveViaPoint):
            why, targets = self.check_batch([command.point])
            return why, c.MoveViaPoint(index=command.index, point=command.point,
                                       target=targets[0] if targets else None,
                                       id=command.id)  # fmt: skip
        return "", command
