"""Login tokens and roles: who may do what through the API.

A token is a JWT (HS256, signed with the server's secret key) carrying the user name, the
role and an expiry. Roles nest by what they may change, not by rank:

* ``therapist``: patients, sessions, presets, α and β within clinical bounds, e-stop reset;
* ``researcher``: everything a therapist may, plus every controller parameter and the full
  α/β range;
* ``admin``: users, and everything else (a clinic's technician).

Any authenticated user may press the e-stop.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import jwt
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer

ALGORITHM = "HS256"
ROLE_RIGHTS: dict[str, frozenset[str]] = {
    "therapist": frozenset({"therapist"}),
    "researcher": frozenset({"therapist", "researcher"}),
    "admin": frozenset({"therapist", "researcher", "admin"}),
}
"""The rights each role holds (a right is named after the role that introduces it)."""

oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/auth/token", auto_error=False)


@dataclass(frozen=True, slots=True)
class Principal:
    """The authenticated caller of one request."""

    user_id: int
    username: str
    role: str

    def may(self, right: str) -> bool:
        return right in ROLE_RIGHTS.get(self.role, frozenset())


def issue_token(secret: str, user_id: int, username: str, role: str, expiry_s: float) -> str:
    """A signed token for the user, valid for ``expiry_s`` seconds."""
    now = int(time.time())
    claims = {"sub": username, "uid": user_id, "role": role, "iat": now, "exp": now + int(expiry_s)}
    return jwt.encode(claims, secret, algorithm=ALGORITHM)


def read_token(secret: str, token: str) -> Principal:
    """The caller a token names.

    Raises:
        HTTPException: 401 for a missing, malformed, forged or expired token.
    """
    try:
        claims = jwt.decode(token, secret, algorithms=[ALGORITHM], options={"require": ["exp"]})
        principal = Principal(int(claims["uid"]), str(claims["sub"]), str(claims["role"]))
    except (jwt.PyJWTError, KeyError, TypeError, ValueError) as err:
        raise unauthorized(f"invalid token: {err}") from None
    if principal.role not in ROLE_RIGHTS:
        raise unauthorized(f"invalid token: unknown role {principal.role!r}")
    return principal


def unauthorized(detail: str) -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=detail, headers={"WWW-Authenticate": "Bearer"}
    )


def current_principal(
    request: Request, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> Principal:
    """The caller of this request (FastAPI dependency); 401 without a valid token."""
    if not token:
        raise unauthorized("not authenticated: send 'Authorization: Bearer <token>'")
    return read_token(request.app.state.settings.secret_key, token)


def require(right: str) -> Callable[[Principal], Principal]:
    """A dependency that lets through callers holding ``right`` (403 for the others)."""

    def dependency(principal: Annotated[Principal, Depends(current_principal)]) -> Principal:
        if not principal.may(right):
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                detail=f"role {principal.role!r} may not do this: it needs the {right} right",
            )
        return principal

    return dependency


CurrentUser = Annotated[Principal, Depends(current_principal)]
Therapist = Annotated[Principal, Depends(require("therapist"))]
Researcher = Annotated[Principal, Depends(require("researcher"))]
Admin = Annotated[Principal, Depends(require("admin"))]
