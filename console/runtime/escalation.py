"""PSM → FSM escalation (§3.1): flag local deformations the strokes cannot carry.

When the legs near a detecting IR sensor would need (nearly) their whole stroke, or a bay
is singular, the PSM cannot do the deformation locally; the sensor then becomes an FSM
obstacle point for ``hold_s`` so the slow planner redistributes the shape over the arm.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from console.runtime.snapshot import Escalation


class Escalator:
    """Escalation state of the IR sensors.

    Parameters
    ----------
    ir_s : ndarray, shape (k,)
        Arc length (m) of each IR sensor.
    ir_ids : ndarray, shape (k,)
        Their bus ids.
    half_width : ndarray or float
        PSM response half-width (m) around each sensor.
    bay_height : float
        Bay length along the arm (m); ``n_bays`` the number of bays.
    usage_limit : float
        Stroke usage the PSM's fits may reach (see ``ShapeCommander``).
    hold_s : float
        An escalated sensor stays an FSM obstacle point this long after its last detection.
    """

    def __init__(self, ir_s, ir_ids, half_width, bay_height: float, n_bays: int,
                 usage_limit: float, hold_s: float):  # fmt: skip
        bay_mid = (np.arange(n_bays) + 0.5) * bay_height
        self.near = np.abs(bay_mid[None, :] - np.asarray(ir_s)[:, None]) < half_width  # (k, bays)
        self.ir_ids = np.asarray(ir_ids)
        self.usage_limit, self.hold_s = float(usage_limit), float(hold_s)
        self.until = np.full(self.ir_ids.size, -math.inf)  # escalated while until >= t
        self.escalations: deque[Escalation] = deque(maxlen=16)

    def update(self, fit, psm_active: np.ndarray, detected: np.ndarray, saturated: bool,
               t: float) -> None:  # fmt: skip
        """Flag PSM deformations that would need legs beyond their strokes (or singular)."""
        pushed = psm_active & detected
        if not np.count_nonzero(pushed):
            return  # no pushing sensor detects: nothing escalates, whatever the fit
        near = self.near
        usage = fit.demand.max(axis=1)
        strained = (usage >= self.usage_limit * 0.95) | fit.singular
        if saturated:
            strained |= usage >= usage.max() * 0.999  # the bays that stopped the push
        need = pushed & (near & strained[None, :]).any(axis=1)
        if need.any():
            newly = need & (self.until < t)
            self.until[need] = t + self.hold_s
            if newly.any():
                bays = tuple(int(b) for b in np.flatnonzero((near[newly] & strained).any(0)))
                self.escalations.append(
                    Escalation(
                        tuple(int(i) for i in self.ir_ids[newly]), bays,
                        "PSM deformation needs legs near or beyond their strokes", t,
                    )
                )  # fmt: skip

    def escalated(self, t: float) -> np.ndarray:
        """(k,) bool: sensors that are FSM obstacle points at ``t``."""
        return self.until >= t
