"""Scene control: reset, pause/resume, mode, lockstep step (token-protected)."""
from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, HTTPException
from pydantic import BaseModel, Field

from granrom.server.api.deps import get_service, require_token
from granrom.server.service import ServiceError

router = APIRouter(prefix="/scene", tags=["scene"], dependencies=[Depends(require_token)])

TIMEOUT_S = 30.0


class ModeRequest(BaseModel):
    mode: Literal["predict", "reduced", "adaptive"]


class StepRequest(BaseModel):
    n: int = Field(1, ge=1, le=100_000)


def _loop(svc):
    if svc.loop is None or not svc.loop.running:
        raise ServiceError("the loop is not running")
    return svc.loop


@router.post("/reset", summary="back to the initial state (tick and sim time restart at 0)")
def reset(svc=Depends(get_service)) -> dict:
    return {"reset_after_tick": _loop(svc).reset().result(TIMEOUT_S)}


@router.post("/pause")
def pause(svc=Depends(get_service)) -> dict:
    return {"paused": True, "tick": _loop(svc).set_paused(True).result(TIMEOUT_S)}


@router.post("/resume")
def resume(svc=Depends(get_service)) -> dict:
    return {"paused": False, "tick": _loop(svc).set_paused(False).result(TIMEOUT_S)}


@router.post("/mode", summary="switch runtime mode (predict, reduced, adaptive)")
def mode(req: ModeRequest, svc=Depends(get_service)) -> dict:
    return svc.set_mode(req.mode)


@router.post("/step", summary="lockstep: advance n ticks and return the tick and sim time")
def step(req: StepRequest | None = None, svc=Depends(get_service)) -> dict:
    loop = _loop(svc)
    if not loop.cfg.lockstep:
        raise HTTPException(409, "step requests need lockstep mode (start with --lockstep)")
    return loop.step((req or StepRequest()).n).result(TIMEOUT_S + (req.n if req else 1) * 0.1)
