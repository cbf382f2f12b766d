"""``GET /status``: scene, model, tick, timing percentiles, deadlines, input counters."""
from __future__ import annotations

from fastapi import APIRouter, Depends

from granrom.server.api.deps import get_service
from granrom.server.api.schemas import Status

router = APIRouter(tags=["status"])


@router.get("/status", summary="loop state and statistics", response_model=Status, response_model_exclude_unset=True)
def status(svc=Depends(get_service)) -> dict:
    return svc.status()
