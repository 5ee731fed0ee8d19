"""The state-stream fan-out (console.api.fanout): a viewer that never reads holds at most one
frame in the server and delays nobody; slow viewers get the newest frame, never a backlog;
frames wait while an operator message is in flight.

The scheduler runs on a real event loop with fake connections; everything asserted is
counted in passes and frames, never timed.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from console.api.context import ClientStats
from console.api.fanout import (
    OperatorPriority,
    StateFanout,
    TransportProbe,
    ViewerSlot,
    buffered_bytes,
    send_frames,
    tighten_writes,
)

#: Passes each scenario runs for.
PASSES = 60
#: Viewer rate in the tests (Hz): high, so the passes come quickly.
HZ = 2000.0


class PassEncoder:
    """Stands in for StateEncoder: the frame of pass n is "n|" padded to ``size`` bytes."""

    def __init__(self, size: int = 1000) -> None:
        self.size = size
        self.calls = 0

    def newest(self, source, *, detail: bool, tick) -> str:
        self.calls += 1
        return f"{tick[1]}|".ljust(self.size, "x")


def pass_of(frame: str) -> int:
    return int(frame.split("|", 1)[0])


class ReadingSocket:
    """A client that reads everything at once: ``send_text`` returns straight away."""

    def __init__(self, fanout: StateFanout) -> None:
        self.fanout = fanout
        self.received: list[tuple[int, int]] = []  # (pass of the frame, passes so far)

    async def send_text(self, text: str) -> None:
        self.received.append((pass_of(text), self.fanout.passes))


class NeverReads:
    """A client that never reads: the first send never returns (its socket is full)."""

    def __init__(self) -> None:
        self.calls = 0

    async def send_text(self, text: str) -> None:
        self.calls += 1
        await asyncio.Event().wait()


class FullTransport:
    """A transport whose kernel buffer is full: everything written stays buffered."""

    def __init__(self) -> None:
        self.size = 0

    def get_write_buffer_size(self) -> int:
        return self.size


class BufferingSocket:
    """Writes into a :class:`FullTransport` (send returns, the bytes stay buffered) and
    counts what it was given."""

    def __init__(self, transport: FullTransport) -> None:
        self.transport = transport
        self.frames: list[str] = []

    async def send_text(self, text: str) -> None:
        self.frames.append(text)
        self.transport.size += len(text)


def _stats(i: int) -> ClientStats:
    return ClientStats(i, "state", f"peer {i}", 0.0, hz=HZ, detail=True)


async def _run(fanout: StateFanout, viewers: list[tuple[ViewerSlot, object]], passes: int):
    senders = [asyncio.create_task(send_frames(ws, slot)) for slot, ws in viewers]
    for slot, _ in viewers:
        fanout.add(slot)
    try:
        while fanout.passes < passes:
            await asyncio.sleep(0.001)
    finally:
        for slot, _ in viewers:
            fanout.remove(slot)
        for t in senders:
            t.cancel()
        await asyncio.gather(*senders, return_exceptions=True)
        await fanout.close()


def test_a_viewer_that_never_reads_holds_one_frame_and_delays_no_one():
    encoder = PassEncoder()
    fanout = StateFanout(encoder, None, per_turn=2, stall_s=1e9)
    reader = ReadingSocket(fanout)
    stuck, full = NeverReads(), FullTransport()
    buffering = BufferingSocket(full)
    slots = [ViewerSlot(_stats(i), HZ, True) for i in range(3)]
    slots[2].transport = full

    asyncio.run(_run(fanout, [(slots[0], reader), (slots[1], stuck), (slots[2], buffering)],
                     PASSES))  # fmt: skip

    # The reader got a frame on every pass, each the newest when it went out (it is never
    # more than one pass behind the scheduler), in order, none twice.
    got = [p for p, _ in reader.received]
    assert len(got) >= fanout.passes - 1 >= PASSES - 1
    assert got == sorted(set(got))
    assert all(now - p <= 1 for p, now in reader.received)
    # The never-reading ones were handed one frame each; the server holds nothing else for
    # them (at most one frame in the mailbox), and every later tick was skipped.
    assert stuck.calls == 1 and len(buffering.frames) == 1
    for slot in slots[1:]:
        assert slot.pending is None
        assert slot.stats.frames_sent <= 1
        assert slot.stats.ticks_skipped >= fanout.passes - 2
        assert slot.stats.send_started is not None  # behind, since its first skip
    assert slots[2].stats.pending_bytes == full.size == encoder.size
    # One encoding per pass, however many viewers.
    assert encoder.calls <= fanout.passes


def test_a_viewer_that_catches_up_gets_the_newest_frame_not_the_ones_it_missed():
    async def main() -> tuple[list[int], int]:
        fanout = StateFanout(PassEncoder(), None, stall_s=1e9)
        transport = FullTransport()
        ws = BufferingSocket(transport)
        slot = ViewerSlot(_stats(0), HZ, True, transport)
        sender = asyncio.create_task(send_frames(ws, slot))
        fanout.add(slot)
        while fanout.passes < 20:
            await asyncio.sleep(0.001)
        transport.size = 0  # its socket drained
        missed_until = fanout.passes
        while len(ws.frames) < 2:
            await asyncio.sleep(0.001)
        fanout.remove(slot)
        sender.cancel()
        await fanout.close()
        return [pass_of(f) for f in ws.frames], missed_until

    frames, missed_until = asyncio.run(main())
    assert frames[0] == 1  # the first pass
    assert frames[1] >= missed_until  # a frame from after it drained, not pass 2, 3, ...


def test_a_viewer_behind_for_the_stall_limit_is_dropped():
    clock = [0.0]

    async def main() -> ViewerSlot:
        fanout = StateFanout(PassEncoder(), None, stall_s=5.0, clock=lambda: clock[0])
        slot = ViewerSlot(_stats(0), HZ, True)
        sender = asyncio.create_task(send_frames(NeverReads(), slot))
        fanout.add(slot)
        while fanout.passes < 5:
            await asyncio.sleep(0.001)
        assert not slot.ended.done()  # behind, but not for 5 s of its clock yet
        clock[0] = 5.0
        await asyncio.wait_for(slot.ended, 10.0)
        sender.cancel()
        await fanout.close()
        return slot

    slot = asyncio.run(main())
    assert slot.stats.dropped
    assert slot.stats.frames_sent == 0


def test_frames_wait_while_an_operator_message_is_in_flight():
    async def main() -> tuple[int, int, int]:
        priority = OperatorPriority()
        fanout = StateFanout(PassEncoder(), None, priority=priority, max_defer_s=3600.0,
                             poll_s=0.001, stall_s=1e9)  # fmt: skip
        reader = ReadingSocket(fanout)
        slot = ViewerSlot(_stats(0), HZ, True)
        sender = asyncio.create_task(send_frames(reader, slot))
        priority.begin()
        fanout.add(slot)
        for _ in range(50):
            await asyncio.sleep(0.001)
        held = len(reader.received)
        priority.end()
        while len(reader.received) < 3:
            await asyncio.sleep(0.001)
        fanout.remove(slot)
        sender.cancel()
        await fanout.close()
        return held, len(reader.received), priority.deferrals

    held, after, deferrals = asyncio.run(main())
    assert held == 0 and after >= 3 and deferrals >= 1


def test_operator_priority_counts_nested_and_threaded_use():
    p = OperatorPriority()
    assert not p.busy
    with p.serving():
        p.begin()
        assert p.busy
        p.end()
        assert p.busy
    assert not p.busy
    p.end()  # an extra end never makes it negative
    assert not p.busy


def test_a_new_rate_takes_effect_on_the_next_pass():
    async def main() -> int:
        fanout = StateFanout(PassEncoder(), None, stall_s=1e9)
        reader = ReadingSocket(fanout)
        slot = ViewerSlot(_stats(0), 0.01, True)  # one frame per 100 s
        sender = asyncio.create_task(send_frames(reader, slot))
        fanout.add(slot)
        while len(reader.received) < 1:
            await asyncio.sleep(0.001)
        slot.hz = HZ
        fanout.retimed(slot)
        while len(reader.received) < 5:
            await asyncio.sleep(0.001)
        fanout.remove(slot)
        sender.cancel()
        await fanout.close()
        return len(reader.received)

    assert asyncio.run(main()) >= 5


def test_transport_helpers_and_probe():
    assert buffered_bytes(None) == 0 and not tighten_writes(None)

    class Transport:
        limits = None

        def get_write_buffer_size(self) -> int:
            return 7

        def set_write_buffer_limits(self, high=None, low=None) -> None:
            self.limits = (high, low)

    t = Transport()
    assert buffered_bytes(t) == 7 and tighten_writes(t) and t.limits == (0, 0)

    class Protocol:
        transport = t

        async def send(self, message) -> None:
            pass

    seen = {}

    async def app(scope, receive, send) -> None:
        seen.update(scope)

    asyncio.run(TransportProbe(app)({"type": "websocket"}, None, Protocol().send))
    assert seen["snakebed.transport"] is t
    seen.clear()
    asyncio.run(TransportProbe(app)({"type": "http"}, None, Protocol().send))
    assert "snakebed.transport" not in seen


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ValueError, match="hz"):
        ViewerSlot(_stats(0), bad, True)
    with pytest.raises(ValueError, match="stall_s"):
        StateFanout(PassEncoder(), None, stall_s=bad)
    with pytest.raises(ValueError, match="per_turn"):
        StateFanout(PassEncoder(), None, per_turn=0)
    with pytest.raises(ValueError, match="duty"):
        StateFanout(PassEncoder(), None, duty=bad)
