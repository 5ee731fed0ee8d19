"""Token-bucket rate limits: refuse excess commands with 429 before they reach the service.

A bucket holds up to ``burst`` tokens and refills at ``rate`` per second; each command
takes one. Refusals cost nothing downstream: the service never sees them. REST clients are
keyed by remote address in a bounded LRU table; each socket connection owns its bucket.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable


class TokenBucket:
    """One client's bucket (not thread-safe on its own; :class:`RateLimiter` locks).

    Parameters
    ----------
    rate : float
        Refill rate (tokens/s), > 0.
    burst : float
        Capacity (tokens), >= 1. The bucket starts full.
    clock : callable, optional
        Monotonic clock (s).
    """

    __slots__ = ("_clock", "_stamp", "_tokens", "burst", "rate")

    def __init__(
        self, rate: float, burst: float, *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not rate > 0.0:
            raise ValueError(f"expected rate > 0, got {rate!r}")
        if not burst >= 1.0:
            raise ValueError(f"expected burst >= 1, got {burst!r}")
        self.rate = float(rate)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = self.burst
        self._stamp = clock()

    def allow(self, cost: float = 1.0) -> bool:
        """Take ``cost`` tokens if available; False (and take nothing) otherwise."""
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._stamp) * self.rate)
        self._stamp = now
        if self._tokens >= cost:
            self._tokens -= cost
            return True
        return False

    def retry_after(self, cost: float = 1.0) -> float:
        """Seconds until ``cost`` tokens will be available (0 if now)."""
        return max(0.0, (cost - self._tokens) / self.rate)


class RateLimiter:
    """Buckets per key, at most ``max_keys`` of them (least recently used forgotten).

    Parameters
    ----------
    rate, burst : float
        Per-key bucket parameters (see :class:`TokenBucket`).
    max_keys : int
        Table bound, >= 1.
    clock : callable, optional
        Monotonic clock (s).
    """

    def __init__(
        self,
        rate: float,
        burst: float,
        *,
        max_keys: int = 1024,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_keys < 1:
            raise ValueError(f"expected max_keys >= 1, got {max_keys!r}")
        self.rate, self.burst, self.max_keys = float(rate), float(burst), int(max_keys)
        self._clock = clock
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()
        self._lock = threading.Lock()

    def bucket(self) -> TokenBucket:
        """A fresh bucket with this limiter's parameters (for one socket connection)."""
        return TokenBucket(self.rate, self.burst, clock=self._clock)

    def allow(self, key: str) -> tuple[bool, float]:
        """Take one token for ``key``; returns (allowed, seconds to wait if not)."""
        with self._lock:
            b = self._buckets.get(key)
            if b is None:
                b = self._buckets[key] = self.bucket()
                while len(self._buckets) > self.max_keys:
                    self._buckets.popitem(last=False)
            else:
                self._buckets.move_to_end(key)
            ok = b.allow()
            return ok, (0.0 if ok else b.retry_after())

    def __len__(self) -> int:
        return len(self._buckets)
