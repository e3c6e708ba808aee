"""The bearer token that guards the routes which queue work.

With no token configured those routes are disabled (403), never open. The token is checked before
the request's body is read, so a client without it costs no reading or parsing. Tokens are
compared in constant time.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Depends, HTTPException, Request, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPBearer

from league.store.errors import UserError

TOKEN_ENV = "HCSP_API_TOKEN"
TOKEN_MIN_CHARS = 16


def check_token(token: str | None) -> str | None:
    """The configured token as given, or None when unset; a blank one, one with whitespace around
    it (which no Authorization header can carry), or one shorter than TOKEN_MIN_CHARS is a
    UserError naming the variable and what is accepted."""
    if token is None or token == "":
        return None
    if not token.strip() or token != token.strip():
        raise UserError(f"{TOKEN_ENV} is blank or has whitespace around it; set it to the token clients send, "
                        f"at least {TOKEN_MIN_CHARS} characters, or unset it to disable the write routes")
    if len(token) < TOKEN_MIN_CHARS:
        raise UserError(f"{TOKEN_ENV} has {len(token)} characters; a token needs at least {TOKEN_MIN_CHARS} "
                        "(for example: python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    return token

_bearer = HTTPBearer(auto_error=False, description=f"the token in ${TOKEN_ENV} where the API runs")


async def require_token(request: Request) -> None:
    expected: str | None = request.app.state.token
    if not expected:
        raise HTTPException(403, f"write routes are disabled: start the API with {TOKEN_ENV} set to enable them")
    credentials = await _bearer(request)
    if credentials is None:
        raise HTTPException(
            401, "this route needs an 'Authorization: Bearer <token>' header", headers={"WWW-Authenticate": "Bearer"}
        )
    if not hmac.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise HTTPException(401, "the bearer token is not the one configured", headers={"WWW-Authenticate": "Bearer"})


class TokenRoute(APIRoute):
    """A route that needs the token: checked before FastAPI reads and parses the body (a
    dependency would run only after), and documented as the bearer scheme in OpenAPI."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        kwargs["dependencies"] = [*(kwargs.get("dependencies") or []), Depends(_bearer)]
        super().__init__(path, endpoint, **kwargs)

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def guarded(request: Request) -> Response:
            await require_token(request)
            return await handler(request)

        return guarded
