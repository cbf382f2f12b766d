"""The REST API (FastAPI): the app factory (:mod:`.app`), shared dependencies (:mod:`.deps`),
the routers (:mod:`.routers`: health, models, status, metrics, scene, view) and the response
models that give ``/status`` and ``/models`` their OpenAPI schema (:mod:`.schemas`)."""
