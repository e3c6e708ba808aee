"""What keeps a browser from being turned against the API: security headers on every answer, and
on a loopback bind a Host check, so that a page elsewhere whose name resolves to 127.0.0.1 (DNS
rebinding) cannot read the API through a browser on the same machine."""

from __future__ import annotations

import base64
import hashlib
import ipaddress
import re
from collections.abc import Sequence

from fastapi.responses import JSONResponse
from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")

# Pages load only this origin's scripts, styles and images, and no other site may frame them.
# A route that needs more (the API docs' inline start-up script) sends its own policy.
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)


def policy_for_page(html: str) -> str:
    """The policy for a page of ours that runs inline start-up scripts (the API docs): each one
    named by its hash, no other; inline styles and data: images, which the docs' libraries
    draw with, and blob: workers (ReDoc's search)."""
    hashes = " ".join(
        f"'sha256-{base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()}'"
        for script in _INLINE_SCRIPT.findall(html)
    )
    return (
        f"{CONTENT_SECURITY_POLICY}; script-src 'self' {hashes}; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data:; worker-src 'self' blob:"
    )


HEADERS = {
    "Content-Security-Policy": CONTENT_SECURITY_POLICY,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",  # frame-ancestors for browsers that predate it
}

_HOST = re.compile(r"(?P<name>\[[0-9A-Fa-f:.]+\]|[^\[\]:]+)(?::\d{1,5})?")


def allowed_hosts_for(bind: str) -> tuple[str, ...] | None:
    """The Host names an API bound to ``bind`` answers: only loopback names on a loopback
    address, any (None) otherwise, where the operator chose to serve other machines."""
    if bind == "localhost" or ipaddress.ip_address(bind).is_loopback:
        return LOOPBACK_HOSTS
    return None


class SecurityHeadersMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        started = False

        async def with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = MutableHeaders(scope=message)
                for name, value in HEADERS.items():
                    headers.setdefault(name, value)
            await send(message)

        try:
            await self.app(scope, receive, with_headers)
        except Exception:
            # An error no handler answered: the 500 carries the headers too (the server's own error
            # answer, outside every middleware, would not), and the error goes on to be logged.
            if not started:
                await JSONResponse({"message": "internal server error"}, status_code=500)(scope, receive, with_headers)
            raise


class AllowedHostsMiddleware:
    """Answers 400 to a request whose Host header names none of ``hosts`` (any port)."""

    def __init__(self, app: ASGIApp, hosts: Sequence[str]) -> None:
        self.app = app
        self.hosts = tuple(hosts)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = Headers(scope=scope).get("host")
        match = _HOST.fullmatch(host) if host is not None else None
        if match is not None and match["name"].lower() in self.hosts:
            await self.app(scope, receive, send)
            return
        named = "the request has no Host header" if host is None else f"Host {host!r} is not served here"
        message = (
            f"{named}: an API bound to a loopback address answers only Host {', '.join(self.hosts)} "
            "(with an optional port); start hcsp api with --host to serve other names"
        )
        await JSONResponse({"message": message, "detail": message}, status_code=400)(scope, receive, send)
