"""The slow loop's plans remembered: a job seen again is answered with the plan it got.

:meth:`console.runtime.slow_planner.SlowPlanner.plan` is a pure function of its
:class:`~console.runtime.slow_planner.SlowJob` (and of what never changes after
construction). An arm at rest does not reach a fixed point in floating point: the FSM's
participation factors dither by an ulp or two from one slow cycle to the next and come
back to the same few values (a cycle of four at the testbed's defaults), while every other
input of the job stays the same. A job whose every input is bit for bit one planned
recently is answered with that plan's result (the same objects: results are never
written to after they are made), so the answer is the one planning would give.

Inputs are compared exactly (:func:`exact_key`): arrays by dtype, shape and bytes, floats
by their bits, tuples and frozen dataclasses (``FSMState``, ``Pose``, ``FSMConfig``) field
by field, anything else by identity, which can only miss, never match wrongly. The remembered
job keeps those objects alive, so an identity cannot be reused while its entry exists.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np


def exact_key(value) -> object:
    """A hashable key equal for two values only when they are the same bits.

    ndarray: (dtype, shape, bytes); float: its hex form (tells -0.0 from 0.0 and keeps
    every bit); bool, int, str, None: type and value; tuple (named or not) and frozen
    dataclass: its type and the keys of its items; anything else: its identity (the
    caller keeps the object alive while the key is in use).

    The key of a frozen dataclass in which nothing can change (floats, ints, bools,
    strings, None, tuples of those, read-only arrays that own their data and such frozen
    dataclasses: a ``Pose``, an ``FSMConfig``, a ``FitResult``) is remembered for the
    object itself (the newest ``_MEMO_SIZE``, kept alive with their keys), so a value
    passed again costs one look-up.
    """
    leaf = _LEAVES.get(value.__class__)
    if leaf is not None:
        return leaf(value)
    return _composite_key(value)


def _array_key(value: np.ndarray) -> tuple:
    return ("array", value.dtype.str, value.shape, value.tobytes())


def _float_key(value: float) -> tuple:
    return ("float", value.hex())


def _plain_key(value) -> tuple:
    return (value.__class__, value)


_LEAVES: dict[type, Callable] = {
    np.ndarray: _array_key, float: _float_key, int: _plain_key, bool: _plain_key,
    str: _plain_key, type(None): _plain_key,
}  # fmt: skip
"""The key of a value of exactly these types (subclasses take the general path)."""

_MEMO_SIZE = 64
"""Most frozen-dataclass keys remembered by identity (see :func:`exact_key`)."""

_memo: dict[int, tuple[object, object]] = {}  # id -> (the value, kept alive; its key)
_fields: dict[type, tuple[str, ...] | None] = {}  # frozen dataclass -> its field names


def _composite_key(value) -> object:
    if isinstance(value, np.ndarray):
        return _array_key(value)
    if isinstance(value, float):
        return _float_key(value)
    if value is None or isinstance(value, bool | int | str):
        return (type(value), value)
    if isinstance(value, tuple):
        return (type(value), tuple(exact_key(v) for v in value))
    cls = type(value)
    names = _fields.get(cls, ())
    if names == ():
        params = getattr(cls, "__dataclass_params__", None)
        frozen = params is not None and params.frozen
        names = tuple(f.name for f in dataclasses.fields(value)) if frozen else None
        _fields[cls] = names
    if names is None:
        return ("id", id(value))
    kept = _memo.get(id(value))
    if kept is not None and kept[0] is value:
        return kept[1]
    items = tuple(getattr(value, name) for name in names)
    key = (cls, tuple(exact_key(v) for v in items))  # a value: its fields
    if all(_unchanging(v) for v in items):
        if len(_memo) >= _MEMO_SIZE:
            del _memo[next(iter(_memo))]  # the oldest
        _memo[id(value)] = (value, key)
    return key


def _unchanging(value) -> bool:
    """Nothing can change in ``value``: a float, int, bool, string or None, a tuple of
    those, a read-only array that owns its data (never written once made read-only, as
    the planner's results are), or a frozen dataclass of those (one remembered above)."""
    cls = value.__class__
    if cls is np.ndarray:
        return not value.flags.writeable and value.base is None
    if cls in _LEAVES:
        return True
    if isinstance(value, tuple):
        return all(_unchanging(v) for v in value)
    kept = _memo.get(id(value))
    return kept is not None and kept[0] is value


class PlanMemo:
    """Answers a planning function's jobs, remembering the last ``size`` results.

    Parameters
    ----------
    plan : callable
        ``plan(job, between) -> result``, a pure function of a frozen dataclass ``job``.
    size : int
        Results kept (the newest), >= 1.
    enabled : bool
        False plans every job anew (tests compare both).

    Attributes
    ----------
    hits, misses : int
        Jobs answered from memory, and planned.
    """

    def __init__(self, plan: Callable, size: int = 8, *, enabled: bool = True):
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"Expected `size` to be an integer >= 1, got {size!r}")
        self._plan = plan
        self.size = size
        self.enabled = bool(enabled)
        self._kept: list[tuple[object, object, object]] = []  # (key, job, result), oldest first
        self.hits = self.misses = 0

    def plan(self, job, between: Callable[[], None]):
        """The result of ``plan(job, between)``: remembered when a job of the same bits
        was planned among the last ``size``, else planned now (and remembered)."""
        if not self.enabled:
            self.misses += 1
            return self._plan(job, between)
        key = tuple(exact_key(getattr(job, f.name)) for f in dataclasses.fields(job))
        kept = self._kept
        for i, (k, _, result) in enumerate(kept):
            if k == key:
                self.hits += 1
                if i != len(kept) - 1:  # the newest last
                    kept.append(kept.pop(i))
                return result
        self.misses += 1
        result = self._plan(job, between)
        kept.append((key, job, result))
        if len(kept) > self.size:
            del kept[0]
        return result

    def clear(self) -> None:
        """Forget every result."""
        self._kept.clear()
