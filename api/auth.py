"""The bearer token that guards the routes which queue work.

With no token configured those routes are disabled (503), never open. Tokens are compared in
constant time.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

TOKEN_ENV = "HCSP_API_TOKEN"

_bearer = HTTPBearer(auto_error=False, description=f"the token in ${TOKEN_ENV} where the API runs")


async def require_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    expected: str | None = request.app.state.token
    if not expected:
        raise HTTPException(503, f"write routes are disabled: start the API with {TOKEN_ENV} set to enable them")
    if credentials is None:
        raise HTTPException(
            401, "this route needs an 'Authorization: Bearer <token>' header", headers={"WWW-Authenticate": "Bearer"}
        )
    if not hmac.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise HTTPException(401, "the bearer token is not the one configured", headers={"WWW-Authenticate": "Bearer"})
