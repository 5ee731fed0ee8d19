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

import re

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, Response

from console.api.commands import Detail
from console.api.deps import Authenticated, Ctx, Operator
from console.control.recorder import RecorderRefused, recorder_action, recordings_dir
from console.protocol import RecorderInfo
from console.resources import read_text

_NO_TOKEN = {401: {"model": Detail, "description": "missing or wrong operator token"}}
_RECORDER = {
    **_NO_TOKEN,
    503: {"model": Detail, "description": "the recording extra is not installed"},
}
_REFUSED = {409: {"model": Detail, "description": "refused (one runs already, or none does)"}}
router = APIRouter(prefix="/api", tags=["recorder"], responses=_NO_TOKEN)
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,120}\.mcap$")


async def _action(ctx, action) -> RecorderInfo:
    try:
        return RecorderInfo(**await recorder_action(ctx.service, action))
    except RecorderRefused as exc:
        raise HTTPException(exc.code, exc.message) from None


@router.get("/recorder", responses=_RECORDER)
async def recorder_status(ctx: Ctx, _: Authenticated) -> RecorderInfo:
    """Whether a recording runs: its file, frames written and frames dropped."""
    return await _action(ctx, "status")


@router.post("/recorder/start", responses={**_RECORDER, **_REFUSED})
async def recorder_start(ctx: Ctx, _: Operator) -> RecorderInfo:
    """Start recording every fast cycle into a new MCAP file (the lease holder; 409 if
    one runs)."""
    return await _action(ctx, "start")


@router.post("/recorder/stop", responses={**_RECORDER, **_REFUSED})
async def recorder_stop(ctx: Ctx, _: Operator) -> RecorderInfo:
    """Stop the recording and close its file (the lease holder; 409 if none runs)."""
    return await _action(ctx, "stop")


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


@router.get(
    "/recordings/{name}",
    responses={404: {"model": Detail, "description": "no recording of that name"}},
)
async def download(name: str, _: Authenticated) -> FileResponse:
    """Download one recording (a name from ``GET /api/recordings``)."""
    path = recordings_dir() / name
    if not NAME.match(name) or not path.is_file():
        raise HTTPException(404, f"no recording named {name!r}: see GET /api/recordings")
    return FileResponse(path, media_type="application/octet-stream", filename=name)
