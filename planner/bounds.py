"""The valid range of a scalar parameter, as data.

A planner config (:class:`planner.fsm.FSMConfig`, :class:`planner.psm.IRPushModel`) keeps
one :class:`Bounds` per numeric field in a module-level mapping, and its ``__post_init__``
checks every field against it. Whoever exposes a field elsewhere (a wire schema, a GUI
slider) reads the same mapping, so what it accepts is exactly what the planner accepts.

Examples
--------
>>> b = Bounds(0.0, 1.0, low_inclusive=False)
>>> b.describe()
'a number in (0, 1]'
>>> b.contains(0.0), b.contains(1.0)
(False, True)
>>> Bounds.positive().capped(100.0)
Bounds(low=0.0, high=100.0, low_inclusive=False, high_inclusive=True)
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


def _num(x: float) -> str:
    """``x`` as written in a message: 0, 1, 0.25, 1e-06, inf."""
    return f"{x:g}"


@dataclass(frozen=True)
class Bounds:
    """An interval of the real line: the values a scalar parameter may take.

    Attributes
    ----------
    low, high : float
        Ends of the interval, ``low <= high``; ``-inf`` / ``inf`` for no end.
    low_inclusive, high_inclusive : bool
        Whether the end itself is allowed. An infinite end is a valid value only when it is
        inclusive (``Bounds(0, inf, False, True)``: any positive number, or inf for "off");
        NaN never is.
    """

    low: float = -math.inf
    high: float = math.inf
    low_inclusive: bool = True
    high_inclusive: bool = True

    def __post_init__(self):
        for name in ("low", "high"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or math.isnan(v):
                raise ValueError(f"Expected `{name}` to be a number (inf allowed), got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("low_inclusive", "high_inclusive"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"Expected `{name}` to be a bool, got {getattr(self, name)!r}")
        if not self.low <= self.high:
            raise ValueError(f"Expected `low` <= `high`, got {self.low!r} > {self.high!r}")

    @classmethod
    def positive(cls, *, allow_inf: bool = False) -> Bounds:
        """(0, inf): a finite number > 0; with ``allow_inf``, (0, inf]."""
        return cls(0.0, math.inf, low_inclusive=False, high_inclusive=allow_inf)

    @classmethod
    def non_negative(cls) -> Bounds:
        """[0, inf): a finite number >= 0."""
        return cls(0.0, math.inf, low_inclusive=True, high_inclusive=False)

    def contains(self, value) -> bool:
        """True iff ``value`` is a real number (not a bool) inside the interval."""
        if not isinstance(value, numbers.Real) or isinstance(value, bool):
            return False
        v = float(value)
        if math.isnan(v):
            return False
        above = v >= self.low if self.low_inclusive else v > self.low
        below = v <= self.high if self.high_inclusive else v < self.high
        return above and below

    def check(self, name: str, value) -> float:
        """Return ``value`` as a float, or raise a :class:`ValueError` naming ``name``, the
        interval and the value."""
        if not self.contains(value):
            raise ValueError(f"Expected `{name}` to be {self.describe()}, got {value!r}")
        return float(value)

    def describe(self) -> str:
        """The interval in words: 'a finite number > 0', 'a number in (0, 1]', …"""
        lo_inf, hi_inf = math.isinf(self.low), math.isinf(self.high)
        finite = not (lo_inf and self.low_inclusive) and not (hi_inf and self.high_inclusive)
        kind = "a finite number" if finite else "a number"
        inf_note = "" if finite else " (inf allowed)"
        if lo_inf and hi_inf:
            return kind + inf_note
        if hi_inf:
            return f"{kind} {'>=' if self.low_inclusive else '>'} {_num(self.low)}{inf_note}"
        if lo_inf:
            return f"{kind} {'<=' if self.high_inclusive else '<'} {_num(self.high)}{inf_note}"
        left = "[" if self.low_inclusive else "("
        right = "]" if self.high_inclusive else ")"
        return f"a number in {left}{_num(self.low)}, {_num(self.high)}{right}"

    def capped(self, high: float) -> Bounds:
        """This interval cut off at ``high`` (inclusive) where that is tighter than its own
        upper end: for a practical limit on a parameter the planner leaves open above."""
        high = float(high)
        if high < self.high:
            return Bounds(self.low, high, self.low_inclusive, True)
        return self
