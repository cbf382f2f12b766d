"""Model registry over REST: list, upload (validated, immutable, sha256), get, activate, delete."""
from __future__ import annotations

from fastapi import APIRouter, Depends, File, Form, Request, UploadFile

from granrom.server.api.deps import get_service, require_token
from granrom.server.api.schemas import Activation, Deleted, ModelEntry
from granrom.server.registry import TooLarge

router = APIRouter(prefix="/models", tags=["models"])


@router.get("", summary="all stored models (name, version, sha256, size, scene, scores, envelope, active)",
            response_model=list[ModelEntry], response_model_exclude_unset=True)
def list_models(svc=Depends(get_service)) -> list[dict]:
    return svc.registry.list()


def _check_length(request: Request, limit: int) -> None:
    n = request.headers.get("content-length")
    if n is not None and n.isdigit() and int(n) > limit + 64 * 1024:
        raise TooLarge(f"upload of {n} bytes exceeds the limit of {limit} bytes")


@router.post("", status_code=201, dependencies=[Depends(require_token)],
             summary="upload a model file (multipart 'file'; optional 'name', 'version')",
             response_model=ModelEntry, response_model_exclude_unset=True,
             responses={409: {"description": "name/version exists"}, 413: {"description": "too large"},
                        422: {"description": "invalid model file, with the reason"}})
def upload(request: Request, file: UploadFile = File(...), name: str | None = Form(None),
           version: str | None = Form(None), svc=Depends(get_service)) -> dict:
    _check_length(request, svc.registry.max_bytes)
    return svc.registry.store_stream(file.file, name or None, version or None, filename=file.filename)


@router.get("/{name}/{version}", summary="one model's metadata", response_model=ModelEntry,
            response_model_exclude_unset=True)
def get_model(name: str, version: str, svc=Depends(get_service)) -> dict:
    return svc.registry.get(name, version)


@router.post("/{name}/{version}/activate", dependencies=[Depends(require_token)],
             summary="swap the model in at the next tick boundary; the reply gives that tick",
             response_model=Activation, response_model_exclude_unset=True)
def activate(name: str, version: str, svc=Depends(get_service)) -> dict:
    return svc.activate(name, version)


@router.delete("/{name}/{version}", dependencies=[Depends(require_token)],
               summary="delete a stored model (not the active one)", response_model=Deleted)
def delete(name: str, version: str, svc=Depends(get_service)) -> dict:
    svc.delete(name, version)
    return {"deleted": f"{name}/{version}"}
