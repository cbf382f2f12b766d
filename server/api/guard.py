"""Refuse a state-changing HTTP request before its body is read (pure ASGI middleware).

FastAPI reads (and, for multipart uploads, spools to disk) a request's body before it runs
the route's dependencies, so a token check written as a dependency answers 401 only after a
50 MB body has been read, and a size check after a 200 MB upload has been written to disk. This
guard runs first, on the headers alone:

1. methods other than GET, HEAD and OPTIONS need ``Authorization: Bearer <token>`` when a token
   is configured (401 without one, 403 with a wrong one);
2. a declared ``Content-Length`` above the route's limit is refused (413): the upload route
   ``POST /models`` allows the service's upload limit, every other route ``json_limit``;
3. a body without a length (chunked) is counted while it streams and cut at the limit (413).

The routes keep their own token dependency (it documents the security scheme in OpenAPI).
"""
from __future__ import annotations

import json
import secrets
from typing import Awaitable, Callable

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
JSON_LIMIT = 64 * 1024
"""Largest body of a request other than a model upload (bytes); real ones are under 100 bytes."""
UPLOAD_OVERHEAD = 64 * 1024
"""Multipart framing allowed on top of the model-size limit (bytes)."""


async def _reply(send, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    hs = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
          (b"connection", b"close")]
    hs += [(k.encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": hs})
    await send({"type": "http.response.body", "body": body})


class RequestGuard:
    """ASGI middleware; see the module docstring.

    Args:
        app: the ASGI app.
        token: returns the configured token, or None (no token needed).
        upload_limit: returns the model-size limit in bytes (``Settings.max_upload_bytes``).
        upload_routes: (method, path) pairs that carry model uploads.
        json_limit: body limit of every other route, bytes.
    """

    def __init__(self, app, *, token: Callable[[], str | None], upload_limit: Callable[[], int],
                 upload_routes: frozenset[tuple[str, str]] = frozenset({("POST", "/models")}),
                 json_limit: int = JSON_LIMIT) -> None:
        self.app = app
        self.token = token
        self.upload_limit = upload_limit
        self.upload_routes = upload_routes
        self.json_limit = int(json_limit)

    def limit_for(self, method: str, path: str) -> int:
        if (method, path.rstrip("/") or "/") in self.upload_routes:
            return int(self.upload_limit()) + UPLOAD_OVERHEAD
        return self.json_limit

    async def __call__(self, scope, receive: Callable[[], Awaitable[dict]], send) -> None:
        if scope["type"] != "http" or scope.get("method") in SAFE_METHODS:
            return await self.app(scope, receive, send)
        method, path = scope["method"], scope.get("path", "")
        headers = {k.lower(): v for k, v in scope.get("headers", [])}
        tok = self.token()
        if tok:
            auth = headers.get(b"authorization", b"").decode("latin-1").strip()
            scheme, _, cred = auth.partition(" ")
            if scheme.lower() != "bearer" or not cred.strip():
                return await _reply(send, 401, "this call needs 'Authorization: Bearer <token>'",
                                    {"www-authenticate": "Bearer"})
            if not secrets.compare_digest(cred.strip().encode(), tok.encode()):
                return await _reply(send, 403, "wrong token")
        limit = self.limit_for(method, path)
        declared = headers.get(b"content-length")
        if declared is not None:
            text = declared.decode("latin-1").strip()
            if not text.isdigit():
                return await _reply(send, 400, f"invalid Content-Length {text[:40]!r}")
            if int(text) > limit:
                return await _reply(send, 413, f"request body of {int(text)} bytes exceeds the limit of "
                                               f"{limit} bytes for {method} {path}")
        seen = 0
        over = False
        started = False

        async def counted() -> dict:
            nonlocal seen, over
            msg = await receive()
            if msg.get("type") == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    over = True
                    # end the body here; the app's parser fails and its reply is replaced by 413
                    return {"type": "http.disconnect"}
            return msg

        async def sending(msg: dict) -> None:
            nonlocal started
            if over:
                if msg["type"] == "http.response.start" and not started:
                    started = True
                    await _reply(send, 413, f"request body exceeds the limit of {limit} bytes for {method} {path}")
                return
            await send(msg)

        try:
            await self.app(scope, counted, sending)
        except Exception:
            if not over:
                raise
        if over and not started:
            await _reply(send, 413, f"request body exceeds the limit of {limit} bytes for {method} {path}")


def validation_error_detail(errors: list[dict], max_errors: int = 20, max_input_chars: int = 200) -> list[dict]:
    """pydantic/FastAPI validation errors without the large inputs they would echo back: each
    error keeps its type, location and message, and its input only when short."""
    out = []
    for e in errors[:max_errors]:
        d = {"type": str(e.get("type", "")), "loc": [x if isinstance(x, (int, str)) else str(x) for x in e.get("loc", ())],
             "msg": str(e.get("msg", ""))[:max_input_chars]}
        if "input" in e:
            try:  # only what JSON can carry (an input of Infinity once made the 422 a 500)
                text = json.dumps(e["input"], allow_nan=False)
                plain = True
            except (TypeError, ValueError, OverflowError):
                try:
                    text = repr(e["input"])[: max_input_chars + 1]
                except ValueError:  # e.g. an integer past Python's 4300-digit str limit
                    text = "<" + "x" * max_input_chars + ">"
                plain = False
            if len(text) > max_input_chars:
                d["input"] = f"<{len(text)}+ characters, not echoed>" if not plain else \
                    f"<{len(text)} characters, not echoed>"
            else:
                d["input"] = e["input"] if plain and isinstance(e["input"], (int, float, str, bool, type(None))) else text
        out.append(d)
    if len(errors) > max_errors:
        out.append({"type": "truncated", "loc": [], "msg": f"{len(errors) - max_errors} more errors"})
    return out
