"""Shared FastAPI dependencies: the service object and the bearer-token check."""
from __future__ import annotations

import secrets

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from granrom.server.service import Service

_bearer = HTTPBearer(auto_error=False, description="required on state-changing calls when a token is configured")


def get_service(request: Request) -> Service:
    return request.app.state.service


def require_token(svc: Service = Depends(get_service),
                  cred: HTTPAuthorizationCredentials | None = Depends(_bearer)) -> None:
    """401 without a bearer token, 403 with a wrong one (only when a token is configured)."""
    token = svc.settings.token_value()
    if not token:
        return
    if cred is None or not cred.credentials:
        raise HTTPException(401, "this call needs 'Authorization: Bearer <token>'",
                            headers={"WWW-Authenticate": "Bearer"})
    if not secrets.compare_digest(cred.credentials.encode(), token.encode()):
        raise HTTPException(403, "wrong token")
