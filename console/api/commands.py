"""Run one command for a REST handler: submit, then map a refusal to 422."""

from __future__ import annotations

from fastapi import HTTPException
from pydantic import BaseModel, Field

from console.api.context import ConsoleContext
from console.protocol import Ack, Command


class Detail(BaseModel):
    """An error body: what went wrong, in words."""

    detail: str


class FieldError(BaseModel):
    """One validation error: where (``loc``), what (``msg``) and its kind (``type``)."""

    loc: list[str]
    msg: str
    type: str


class FieldErrors(BaseModel):
    """A malformed request (the input is not echoed)."""

    detail: list[FieldError]
    message: str = Field(description="one-line summary, the same words the sockets send")


#: Body-level refusals any route with a request body may answer (unparsable, too large).
BODY_ERRORS: dict[int | str, dict] = {
    400: {"model": Detail, "description": "the body could not be parsed (e.g. not UTF-8)"},
    411: {"model": Detail, "description": "a chunked body without Content-Length"},
    413: {"model": Detail, "description": "the body exceeds the size limit"},
}

#: Error responses shared by the command routes, for the OpenAPI document.
COMMAND_ERRORS: dict[int | str, dict] = {
    **BODY_ERRORS,
    401: {"model": Detail, "description": "missing or wrong operator token"},
    409: {"model": Detail, "description": "the operator lease is needed (or held by someone else)"},
    422: {
        "model": FieldErrors | Detail,
        "description": "malformed input (a list of field errors), or refused by the controller "
        "(a message saying why)",
    },
    429: {"model": Detail, "description": "command rate limit exceeded"},
}


async def run_command(ctx: ConsoleContext, command: Command) -> Ack:
    """Submit ``command``; 422 with the service's message if it refused it."""
    ack = await ctx.submit(command, "rest")
    if not ack.ok:
        # 422 by number: starlette renamed its constant (…_ENTITY → …_CONTENT) in 0.48.
        raise HTTPException(422, detail=ack.message)
    return ack
