"""Operator-server settings: one pydantic-settings class, read from ``CONSOLE_*`` variables.

Every field can be set from the environment (``CONSOLE_PORT=8080``) or passed as a keyword
(the command line does that). The operator token is ``CONSOLE_TOKEN`` or, when unset, a
fresh random token generated at start-up and printed once; ``token_configured`` tells the two
apart (a non-loopback bind requires a configured token, see :func:`console.serve.check_bind`).
"""

from __future__ import annotations

import secrets
from typing import Annotated

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

Port = Annotated[int, Field(ge=0, le=65535)]
PositiveSeconds = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=3600.0)]
Hz = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1000.0)]

#: Hosts treated as loopback besides the addresses that ``ipaddress`` flags as loopback.
LOOPBACK_NAMES = frozenset({"localhost"})
#: Length of a generated token (bytes of randomness before URL-safe encoding).
GENERATED_TOKEN_BYTES = 24
#: Minimum length of a configured token when the server binds a non-loopback address.
MIN_PUBLIC_TOKEN_LENGTH = 16


def _generate_token() -> str:
    return secrets.token_urlsafe(GENERATED_TOKEN_BYTES)


class ConsoleSettings(BaseSettings):
    """How the operator server binds, authenticates, limits and streams.

    Attributes
    ----------
    host, port : str, int
        HTTP/websocket bind address (127.0.0.1:8000). Port 0 picks a free port.
    line_port : int
        JSON-lines TCP socket port (8001); 0 picks a free port.
    view_port : int
        The browser console's own (viser) port (8080); 0 picks a free port.
    view_enabled : bool
        Start the browser console with ``serve`` (default True).
    line_enabled : bool
        Serve the line socket at all.
    token : str
        Operator token (``CONSOLE_TOKEN``); generated when unset.
    scenario : str or None
        Scenario name or TOML path the live service starts on (None: the default).
    realtime : bool
        Ask the OS for real-time scheduling of the control loops' thread (``SCHED_FIFO``,
        else a lower niceness; garbage collection between cycles): what is granted is
        printed at start. False: a normal thread (late wake-ups under load). Either way
        each wait spins before its due time about as long as the thread's sleeps are seen
        to wake late, at most 0.3 ms (``console.runtime.clock.AdaptiveSpin``).
    servo_process : bool
        Run the emulated actuator servo in a process of its own
        (``CONSOLE_SERVO_PROCESS``; :mod:`console.runtime.servo_process`). Its 1 kHz
        cycles then start on time (p99 lateness about 0.1 ms instead of about 1 ms), but
        it takes a third of a core at real-time priority: on two cores command acks and
        viewers get slower, so it is off by default.
    lease_timeout_s : float
        The operator lease goes stale after this long without a heartbeat (s).
    rate_limit_hz, rate_limit_burst : float, int
        Token bucket per client for commands (refill rate per second, bucket size).
        E-stop is never rate limited.
    rate_limit_clients : int
        Most REST clients (remote addresses) tracked at once; the least recently seen
        bucket is forgotten beyond that, so the table never grows without bound.
    stream_hz_default, stream_hz_min, stream_hz_max : float
        State-stream rate when the client names none, and the accepted range (Hz).
    stream_coalesce_s : float
        Viewers woken within this long of each other share one encoded snapshot (s).
    stream_stall_s : float
        A viewer whose socket stays unwritable this long is dropped (s).
    ws_max_message_bytes : int
        Largest websocket message accepted (bytes); larger ones close the connection.
    ws_compression : bool
        Per-message deflate on websockets (``CONSOLE_WS_COMPRESSION``). Off by default: a
        frame is compressed again for every connection (0.2-0.4 ms per detail frame per
        viewer, more than a core for 100 viewers at 30 Hz); on for remote viewers on slow
        links (a detail frame is ~11 KB plain, ~2 KB compressed).
    line_max_bytes : int
        Longest line accepted on the line socket (bytes); longer lines get an error.
    http_max_body_bytes : int
        Largest REST request body (bytes); larger ones get 413.
    auth_timeout_s : float
        A socket that has not authenticated within this time is closed (s).
    max_state_clients, max_control_clients, max_line_clients : int
        Connection caps per channel; further upgrades are refused with 503.
    allowed_origins : list[str]
        Extra websocket ``Origin`` values accepted besides none, the server's own host,
        127.0.0.1 and localhost (e.g. ``["https://console.lab.example"]``).
    access_log : bool
        uvicorn access log (off by default: query-string tokens would land in it).
    """

    model_config = SettingsConfigDict(env_prefix="CONSOLE_", extra="ignore", frozen=True)

    host: str = Field(default="127.0.0.1", min_length=1, max_length=255)
    port: Port = 8000
    line_port: Port = 8001
    line_enabled: bool = True
    view_port: Port = 8080
    view_enabled: bool = True
    token: str = Field(default_factory=_generate_token, min_length=1, max_length=256)
    scenario: str | None = None
    realtime: bool = True
    servo_process: bool = False
    lease_timeout_s: PositiveSeconds = 1.0
    rate_limit_hz: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e6)] = 100.0
    rate_limit_burst: Annotated[int, Field(ge=1, le=100_000)] = 50
    rate_limit_clients: Annotated[int, Field(ge=1, le=1_000_000)] = 1024
    stream_hz_default: Hz = 30.0
    stream_hz_min: Hz = 0.1
    stream_hz_max: Hz = 120.0
    stream_coalesce_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.005
    stream_stall_s: PositiveSeconds = 10.0
    ws_max_message_bytes: Annotated[int, Field(ge=1024, le=16 * 2**20)] = 64 * 1024
    ws_compression: bool = False
    line_max_bytes: Annotated[int, Field(ge=1024, le=16 * 2**20)] = 64 * 1024
    http_max_body_bytes: Annotated[int, Field(ge=1024, le=64 * 2**20)] = 256 * 1024
    auth_timeout_s: PositiveSeconds = 5.0
    max_state_clients: Annotated[int, Field(ge=1, le=100_000)] = 256
    max_control_clients: Annotated[int, Field(ge=1, le=10_000)] = 16
    max_line_clients: Annotated[int, Field(ge=1, le=10_000)] = 16
    allowed_origins: list[str] = Field(default_factory=list, max_length=64)
    access_log: bool = False

    @model_validator(mode="after")
    def _stream_range(self) -> ConsoleSettings:
        if not self.stream_hz_min <= self.stream_hz_default <= self.stream_hz_max:
            raise ValueError(
                "expected stream_hz_min <= stream_hz_default <= stream_hz_max, got "
                f"{self.stream_hz_min} <= {self.stream_hz_default} <= {self.stream_hz_max}"
            )
        return self

    @property
    def token_configured(self) -> bool:
        """True when the token came from ``CONSOLE_TOKEN`` or a keyword, not generated."""
        return "token" in self.model_fields_set
