"""Validation helpers for the public boundary of :mod:`planner`.

Public functions call these so that bad input raises a :class:`ValueError` naming the
argument, the expected shape and what was received, instead of failing deep in numpy.
"""

from __future__ import annotations

import numpy as np


def finite_array(name: str, value, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    """Return ``value`` as a float64 array, checking finiteness and (optionally) shape.

    ``shape`` entries that are ``None`` match any length along that axis.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be numeric, got {type(value).__name__}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            want is None or want == got for want, got in zip(shape, arr.shape, strict=False)
        )
        if not ok:
            dims = ["*" if d is None else str(d) for d in shape]
            want = "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"
            raise ValueError(f"Expected `{name}` to have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"Expected `{name}` to be finite, got non-finite values (NaN or inf)")
    return arr


def positive(name: str, value) -> float:
    """Return ``value`` as a float, checking it is finite and > 0."""
    if isinstance(value, bool):
        raise ValueError(f"Expected `{name}` to be a positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be a positive number, got {value!r}") from exc
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"Expected `{name}` to be a finite number > 0, got {value!r}")
    return v


def non_negative(name: str, value) -> float:
    """Return ``value`` as a float, checking it is finite and >= 0."""
    if isinstance(value, bool):
        raise ValueError(f"Expected `{name}` to be a number >= 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be a number >= 0, got {value!r}") from exc
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"Expected `{name}` to be a finite number >= 0, got {value!r}")
    return v


def count(name: str, value, minimum: int = 1) -> int:
    """Return ``value`` as an int, checking it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"Expected `{name}` to be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"Expected `{name}` to be an integer >= {minimum}, got {value}")
    return int(value)


def arc_lengths(name: str, value, length: float) -> np.ndarray:
    """Return arc-length positions as a 1-D float array, checking they lie in [0, length]."""
    arr = np.atleast_1d(finite_array(name, value))
    if arr.ndim != 1:
        raise ValueError(f"Expected `{name}` to have shape (k,), got {arr.shape}")
    if arr.size and (arr.min() < 0.0 or arr.max() > length * (1.0 + 1e-12)):
        raise ValueError(
            f"Expected `{name}` to lie in [0, L] = [0, {length:g}] m, "
            f"got values in [{arr.min():g}, {arr.max():g}]"
        )
    return np.clip(arr, 0.0, length)
