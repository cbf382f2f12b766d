"""FastAPI app factory: ``create_app(settings)``; the lifespan starts/stops the Service
(registry, zenoh session, loop thread). One uvicorn worker per service (the loop lives in it)."""
from __future__ import annotations

import json
from contextlib import asynccontextmanager

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse

from granrom.server.registry import Conflict, NotFound, RegistryError, StorageError, TooLarge
from granrom.server.service import Service, ServiceError
from granrom.server.settings import Settings


class BodyLimit:
    """ASGI middleware: stop reading a request body once it exceeds ``limit()`` bytes (413).

    The Content-Length check above refuses a declared oversized body up front; this one covers
    chunked uploads without a length, which the multipart parser would otherwise spool to disk in
    full before the registry's own byte count sees them.
    """

    def __init__(self, app, limit) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        limit = int(self.limit())
        seen = 0
        over = False
        replaced = False

        async def counted():
            nonlocal seen, over
            msg = await receive()
            if msg.get("type") == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    over = True
                    raise HTTPException(413, f"request body exceeds the upload limit of {limit} bytes")
            return msg

        async def sending(msg):
            # the form parser turns our exception into a 400; answer 413 instead
            nonlocal replaced
            if over and msg["type"] == "http.response.start" and not replaced:
                replaced = True
                body = json.dumps({"detail": f"request body exceeds the upload limit of {limit} bytes"}).encode()
                await send({"type": "http.response.start", "status": 413,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
                await send({"type": "http.response.body", "body": body})
                return
            if replaced:
                return
            await send(msg)

        return await self.app(scope, counted, sending)


def create_app(settings: Settings | None = None, service: Service | None = None) -> FastAPI:
    """Build the app. ``service`` may be given (already configured, not started) for tests."""
    from granrom.server.api.routers import health, metrics, models, scene, status, view

    svc = service or Service(settings or Settings())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        svc.start()
        try:
            yield
        finally:
            svc.stop()

    app = FastAPI(title="granrom service", version="1",
                  description="Real-time reduced-order granular simulation: model management, status, "
                              "scene control. Real-time data flows over zenoh (docs/wire.md).",
                  lifespan=lifespan)
    app.state.service = svc
    for r in (health, models, status, metrics, scene, view):
        app.include_router(r.router)

    @app.middleware("http")
    async def _limit_body(request: Request, call_next):
        # refuse an oversized upload from its Content-Length before the body is read (the
        # registry also counts the bytes it copies, for chunked uploads without a length)
        n = request.headers.get("content-length")
        limit = svc.settings.max_upload_bytes + 64 * 1024
        if request.method in ("POST", "PUT") and n is not None and n.isdigit() and int(n) > limit:
            return JSONResponse({"detail": f"request of {n} bytes exceeds the upload limit of "
                                           f"{svc.settings.max_upload_bytes} bytes"}, status_code=413)
        return await call_next(request)

    app.add_middleware(BodyLimit, limit=lambda: svc.settings.max_upload_bytes + 64 * 1024)

    # domain errors -> HTTP status, each answered as {"detail": reason}
    statuses = {TooLarge: 413, StorageError: 507, Conflict: 409, RegistryError: 422, NotFound: 404,
                ServiceError: 409}

    def _reply(status: int):
        async def handler(request: Request, exc: Exception):
            return JSONResponse({"detail": str(exc)}, status_code=status)
        return handler

    for exc_type, code in statuses.items():
        app.add_exception_handler(exc_type, _reply(code))

    return app
