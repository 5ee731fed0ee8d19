"""Teleoperation watchdog: a jog stream that stops brings the end-pose target to rest.

After the last jog command the target keeps its velocity for 100 ms, then decelerates
linearly to zero by 300 ms; ages are measured on the controller's own clock, so a client's
clock or timestamps change nothing. The target never moves faster than commanded.
"""

from __future__ import annotations

import numpy as np

from console.runtime.clock import VirtualClock
from console.runtime.commands import Jog
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService


def target_track(svc: LiveService, seconds: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    ts, xs = [], []
    end = svc.clock.now() + seconds
    while svc.clock.now() < end - 1e-12:
        snap = svc.advance(step)
        ts.append(snap.t)
        xs.append(snap.end_target.copy())
    return np.array(ts), np.array(xs)


def test_stopped_jog_stream_decelerates_after_100_ms_and_stops_by_300_ms():
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    svc.advance(0.1)
    v = 0.02  # m/s lateral
    for _ in range(25):  # a 50 Hz stream for 0.5 s
        assert svc.submit(Jog(vx=v)).ok
        svc.advance(0.02)
    t_last = svc.controller.task.jog_time
    ts, xs = target_track(svc, 0.6, 0.016)
    speed = np.abs(np.diff(xs[:, 0]) / np.diff(ts))
    age = ts[1:] - t_last
    slot = svc.controller.config.sonar_interval_s
    # full speed until 100 ms of silence (one slow cycle of tolerance)
    assert np.all(speed[age <= 0.1 - slot] > 0.95 * v)
    # decelerating within one slow cycle after 100 ms, never faster than commanded
    assert np.all(speed[age > 0.1 + 2 * slot] < 0.95 * v)
    assert np.all(speed <= v * (1 + 1e-9))
    # at rest by 300 ms, and the mode drops back to idle
    assert np.all(speed[age > 0.3 + slot] == 0.0)
    assert svc.snapshot().mode == "idle"


def test_a_single_jog_moves_the_target_at_most_for_the_watchdog_window():
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    svc.advance(0.1)
    start = svc.snapshot().end_target.copy()
    svc.submit(Jog(vx=0.05))
    svc.advance(1.0)
    moved = abs(svc.snapshot().end_target[0] - start[0])
    # 0.1 s at full speed + a 0.2 s linear ramp to zero = 0.2 s · v at most
    assert 0.0 < moved <= 0.2 * 0.05 + 1e-9
