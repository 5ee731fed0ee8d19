"""ASGI middleware bounding HTTP request bodies: 413 over the limit, 411 without a length.

The HTTP server (h11) holds a request to its declared ``Content-Length``, so checking the
header bounds what is read; bodies of unknown length (chunked) are refused.
"""

from __future__ import annotations

import json


class BodySizeLimit:
    """Refuse request bodies larger than ``max_bytes`` or of undeclared length.

    Parameters
    ----------
    app : ASGI app
    max_bytes : int
        Largest request body accepted (bytes).
    """

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

    @staticmethod
    async def _reject(send, status: int, detail: str) -> None:
        body = json.dumps({"detail": detail}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http":
            headers = dict(scope.get("headers", ()))
            length = headers.get(b"content-length")
            if length is not None:
                try:
                    n = int(length)
                except ValueError:
                    return await self._reject(send, 400, "invalid Content-Length")
                if n > self.max_bytes:
                    return await self._reject(
                        send, 413, f"request body exceeds {self.max_bytes} bytes"
                    )
            elif b"chunked" in headers.get(b"transfer-encoding", b"").lower():
                return await self._reject(send, 411, "send a Content-Length")
        await self.app(scope, receive, send)
