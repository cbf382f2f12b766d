"""``GET /health/live`` and ``GET /health/ready``."""
from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse

from granrom.server.api.deps import get_service
from granrom.server.api.schemas import Liveness, Readiness

router = APIRouter(prefix="/health", tags=["health"])


@router.get("/live", summary="the process is up and its loop thread runs (503 otherwise)",
            responses={200: {"model": Liveness}, 503: {"model": Liveness}})
def live(svc=Depends(get_service)):
    r = svc.liveness()
    return JSONResponse(r, status_code=200 if r["live"] else 503)


@router.get("/ready", summary="model active, loop ticking, zenoh open (503 otherwise)",
            responses={200: {"model": Readiness}, 503: {"model": Readiness}})
def ready(svc=Depends(get_service)):
    r = svc.readiness()
    return JSONResponse(r, status_code=200 if r["ready"] else 503)
