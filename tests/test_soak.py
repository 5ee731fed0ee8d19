"""The short soak (CI): the code of ``benchmarks/soak.py`` at small sizes, against a real
server subprocess running the live loops.

20 viewers at 30 Hz for 6 s, 3 of them never reading, an operator sending 50 commands/s on
the control channel; then 10 clients reconnecting 10 times a second for 3 s. Asserted: no
operator command lost, every stalled viewer dropped (the server's stall limit is 2 s here,
10 s by default), no client ever holding more than one frame pending (< 1 MiB), server
memory growth under a generous 100 MiB, no hung connect, no leaked threads, asyncio tasks
or clients. The timing targets (ack p99) live only in the benchmark.
"""

from __future__ import annotations

import pytest
from _soak import SoakConfig, describe, failures, run_load, run_storm, start_server

CONFIG = SoakConfig(
    duration_s=6.0,
    viewers=20,
    stalled=3,
    cmd_rate=50.0,
    storm_clients=10,
    storm_rate_hz=10.0,
    storm_s=3.0,
    drop_wait_s=20.0,
)
STALL_S = 2.0
MAX_GROWTH_MB = 100.0


@pytest.mark.slow
def test_short_soak_loses_nothing_drops_stalled_viewers_and_leaks_nothing():
    server = start_server(stream_stall_s=STALL_S)
    try:
        load = run_load(server, CONFIG)
        storm = run_storm(server, CONFIG)
    finally:
        server.close()
    report = "\n".join(describe(CONFIG, load, storm))
    assert not failures(load, storm, max_growth_mb=MAX_GROWTH_MB), report
    assert load.sent == CONFIG.duration_s * CONFIG.cmd_rate, report
    assert load.stalled == CONFIG.stalled and load.dropped == CONFIG.stalled, report
    assert len(load.reader_rates_hz) == CONFIG.viewers - CONFIG.stalled, report
    assert min(load.reader_rates_hz) > 0, report  # the readers kept getting frames
    assert storm.connects > 0 and not storm.failures, report
    assert "Traceback" not in "".join(server.output), "".join(server.output)
