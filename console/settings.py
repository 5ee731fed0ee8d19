"""Operator-server settings: one pydantic-settings class, read from ``CONSOLE_*`` variables.

Every field can be set from the environment (``CONSOLE_PORT=8080``), on the command line
(``--port 8080``: the flags are generated from this class by :func:`add_setting_flags`) or
passed as a keyword; a flag wins over the environment. docs/SETTINGS.md lists them all
(written by :func:`settings_table`). The operator token is ``CONSOLE_TOKEN`` or, when unset, a
fresh random token generated at start-up and printed once; ``token_configured`` tells the two
apart (a non-loopback bind requires a configured token, see :func:`console.serve.check_bind`).
"""

from __future__ import annotations

import argparse
import json
import secrets
from typing import Annotated, Literal, get_origin

from pydantic import Field, ValidationError, model_validator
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
#: The port of a bare ``--foxglove`` (Foxglove's usual websocket port).
FOXGLOVE_PORT = 8765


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
    sensor_layout : str or None
        The sensor layout the live service starts with (``planner.sensors.LAYOUTS``:
        ``testbed`` or ``skin``), replacing the scenario's; None keeps the scenario's (the
        default configuration's: ``testbed``). Scenarios loaded later bring their own.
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
        A socket that has not authenticated within this time of connecting is closed (s),
        whatever it sends meanwhile.
    auth_pending_per_address, auth_pending_max : int
        Most sockets waiting to authenticate, per remote address and in all; a newcomer
        beyond either ends the oldest waiting one (of its own address first), so waiting
        strangers never keep an operator out.
    max_state_clients, max_control_clients, max_line_clients : int
        Connection caps per channel (control and line: authenticated connections only);
        further upgrades, or authentications, are refused with 503.
    allowed_origins : list[str]
        Extra websocket ``Origin`` values accepted besides none, the server's own host,
        127.0.0.1 and localhost (e.g. ``["https://console.lab.example"]``).
    allowed_hosts : list[str]
        Extra ``Host`` names accepted while bound to loopback (any other Host gets 403:
        DNS rebinding, see :mod:`console.api.hostcheck`).
    http_header_timeout_s : float
        Request headers must be complete within this long (s); slower clients are
        disconnected.
    state_dir : str or None
        Where the audit trail is written (:mod:`console.api.audit`).
    audit_stderr_level : str
        Audit records from this level on are also printed to stderr (``off``: none).
    access_log : bool
        uvicorn access log (off by default: query-string tokens would land in it).
    foxglove : int or None
        Serve the scene, transforms and metrics live over Foxglove's websocket protocol on
        this port, bound to ``host`` like the API (so under the same bind rule), read-only
        (:mod:`console.recording.foxglove_bridge`; the ``recording`` extra). ``--foxglove``
        alone: 8765. None (default): not served.
    """

    model_config = SettingsConfigDict(env_prefix="CONSOLE_", extra="ignore", frozen=True)

    host: str = Field(default="127.0.0.1", min_length=1, max_length=255,
                      description="HTTP/websocket bind address")  # fmt: skip
    port: Port = Field(8000, description="HTTP/websocket port; 0 picks a free port")
    line_port: Port = Field(8001, description="JSON-lines TCP socket port; 0 picks a free port")
    line_enabled: bool = Field(True, description="serve the JSON-lines TCP socket")
    view_port: Port = Field(
        8080, description="the browser console's own (viser) port; 0 picks a free port"
    )
    view_enabled: bool = Field(True, description="start the browser console")
    token: str = Field(
        default_factory=_generate_token, min_length=1, max_length=256,
        description="operator token (prefer the environment variable: a flag shows in `ps`); "
        "generated and printed when unset",
    )  # fmt: skip
    scenario: str | None = Field(
        None, description="scenario (a shipped name such as section5, or a TOML file) to start on"
    )
    sensor_layout: Literal["testbed", "skin"] | None = Field(
        None,
        description="sensor layout to start with: testbed (the paper's 20 IR + 11 US) or skin "
        "(300 IR on both sides + the 11 sonars, on 2 buses); default the scenario's, else testbed",
    )
    realtime: bool = Field(
        True,
        description="ask the OS for real-time scheduling of the control loops "
        "(SCHED_FIFO, else a lower niceness); what is granted is printed at start",
    )
    servo_process: bool = Field(
        False,
        description="run the emulated actuator servo in a process of its own (on time at "
        "1 kHz, but a third of a core at real-time priority)",
    )
    lease_timeout_s: PositiveSeconds = Field(
        1.0, description="the operator lease goes stale this long after its last heartbeat (s)"
    )
    rate_limit_hz: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e6)] = Field(
        100.0, description="command rate limit per client: token-bucket refill rate (1/s)"
    )
    rate_limit_burst: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="command rate limit per client: bucket size"
    )
    rate_limit_clients: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        1024, description="most REST clients tracked by the rate limiter at once"
    )
    stream_hz_default: Hz = Field(30.0, description="state-stream rate when none is asked (Hz)")
    stream_hz_min: Hz = Field(0.1, description="lowest state-stream rate accepted (Hz)")
    stream_hz_max: Hz = Field(120.0, description="highest state-stream rate accepted (Hz)")
    stream_coalesce_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = Field(
        0.005, description="viewers woken within this long share one encoded snapshot (s)"
    )
    stream_stall_s: PositiveSeconds = Field(
        10.0, description="a viewer whose socket stays unwritable this long is dropped (s)"
    )
    ws_max_message_bytes: Annotated[int, Field(ge=1024, le=16 * 2**20)] = Field(
        64 * 1024, description="largest websocket message accepted (bytes)"
    )
    ws_compression: bool = Field(
        False, description="per-message deflate on websockets (for remote viewers on slow links)"
    )
    line_max_bytes: Annotated[int, Field(ge=1024, le=16 * 2**20)] = Field(
        64 * 1024, description="longest line accepted on the line socket (bytes)"
    )
    http_max_body_bytes: Annotated[int, Field(ge=1024, le=64 * 2**20)] = Field(
        256 * 1024, description="largest REST request body (bytes); larger ones get 413"
    )
    auth_timeout_s: PositiveSeconds = Field(
        5.0, description="a socket not authenticated within this time of connecting is closed (s)"
    )
    auth_pending_per_address: Annotated[int, Field(ge=1, le=10_000)] = Field(
        8,
        description="most not-yet-authenticated socket connections from one address; a "
        "newcomer beyond it ends the oldest of them",
    )
    auth_pending_max: Annotated[int, Field(ge=1, le=100_000)] = Field(
        64,
        description="most not-yet-authenticated socket connections in all; a newcomer "
        "beyond it ends the oldest of them",
    )
    max_state_clients: Annotated[int, Field(ge=1, le=100_000)] = Field(
        256, description="most state-stream websockets at once"
    )
    max_control_clients: Annotated[int, Field(ge=1, le=10_000)] = Field(
        16, description="most authenticated control websockets at once"
    )
    max_line_clients: Annotated[int, Field(ge=1, le=10_000)] = Field(
        16, description="most authenticated line-socket connections at once"
    )
    allowed_origins: list[str] = Field(
        default_factory=list, max_length=64,
        description="extra websocket Origin values accepted (besides none, the server's own "
        "host, 127.0.0.1 and localhost); as an environment variable a JSON list",
    )  # fmt: skip
    allowed_hosts: list[str] = Field(
        default_factory=list, max_length=64,
        description="extra Host names a loopback-bound server answers (besides 127.0.0.1, "
        "localhost and ::1), e.g. a name of 127.0.0.1 in /etc/hosts; as an environment "
        "variable a JSON list",
    )  # fmt: skip
    http_header_timeout_s: PositiveSeconds = Field(
        5.0,
        description="an HTTP connection whose request headers are not complete this long "
        "after it opened (or after its previous response) is closed (s)",
    )
    state_dir: str | None = Field(
        None,
        description="directory of the audit trail (audit.jsonl, rotated); default "
        "$XDG_STATE_HOME/snakebed, else ~/.local/state/snakebed",
    )
    audit_stderr_level: Literal["debug", "info", "warning", "error", "off"] = Field(
        "warning",
        description="audit records from this level on also go to stderr (commands are info, "
        "e-stops and refusals warning, faults error)",
    )
    access_log: bool = Field(
        False, description="uvicorn access log (off: query-string tokens would land in it)"
    )
    foxglove: Port | None = Field(
        None,
        description="serve the scene, tf and metrics live over the Foxglove websocket protocol "
        "on this port (read-only, bound to the API's host; the flag alone: 8765)",
        json_schema_extra={"flag_const": FOXGLOVE_PORT},
    )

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


# -- the command line and the docs, generated from the fields ------------------------------
def env_name(field: str) -> str:
    """The environment variable of a setting (``CONSOLE_PORT``)."""
    return f"CONSOLE_{field.upper()}"


def flag_name(field: str) -> str:
    """The command-line flag of a setting (``--line-port``)."""
    return "--" + field.replace("_", "-")


def _default_text(name: str) -> str:
    info = ConsoleSettings.model_fields[name]
    if name == "token":
        return "generated"
    if info.default_factory is not None:
        return json.dumps(info.default_factory())
    if info.default is None:
        return "none"
    if isinstance(info.default, bool):
        return "true" if info.default else "false"
    return str(info.default)


def _flag_const(name: str):
    """The value of a setting's flag given without one (``--foxglove``), or None."""
    extra = ConsoleSettings.model_fields[name].json_schema_extra
    return extra.get("flag_const") if isinstance(extra, dict) else None


def _kind(name: str) -> str:
    ann = ConsoleSettings.model_fields[name].annotation
    if ann == int | None:
        return "int"
    if ann is bool:
        return "bool"
    if ann is int:
        return "int"
    if ann is float:
        return "float"
    if get_origin(ann) is list:
        return "list"
    return "str"


def add_setting_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per setting: ``--name VALUE`` (``--name/--no-name`` for switches, repeated
    ``--allowed-origins URL`` for lists). Unset flags leave the environment's value."""
    group = parser.add_argument_group(
        "settings", "each also read from its environment variable; a flag wins"
    )
    for name, info in ConsoleSettings.model_fields.items():
        kind = _kind(name)
        help_ = f"{info.description} [{env_name(name)}; default {_default_text(name)}]"
        help_ = help_.replace("%", "%%")
        if kind == "bool":
            group.add_argument(flag_name(name), dest=name, action=argparse.BooleanOptionalAction,
                               default=None, help=help_)  # fmt: skip
        elif kind == "list":
            group.add_argument(flag_name(name), dest=name, action="append", metavar="VALUE",
                               default=None, help=help_ + " (repeat for more)")  # fmt: skip
        elif _flag_const(name) is not None:
            group.add_argument(flag_name(name), dest=name, metavar="PORT", nargs="?",
                               const=_flag_const(name), default=None, help=help_)  # fmt: skip
        else:
            metavar = {"int": "N", "float": "X"}.get(kind, "TEXT")
            group.add_argument(flag_name(name), dest=name, metavar=metavar, default=None,
                               help=help_)  # fmt: skip


def settings_from_args(args: argparse.Namespace) -> ConsoleSettings:
    """Settings from the flags that were given, the environment for the rest.

    Raises
    ------
    SettingsError
        A value is refused; the message has one line per refused value, naming its flag
        and environment variable.
    """
    given = {
        name: getattr(args, name)
        for name in ConsoleSettings.model_fields
        if getattr(args, name, None) is not None
    }
    try:
        return ConsoleSettings(**given)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = [str(p) for p in err["loc"]]
            field = loc[0] if loc and loc[0] in ConsoleSettings.model_fields else None
            where = f"{flag_name(field)} ({env_name(field)})" if field else "settings"
            lines.append(f"{where}: {err['msg']}")
        raise SettingsError("\n".join(lines)) from None


class SettingsError(ValueError):
    """Settings that were refused; one line per refused value."""


def settings_table() -> str:
    """The Markdown table of docs/SETTINGS.md: flag, variable, default, meaning."""
    rows = ["| flag | environment | default | meaning |", "|---|---|---|---|"]
    for name, info in ConsoleSettings.model_fields.items():
        flag = flag_name(name)
        if _kind(name) == "bool":
            flag = f"{flag} / --no-{flag[2:]}"
        elif _flag_const(name) is not None:
            flag = f"{flag} [PORT]"
        rows.append(
            f"| `{flag}` | `{env_name(name)}` | `{_default_text(name)}` | {info.description} |"
        )
    return "\n".join(rows) + "\n"
