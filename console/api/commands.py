"""Run one command for a REST handler: submit, then map a refusal to 422."""

from __future__ import annotations

from fastapi import HTTPException, status

from console.api.context import ConsoleContext
from console.protocol import Ack, Command

#: Error responses shared by the command routes, for the OpenAPI document.
COMMAND_ERRORS: dict[int | str, dict] = {
    401: {"description": "missing or wrong operator token"},
    409: {"description": "the operator lease is needed (or held by someone else)"},
    422: {"description": "malformed input, or refused by the controller (message says why)"},
    429: {"description": "command rate limit exceeded"},
}


async def run_command(ctx: ConsoleContext, command: Command) -> Ack:
    """Submit ``command``; 422 with the service's message if it refused it."""
    ack = await ctx.submit(command, "rest")
    if not ack.ok:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=ack.message)
    return ack
