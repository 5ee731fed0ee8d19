"""The loop thread's OS settings: the timer slack asked for where SCHED_FIFO is not granted."""

from __future__ import annotations

import sys
import threading

import pytest

from console.runtime.realtime import RealtimeSettings, set_timer_slack, timer_slack

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")


def _in_a_thread(fn):
    out = {}

    def run():
        out["value"] = fn()

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out["value"]


@linux
def test_a_normal_loop_thread_gets_the_timer_slack_asked_for_and_says_so():
    settings = RealtimeSettings(priority=None, nice=None, switch_interval_s=None)

    main_thread = timer_slack()

    def apply():
        set_timer_slack(50_000)  # the kernel's default for a normal thread
        status = settings.apply_to_current_thread()
        return status, timer_slack()

    status, after = _in_a_thread(apply)
    assert after == 1 and "timer slack 1 ns" in status
    assert timer_slack() == main_thread  # only the loop thread's own slack changed


@linux
def test_no_slack_asked_keeps_the_kernels():
    settings = RealtimeSettings(priority=None, nice=None, switch_interval_s=None,
                                timer_slack_ns=None)  # fmt: skip

    def apply():
        set_timer_slack(50_000)
        return settings.apply_to_current_thread(), timer_slack()

    status, after = _in_a_thread(apply)
    assert after == 50_000 and "slack" not in status


@linux
def test_set_timer_slack_round_trips():
    def go():
        set_timer_slack(12_345)
        return timer_slack()

    assert _in_a_thread(go) == 12_345


@pytest.mark.parametrize("bad", [0, -1, 10**9 + 1, 1.0, "1", True])
def test_a_bad_timer_slack_is_refused_with_what_is_expected(bad):
    with pytest.raises(ValueError, match="`timer_slack_ns` to be an integer in 1..1e9 ns or None"):
        RealtimeSettings(timer_slack_ns=bad)
