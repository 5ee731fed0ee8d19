"""The recorder: MCAP recordings of the live console (token), their list and download.

``POST /api/recorder/start`` and ``/api/recorder/stop`` start and stop a recording in the
control process (:mod:`console.recording.live`); ``GET /api/recorder`` says whether one
runs; ``GET /api/recordings`` lists the recorded files and
``GET /api/recordings/{name}`` downloads one (open it in Foxglove with the layout from
``GET /api/recordings/foxglove-layout.json``). Every route needs the token. Files live in
the folder ``CONSOLE_RECORDINGS_DIR`` (default ``./recordings``); names are made here
(``live-YYYYmmdd-HHMMSS.mcap``) and a download name must be one of the listed files.
The ``recording`` extra must be installed; without it the routes answer 503 saying so.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import anyio.to_thread
from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, Response

from console.api.deps import Authenticated, Ctx
from console.resources import MissingExtraError, read_text

router = APIRouter(prefix="/api", tags=["recorder"])
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,120}\.mcap$")


def recordings_dir() -> Path:
    """Where live recordings are written (``CONSOLE_RECORDINGS_DIR``, default
    ``./recordings``)."""
    return Path(os.environ.get("CONSOLE_RECORDINGS_DIR", "recordings")).resolve()


def _live():
    try:
        from console.recording import live
    except MissingExtraError as exc:
        raise HTTPException(503, str(exc)) from None
    return live


async def _control(ctx, request) -> dict:
    live = _live()
    return await anyio.to_thread.run_sync(live.control, ctx.service, request)


@router.get("/recorder")
async def recorder_status(ctx: Ctx, _: Authenticated) -> dict:
    """Whether a recording runs: its file, frames written and frames dropped."""
    return await _control(ctx, _live().RecordingStatus())


@router.post("/recorder/start")
async def recorder_start(ctx: Ctx, _: Authenticated) -> dict:
    """Start recording every fast cycle into a new MCAP file (409 if one runs)."""
    name = time.strftime("live-%Y%m%d-%H%M%S.mcap")
    reply = await _control(ctx, _live().StartRecording(str(recordings_dir() / name)))
    if not reply.get("ok"):
        raise HTTPException(409, reply.get("message", "refused"))
    return reply


@router.post("/recorder/stop")
async def recorder_stop(ctx: Ctx, _: Authenticated) -> dict:
    """Stop the recording and close its file (409 if none runs)."""
    reply = await _control(ctx, _live().StopRecording())
    if not reply.get("ok"):
        raise HTTPException(409, reply.get("message", "refused"))
    return reply


@router.get("/recordings")
async def recordings(_: Authenticated) -> list[dict]:
    """The recorded files, newest first: name, size (bytes), modified (Unix s)."""
    folder = recordings_dir()
    files = sorted(folder.glob("*.mcap"), key=lambda p: p.stat().st_mtime, reverse=True)
    return [{"name": p.name, "size": p.stat().st_size, "modified": p.stat().st_mtime}
            for p in files if NAME.match(p.name)]  # fmt: skip


@router.get("/recordings/foxglove-layout.json")
async def foxglove_layout(_: Authenticated) -> Response:
    """The Foxglove layout that opens a recording ready to watch (3D scene and plots)."""
    return Response(read_text("static", "foxglove-layout.json"), media_type="application/json")


@router.get("/recordings/{name}")
async def download(name: str, _: Authenticated) -> FileResponse:
    """Download one recording (a name from ``GET /api/recordings``)."""
    path = recordings_dir() / name
    if not NAME.match(name) or not path.is_file():
        raise HTTPException(404, f"no recording named {name!r}: see GET /api/recordings")
    return FileResponse(path, media_type="application/octet-stream", filename=name)
