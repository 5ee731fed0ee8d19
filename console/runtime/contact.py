"""Contact is a fault (fast loop): the emulated arm touching an obstacle latches ``contact``.

The emulator knows the truth: every fast cycle the arm is tested against every obstacle,
bay by bay with the mechanism's width (:mod:`planner.contact`). The cycle's realised arm
(from the measured legs) is screened first (:func:`planner.contact.near_pairs`, one small
distance query: all a clear arm costs); when an obstacle comes within a margin of a bay,
the arm of the true leg lengths is tested exactly (:func:`planner.contact.bay_overlaps`).
An overlap latches the fault ``contact`` through the safety latch like
any other fault, once per obstacle (source ``obstacle <id>``, the bays in contact marked,
the obstacle id and the overlap depth in the message), and the arm holds. Reset the
faults and re-arm once the obstacle is clear; a contact still there latches again.

On the hardware this would be contact switches on the bays (a bumper skin closing on
touch, read on the sensor bus like the IR), which report the bay but not the depth.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planner.contact import bay_overlaps, near_pairs
from planner.mechanism import chain_forward


class ContactMonitor:
    """Watches the realised truss for overlaps with the obstacles.

    Parameters
    ----------
    spec : VGTSpec
        The mechanism (plate width, bays).
    latch : callable
        ``latch(name, source, message, bays)`` of the safety latch.
    latched : callable
        ``latched(name, source) -> bool``: whether that fault is latched now.
    margin : float
        Broad-phase allowance (m) for the difference between the measured arm it screens
        and the true arm it tests (leg read-backs within a few µm: well under 1 mm at the
        tip); default 0.01.

    Attributes
    ----------
    contacts : int
        Contact faults latched so far (a contact that persists across a reset counts again).
    max_depth : float
        Deepest overlap seen so far (m; 0 when the arm never touched).
    """

    NAME = "contact"

    def __init__(self, spec, latch: Callable, latched: Callable[[str, str], bool], *,
                 margin: float = 0.01):  # fmt: skip
        self.spec = spec
        self.margin = float(margin)
        self._latch, self._latched = latch, latched
        self.contacts = 0
        self.max_depth = 0.0

    def check(self, chain, true_legs, placed) -> np.ndarray | None:
        """Test the arm against ``placed``; latch a fault per obstacle in contact.

        ``chain`` is the cycle's realised arm (from the measured legs: the read-back, within
        the ADC's few µm of the truth); when the broad phase finds an obstacle within
        ``margin`` of one of its bays, the arm of ``true_legs`` (n_bays, 3) or
        (3 n_bays,) m is tested exactly. Returns the depths (n_bays, n_obstacles) m, or
        None when nothing is near (no overlap).
        """
        near = near_pairs(chain.nodes, placed, self.margin)
        if near is None:
            return None
        legs = np.asarray(true_legs, dtype=float).reshape(self.spec.n_bays, 3)
        depth = bay_overlaps(chain_forward(legs, self.spec).nodes, placed, near)
        hit = depth > 0.0
        if not hit.any():
            return depth
        self.max_depth = max(self.max_depth, float(depth.max()))
        ids = placed.ids
        for j in np.flatnonzero(hit.any(axis=0)).tolist():
            source = f"obstacle {ids[j]}"
            if self._latched(self.NAME, source):
                continue
            bays = tuple(int(b) for b in np.flatnonzero(hit[:, j]))
            d = float(depth[:, j].max())
            self.contacts += 1
            self._latch(
                self.NAME, source,
                f"the arm touches obstacle {ids[j]!r}: bays {list(bays)} overlap it by "
                f"{d * 1e3:.1f} mm (truth of the emulator; contact switches on hardware); "
                "arm held: clear the obstacle, reset the faults and re-arm",
                bays,
            )  # fmt: skip
        return depth
