"""ASGI middleware: refuse a request body over ``max_bytes`` with 413, without reading it.

* A ``Content-Length`` over the limit is answered at once: the body is never read (the
  connection is closed after the answer, so the rest of an upload is dropped by the server).
* A body without a length (chunked) is counted as it arrives; at the first chunk past the limit
  the app is told the client went away (``http.disconnect``: it stops reading) and whatever it
  then answers is replaced by the 413. At most ``max_bytes`` plus one chunk is ever held.

The answer has the service's error shape (``server.errors``). WebSocket messages are bounded by
uvicorn's ``ws_max_size`` instead (``server.serving``).
"""

from __future__ import annotations

import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send


def _too_large(max_bytes: int) -> tuple[bytes, list[tuple[bytes, bytes]]]:
    body = json.dumps(
        {
            "detail": [
                {
                    "loc": ["body"],
                    "msg": f"the request body is over the limit of {max_bytes} bytes",
                    "type": "too_large",
                }
            ]
        }
    ).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    return body, headers


class BodySizeLimit:
    """Wrap an ASGI app: HTTP request bodies over ``max_bytes`` get 413 (see the module)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        if max_bytes < 0:
            raise ValueError("max_bytes must be >= 0")
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = _content_length(scope)
        if length is not None and length > self.max_bytes:
            await self._send_413(send)
            return
        state: dict[str, Any] = {"seen": 0, "over": False, "sent": False}

        async def limited_receive() -> Message:
            if state["over"]:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                state["seen"] += len(message.get("body", b""))
                if state["seen"] > self.max_bytes:
                    state["over"] = True
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            if not state["over"]:
                await send(message)
            elif not state["sent"]:  # the app's answer to a cut-off body: the 413 instead
                state["sent"] = True
                await self._send_413(send)

        await self.app(scope, limited_receive, guarded_send)
        if state["over"] and not state["sent"]:
            state["sent"] = True
            await self._send_413(send)

    async def _send_413(self, send: Send) -> None:
        body, headers = _too_large(self.max_bytes)
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
