"""Prometheus text exposition of the server and loop counters."""

from __future__ import annotations

from console.api.context import ConsoleContext

MODES = ("idle", "executing", "paused", "jogging", "homing", "estop", "fault")


def _line(out: list[str], name: str, value: float, labels: dict[str, str] | None = None) -> None:
    if labels:
        body = ",".join(f'{k}="{_escape(str(v))}"' for k, v in labels.items())
        out.append(f"{name}{{{body}}} {_num(value)}")
    else:
        out.append(f"{name} {_num(value)}")


def _num(v: float) -> str:
    v = float(v)
    if v != v:
        return "NaN"
    if v in (float("inf"), float("-inf")):
        return "+Inf" if v > 0 else "-Inf"
    return repr(v) if not v.is_integer() else str(int(v))


def _escape(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _head(out: list[str], name: str, kind: str, help_: str) -> None:
    out.append(f"# HELP {name} {help_}")
    out.append(f"# TYPE {name} {kind}")


def render_metrics(ctx: ConsoleContext) -> str:
    """The metrics page: one family per ``# TYPE`` block, SI units (s, Hz)."""
    snap = ctx.service.snapshot()
    out: list[str] = []
    _head(out, "console_controller_time_seconds", "gauge", "controller time of the snapshot")
    _line(out, "console_controller_time_seconds", snap.t)
    _head(out, "console_fast_cycles_total", "counter", "fast cycles run")
    _line(out, "console_fast_cycles_total", snap.cycle)
    _head(out, "console_mode", "gauge", "1 for the current controller mode")
    for m in sorted({*MODES, snap.mode}):
        _line(out, "console_mode", 1 if m == snap.mode else 0, {"mode": m})
    _head(out, "console_estop_latched", "gauge", "1 while the e-stop is latched")
    _line(out, "console_estop_latched", 1 if snap.estop else 0)
    _head(out, "console_faults_latched", "gauge", "latched faults")
    _line(out, "console_faults_latched", len(snap.faults))
    for name, kind, attr, help_ in (
        ("console_loop_rate_hz", "gauge", "rate_hz", "achieved loop rate"),
        ("console_loop_period_seconds", "gauge", "period", "nominal loop period"),
        ("console_loop_cycles_total", "counter", "cycles", "loop cycles"),
        ("console_loop_overruns_total", "counter", "overruns", "cycles that overran"),
    ):
        _head(out, name, kind, help_)
        for lt in snap.timing:
            _line(out, name, getattr(lt, attr), {"loop": lt.name})
    _head(out, "console_loop_lateness_seconds", "gauge", "cycle start lateness quantiles")
    for lt in snap.timing:
        for q, v in (("0.5", lt.lateness_p50), ("0.99", lt.lateness_p99), ("1", lt.lateness_max)):
            _line(out, "console_loop_lateness_seconds", v, {"loop": lt.name, "quantile": q})
    _head(out, "console_clients", "gauge", "open connections")
    for kind in ("state", "control", "line"):
        _line(out, "console_clients", ctx.clients.count(kind), {"kind": kind})
    _head(out, "console_state_frames_sent_total", "counter", "state-stream frames sent")
    _line(out, "console_state_frames_sent_total", ctx.clients.sum("state", "frames_sent"))
    _head(out, "console_state_bytes_sent_total", "counter", "state-stream bytes sent")
    _line(out, "console_state_bytes_sent_total", ctx.clients.sum("state", "bytes_sent"))
    _head(
        out,
        "console_state_ticks_skipped_total",
        "counter",
        "state-stream ticks coalesced because a client was still receiving",
    )
    _line(out, "console_state_ticks_skipped_total", ctx.clients.sum("state", "ticks_skipped"))
    _head(
        out,
        "console_state_viewers_dropped_total",
        "counter",
        "state-stream viewers dropped because their connection stayed unwritable",
    )
    _line(out, "console_state_viewers_dropped_total", ctx.clients.sum("state", "dropped"))
    _head(out, "console_lease_holds_total", "counter", "arm holds after a lost operator lease")
    _line(out, "console_lease_holds_total", ctx.holds)
    _head(out, "console_state_encodings_total", "counter", "snapshots encoded to JSON")
    _line(out, "console_state_encodings_total", ctx.encoder.encodings)
    _head(out, "console_commands_total", "counter", "commands by transport and outcome")
    for (transport, result), n in sorted(ctx.commands.items()):
        _line(out, "console_commands_total", n, {"transport": transport, "result": result})
    _head(out, "console_lease_held", "gauge", "1 while an operator holds the lease")
    _line(out, "console_lease_held", 1 if ctx.lease.status().held else 0)
    return "\n".join(out) + "\n"
