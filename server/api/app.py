"""FastAPI app factory: ``create_app(settings)``; the lifespan starts/stops the Service
(registry, zenoh session, loop thread). One uvicorn worker per service (the loop lives in it)."""
from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi_offline import FastAPIOffline

from granrom.server.api.guard import RequestGuard, validation_error_detail
from granrom.server.registry import Conflict, NotFound, RegistryError, StorageError, TooLarge
from granrom.server.service import Service, ServiceError
from granrom.server.settings import Settings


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

    # FastAPIOffline: /docs and /redoc served with self-hosted Swagger UI / ReDoc assets (the
    # stock pages load them from a CDN and are blank on a machine without internet)
    app = FastAPIOffline(title="granrom service", version="1",
                  description="Real-time reduced-order granular simulation: model management, status, "
                              "scene control. Real-time data flows over zenoh (docs/wire.md).",
                  lifespan=lifespan)
    app.state.service = svc
    for r in (health, models, status, metrics, scene, view):
        app.include_router(r.router)

    app.add_middleware(RequestGuard, token=svc.settings.token_value,
                       upload_limit=lambda: svc.settings.max_upload_bytes)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        # never echo a large input back (a 10 MB body came back in the 422 once)
        return JSONResponse({"detail": validation_error_detail(exc.errors())}, status_code=422)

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
