"""The cap on request bodies. A declared Content-Length over it is refused before any route runs,
and a body streamed without one is counted as it arrives and refused once it passes the cap, so
no route reads or parses more than the cap (413 either way, in the API's error shape).

Starlette's own limiter (FastAPI's ``max_body_size``) answers a declared oversize in plain text
and only after the route has run; this one answers before routing."""

from __future__ import annotations

from fastapi import HTTPException, Request
from fastapi.responses import JSONResponse
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

DEFAULT_MAX_BODY_BYTES = 64 * 1024  # the largest body a route takes is a few hundred bytes


class BodyTooLarge(HTTPException):
    """Raised while the body is read. An ``HTTPException``, so FastAPI's body reader passes it on
    as it is (any other error there becomes a 400)."""

    def __init__(self, limit: int, size: str) -> None:
        super().__init__(
            413, f"the request body ({size}) is over this API's limit of {limit} bytes (hcsp api --max-body-bytes)"
        )


def too_large(exc: BodyTooLarge) -> JSONResponse:
    return JSONResponse({"message": exc.detail, "detail": exc.detail}, status_code=413)


async def body_too_large(_request: Request, exc: BodyTooLarge) -> JSONResponse:
    """The exception handler, for a streamed body that passed the cap inside a route."""
    return too_large(exc)


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = Headers(scope=scope).get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_bytes:
            await too_large(BodyTooLarge(self.max_bytes, f"{int(declared)} bytes"))(scope, receive, send)
            return
        received = 0
        started = False

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes, f"more than {self.max_bytes} bytes, streamed")
            return message

        async def watched(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counted, watched)
        except BodyTooLarge as exc:  # read outside FastAPI's handlers; answer if nothing was sent yet
            if started:
                raise
            await too_large(exc)(scope, receive, send)
