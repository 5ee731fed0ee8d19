"""The operator lease: one holder commands at a time, everyone else watches.

A lease is granted to one owner and goes stale ``timeout_s`` after its last heartbeat; a
stale lease counts as released, so a crashed operator never locks the arm out. Any accepted
command from the holder refreshes it. E-stop does not need the lease (the transports enforce
that); everything else that changes the arm does.

A lease that ends without its holder giving it back (it went stale, or its connection
dropped) is recorded as *lost*; :meth:`LeaseManager.take_lost` hands those to the server,
which then holds the arm (see :meth:`console.api.context.ConsoleContext.hold_if_lost`).
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: Bytes of randomness in a lease id.
LEASE_ID_BYTES = 16
#: Longest lease timeout a client may ask for (s), e.g. a script that heartbeats slowly.
MAX_LEASE_TIMEOUT_S = 10.0
#: Ended lease ids remembered, so a late request is told its lease expired.
ENDED_REMEMBERED = 64


class LeaseError(Exception):
    """The caller does not hold the lease (HTTP 409); ``reason`` is a short machine name."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message


@dataclass(frozen=True, slots=True)
class LeaseGrant:
    """A granted lease: ``expires_at`` is on the manager's clock (s)."""

    lease_id: str
    owner: str
    timeout_s: float
    expires_at: float


@dataclass(frozen=True, slots=True)
class LeaseStatus:
    """What anyone may know about the lease: whether it is held, by what kind of client."""

    held: bool
    owner: str | None
    expires_in: float | None
    timeout_s: float


class LeaseManager:
    """At most one live lease; thread-safe (REST handlers and sockets share it).

    Parameters
    ----------
    timeout_s : float
        Stale after this long without heartbeat (s), > 0.
    clock : callable, optional
        Monotonic clock in seconds (``time.monotonic``); tests pass a fake one.
    """

    def __init__(self, timeout_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"expected timeout_s > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._grant: LeaseGrant | None = None
        self._lost: list[tuple[LeaseGrant, str]] = []
        self._ended: dict[str, str] = {}  # lease id -> "expired" / "released" / "disconnected"

    def _end(self, grant: LeaseGrant, how: str) -> None:
        self._ended[grant.lease_id] = how
        while len(self._ended) > ENDED_REMEMBERED:
            del self._ended[next(iter(self._ended))]

    def _live(self, now: float) -> LeaseGrant | None:
        if self._grant is not None and now >= self._grant.expires_at:
            self._lost.append((self._grant, "stale"))
            self._end(self._grant, "expired")
            self._grant = None
        return self._grant

    def _refresh(self, grant: LeaseGrant, now: float) -> LeaseGrant:
        self._grant = LeaseGrant(
            grant.lease_id, grant.owner, grant.timeout_s, now + grant.timeout_s
        )
        return self._grant

    def acquire(
        self, owner: str, lease_id: str | None = None, *, timeout_s: float | None = None
    ) -> LeaseGrant:
        """Grant the lease to ``owner``; the current holder (same ``lease_id``) just refreshes.

        ``timeout_s`` asks for a longer (or shorter) lease than the server's default, in
        (0, ``MAX_LEASE_TIMEOUT_S``] s; a refresh keeps the lease's own timeout.

        Raises
        ------
        LeaseError
            Someone else holds a live lease.
        ValueError
            ``timeout_s`` outside (0, ``MAX_LEASE_TIMEOUT_S``].
        """
        if timeout_s is not None and not 0.0 < timeout_s <= MAX_LEASE_TIMEOUT_S:
            raise ValueError(
                f"expected a lease timeout in (0, {MAX_LEASE_TIMEOUT_S:g}] s, got {timeout_s!r}"
            )
        with self._lock:
            now = self._clock()
            live = self._live(now)
            if live is not None:
                if lease_id is not None and secrets.compare_digest(live.lease_id, lease_id):
                    return self._refresh(live, now)
                raise LeaseError(
                    "lease_busy",
                    f"the operator lease is held by another client ({live.owner}); "
                    f"it goes stale {live.expires_at - now:.2f} s after its last heartbeat",
                )
            timeout = self.timeout_s if timeout_s is None else float(timeout_s)
            new = LeaseGrant(secrets.token_urlsafe(LEASE_ID_BYTES), owner, timeout, 0.0)
            return self._refresh(new, now)

    def check(self, lease_id: str | None) -> LeaseGrant:
        """Confirm ``lease_id`` is the live lease and refresh it (a heartbeat).

        Raises
        ------
        LeaseError
            No lease given, or it is not (or no longer) the live one.
        """
        with self._lock:
            now = self._clock()
            live = self._live(now)
            if lease_id is None:
                raise LeaseError("no_lease", "this command needs the operator lease; acquire it")
            if live is None or not secrets.compare_digest(live.lease_id, lease_id):
                if self._ended.get(lease_id) == "expired":
                    raise LeaseError(
                        "lease_expired",
                        "the lease given has expired: no heartbeat or command within its "
                        "timeout; acquire it again (and heartbeat more often than timeout_s)",
                    )
                if live is not None:
                    raise LeaseError(
                        "lease_busy",
                        f"the operator lease is held by another client ({live.owner}); "
                        "acquire it once it is released or goes stale",
                    )
                raise LeaseError(
                    "lease_lost",
                    "the lease given is not the live one (released, stale or never granted); "
                    "acquire it again",
                )
            return self._refresh(live, now)

    heartbeat = check

    def release(self, lease_id: str | None, *, lost: bool = False) -> bool:
        """Release the lease if ``lease_id`` holds it; True if it did.

        ``lost`` marks a release the holder did not ask for (its connection dropped): it is
        recorded for :meth:`take_lost` like a lease that went stale.
        """
        with self._lock:
            live = self._live(self._clock())
            if live is None or lease_id is None:
                return False
            if not secrets.compare_digest(live.lease_id, lease_id):
                return False
            self._grant = None
            self._end(live, "disconnected" if lost else "released")
            if lost:
                self._lost.append((live, "disconnected"))
            return True

    def take_lost(self) -> list[tuple[LeaseGrant, str]]:
        """Leases lost since the last call, as (grant, ``"stale"`` or ``"disconnected"``).

        Staleness is noticed by any call on the manager; call :meth:`status` first to check
        the clock now.
        """
        with self._lock:
            lost, self._lost = self._lost, []
            return lost

    def status(self) -> LeaseStatus:
        with self._lock:
            now = self._clock()
            live = self._live(now)
            if live is None:
                return LeaseStatus(False, None, None, self.timeout_s)
            return LeaseStatus(True, live.owner, live.expires_at - now, live.timeout_s)
