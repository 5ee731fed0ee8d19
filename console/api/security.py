"""Token and Origin checks shared by every transport."""

from __future__ import annotations

import ipaddress
import secrets
from urllib.parse import urlsplit

from console.settings import LOOPBACK_NAMES


def token_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison of a presented token with the operator token."""
    if given is None:
        return False
    return secrets.compare_digest(given.encode(), expected.encode())


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, or None."""
    if not authorization:
        return None
    scheme, _, value = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()


def is_loopback(host: str) -> bool:
    """True for localhost names and loopback IP literals (127.0.0.0/8, ::1)."""
    h = host.strip().strip("[]").lower()
    if h in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _hostname(netloc_or_host: str) -> str:
    return (urlsplit(f"//{netloc_or_host}").hostname or "").lower()


def origin_allowed(origin: str | None, host_header: str | None, extra: list[str]) -> bool:
    """Whether a websocket upgrade's ``Origin`` may connect.

    Allowed: no Origin (non-browser programs), an Origin whose host is the server's own
    ``Host``, a loopback host (127.0.0.1, localhost, ::1), or one listed in ``extra``
    (compared as full origins, e.g. ``https://console.lab.example``). Everything else,
    including the literal ``null`` origin of sandboxed pages, is refused.
    """
    if origin is None:
        return True
    origin = origin.strip()
    if origin.rstrip("/") in {e.rstrip("/") for e in extra}:
        return True
    parts = urlsplit(origin)
    if parts.scheme not in {"http", "https"} or not parts.hostname:
        return False
    host = parts.hostname.lower()
    if is_loopback(host):
        return True
    return bool(host_header) and host == _hostname(host_header)
