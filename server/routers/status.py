"""``GET /status``: scene, model, tick, timing percentiles, deadlines, input counters."""
from __future__ import annotations

from fastapi import APIRouter, Depends

from granrom.server.deps import get_service

router = APIRouter(tags=["status"])


@router.get("/status", summary="loop state and statistics")
def status(svc=Depends(get_service)) -> dict:
    return svc.status()
