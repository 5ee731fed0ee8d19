"""The one submit path of every edge: wire command → domain command → service → ack.

It runs the service's ``submit`` (which waits for the control loop) off the caller's
event loop; a command the domain refuses at mapping never reaches the service.
"""

from __future__ import annotations

from console.control.wire import CommandError, refused, to_ack, to_domain
from console.protocol import Ack


def submit_wire(service, command) -> Ack:
    """Map ``command`` (a validated wire command) and hand it to ``service``
    (blocking: call it from a worker thread, never from an event loop)."""
    try:
        domain = to_domain(command)
    except CommandError as exc:
        return refused(command, str(exc), service.snapshot().t)
    return to_ack(service.submit(domain))
