"""Contact is a fault (fast loop): the emulated arm touching an obstacle latches ``contact``.

The emulator knows the truth: every fast cycle the arm is tested against every obstacle,
bay by bay with the mechanism's width (:mod:`planner.contact`). The cycle's realised arm
(from the measured legs) is screened first (:func:`planner.contact.near_pairs`, one small
distance query); when an obstacle comes within a margin of a bay, the arm of the true leg
lengths is tested exactly (:func:`planner.contact.bay_overlaps`). An overlap latches the
fault ``contact`` through the safety latch like any other fault, once per obstacle
(source ``obstacle <id>``, the bays in contact marked, the obstacle id and the overlap
depth in the message), and the arm holds. Reset the faults and re-arm once the obstacle
is clear; a contact still there latches again.

On the hardware this would be contact switches on the bays (a bumper skin closing on
touch, read on the sensor bus like the IR), which report the bay but not the depth.

Skipping the test while nothing can have changed
------------------------------------------------
A test that finds the arm clear leaves a certificate: the plate frames it tested, the
obstacles' shapes and offsets, and per (bay b, obstacle j) a clearance s_bj > 0 (m). A
later cycle skips the test when, for every pair,

.. math::

    k Δ_b + |δ_j| < s_{bj} − ε,

with δ_j the obstacle's translation since then (the world's offsets; the same home
shapes, else no skip), Δ_b a bound on how far any node of bay b moved:
Δ_b = max over its two plates i of |Δp_i| + (w/2)|Δθ_i| (a node is p ± (w/2) n(θ), and
|n(θ') − n(θ)| <= |θ' − θ|), and ε = 1e-9 m, far above the rounding of coordinates of a
few metres. The arm's and the obstacles' actual displacements are used, not a speed
limit, so an obstacle moved at any speed, or by the operator in one step, is caught.
Two kinds of certificate:

1. **Screened** (the screen kept no pair): frames of the measured arm, k = 3,
   s_bj = the screen's gap (:func:`planner.contact.screen_gaps`: min over the bay's
   halves h of sd(c_h, O_j) − r_h − margin >= 0). A skip then means the screen would
   have kept no pair either, so the outcome is the every-cycle check's: each corner of
   a half moves by <= Δ_b, so its centre c_h moves by <= Δ_b and its radius r_h grows by
   <= 2 Δ_b; the obstacle moves by |δ_j| and the signed distance is 1-Lipschitz, so
   sd(c'_h, O'_j) − r'_h − margin >= s_bj − 3 Δ_b − |δ_j| > 0: not kept.
2. **Tested** (some pair was tested exactly and none overlaps): frames of the true arm,
   k = 1, s_bj a lower bound on the distance between true bay b and obstacle j: for a
   tested pair the larger of minus its signed overlap
   (:func:`planner.contact.signed_overlaps`) and the bound below; for the others the
   screen's gap + margin − e_b, with e_b the largest distance between a true and a
   measured node of bay b at that cycle (the true bay lies within r_h + e_b of the
   measured c_h). A point of true bay b now is the same convex combination of its
   nodes as a point of the tested bay, so it moved by <= Δ_b, and its distance to the
   obstacle is >= s_bj − Δ_b − |δ_j| > 0: no overlap, which the exact test confirms.
   This kind costs the true arm's forward kinematics each cycle (the exact test needs
   them too).

A test that finds an overlap leaves no certificate: the arm is tested every cycle while
it touches, as the latch requires.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from planner.contact import screen_gaps, signed_overlaps
from planner.mechanism import chain_forward

SKIP_TOLERANCE = 1e-9
"""ε of the skip test (m): the rounding allowance on coordinates of a few metres."""


class _Certificate(NamedTuple):
    """What a clear test leaves (see the module docstring)."""

    true_arm: bool  # frames of the true arm (kind 2, k = 1), else the measured (kind 1, k = 3)
    frames: np.ndarray  # (n_bays + 1, 3) plate frames tested (m, m, rad)
    home: tuple  # the obstacles' home shapes (identity)
    offsets: np.ndarray  # (n_obstacles, 2) their offsets (m)
    slack: np.ndarray  # (n_bays, n_obstacles) s_bj − ε (m)
    least: float  # its smallest entry (m)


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
    skip : bool
        Skip the test on cycles where the last clear test's certificate still holds (see
        the module docstring); default True. False tests every cycle.

    Attributes
    ----------
    contacts : int
        Contact faults latched so far (a contact that persists across a reset counts again).
    max_depth : float
        Deepest overlap seen so far (m; 0 when the arm never touched).
    tests, exact_tests, skips : int
        Cycles screened, cycles on which the true arm was tested exactly, cycles skipped.
    """

    NAME = "contact"

    def __init__(self, spec, latch: Callable, latched: Callable[[str, str], bool], *,
                 margin: float = 0.01, skip: bool = True):  # fmt: skip
        self.spec = spec
        self.margin = float(margin)
        self.skip = bool(skip)
        self._latch, self._latched = latch, latched
        self._half_width = 0.5 * spec.plate_width
        self._weights = np.array([1.0, 1.0, self._half_width])  # |Δx| + |Δy| + (w/2)|Δθ|
        self._cert: _Certificate | None = None
        self.contacts = 0
        self.max_depth = 0.0
        self.tests = self.exact_tests = self.skips = 0

    def check(self, chain, true_legs, placed) -> np.ndarray | None:
        """Test the arm against ``placed``; latch a fault per obstacle in contact.

        ``chain`` is the cycle's realised arm (from the measured legs: the read-back, within
        the ADC's few µm of the truth); when the broad phase finds an obstacle within
        ``margin`` of one of its bays, the arm of ``true_legs`` (n_bays, 3) or
        (3 n_bays,) m is tested exactly. Returns the depths (n_bays, n_obstacles) m, or
        None when no exact test ran (nothing near, or the certificate of the last clear
        test holds: no overlap).
        """
        true_chain = None
        cert = self._cert
        if cert is not None and _same_shapes(cert.home, placed.home):
            if cert.true_arm:
                true_chain = self._true_chain(true_legs)
                frames = true_chain.frames
            else:
                frames = chain.frames
            if self._holds(cert, frames, placed.offsets):
                self.skips += 1
                return None
        self._cert = None
        self.tests += 1
        if not placed.home:  # no obstacles: nothing to screen (the arm's nodes not needed)
            return None
        nodes = chain.nodes
        gap = screen_gaps(nodes, placed, self.margin)  # not None: there are obstacles
        near = gap < 0.0
        if not near.any():
            if self.skip:
                slack = gap - SKIP_TOLERANCE
                self._cert = _Certificate(False, chain.frames, placed.home, placed.offsets,
                                          slack, float(slack.min()))  # fmt: skip
            return None
        self.exact_tests += 1
        if true_chain is None:
            true_chain = self._true_chain(true_legs)
        true_nodes = true_chain.nodes
        signed = signed_overlaps(true_nodes, placed, near)
        depth = np.maximum(signed, 0.0)
        hit = depth > 0.0
        if not hit.any():
            if self.skip:
                self._cert = self._tested(nodes, true_chain, true_nodes, placed, gap, near,
                                          signed)  # fmt: skip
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

    @property
    def certificate(self) -> str | None:
        """The kind of certificate the next cycle may skip on: ``"screened"`` (the screen
        kept no pair), ``"tested"`` (the exact test found no overlap) or None."""
        cert = self._cert
        return None if cert is None else ("tested" if cert.true_arm else "screened")

    def _true_chain(self, true_legs):
        legs = np.asarray(true_legs, dtype=float).reshape(self.spec.n_bays, 3)
        return chain_forward(legs, self.spec)

    def _holds(self, cert: _Certificate, frames: np.ndarray, offsets: np.ndarray) -> bool:
        """k Δ_b + |δ_j| < s_bj − ε for every pair (False on NaN).

        First in one comparison, the largest motion against the smallest clearance, with
        |Δx| + |Δy| for |Δp| (larger, so this implies every pair's inequality); then pair
        by pair.
        """
        d = frames - cert.frames
        k = 1.0 if cert.true_arm else 3.0
        same = offsets is cert.offsets  # the same placed world: no obstacle moved
        if same:
            obs = 0.0
        else:
            o = offsets - cert.offsets
            obs = np.hypot(o[:, 0], o[:, 1])
        coarse = k * float((np.abs(d) @ self._weights).max())
        if coarse + (obs if same else float(obs.max())) < cert.least:
            return True
        move = np.hypot(d[:, 0], d[:, 1])
        move += self._half_width * np.abs(d[:, 2])
        bay = np.maximum(move[:-1], move[1:])
        bay *= k
        return bool((bay[:, None] + obs < cert.slack).all())

    def _tested(self, nodes, true_chain, true_nodes, placed, gap, near, signed):
        """The certificate of an exact test that found no overlap (kind 2)."""
        e = true_nodes - nodes
        e = np.sqrt((e * e).sum(axis=2)).max(axis=1)  # per plate: its farther node (m)
        slack = gap + (self.margin - np.maximum(e[:-1], e[1:]))[:, None]
        slack[near] = np.fmax(slack[near], -signed[near])  # the better of two lower bounds
        slack -= SKIP_TOLERANCE
        return _Certificate(True, true_chain.frames, placed.home, placed.offsets, slack,
                            float(slack.min()))  # fmt: skip


def _same_shapes(a: tuple, b: tuple) -> bool:
    """The same obstacle shapes (identity: shapes are immutable) in the same order."""
    if a is b:
        return True
    if len(a) != len(b):
        return False
    return all(x is y for x, y in zip(a, b, strict=True))
