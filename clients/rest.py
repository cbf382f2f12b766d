"""REST client for the service's model registry (httpx).

::

    with ModelsClient("http://127.0.0.1:8000", token="...") as m:
        m.list(); m.show("pile", "v1"); m.upload("pile.h5", name="pile", version="v2")
        m.activate("pile", "v2")   # -> {"id": "pile/v2", "active_from_tick": 1234}
        m.delete("pile", "v1")

Errors raise :class:`RestError` whose message is the server's reason (FastAPI ``detail``).
The URL defaults to ``$GRANROM_URL`` or http://127.0.0.1:8000, the token to ``$GRANROM_TOKEN``.
"""
from __future__ import annotations

import os
from pathlib import Path

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"


class RestError(RuntimeError):
    """A failed REST call: ``status`` (HTTP code, 0 = no connection) and the server's ``reason``."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(f"HTTP {status}: {reason}" if status else reason)
        self.status = status
        self.reason = reason


def _reason(r: httpx.Response) -> str:
    try:
        body = r.json()
    except ValueError:
        return r.text.strip() or r.reason_phrase
    d = body.get("detail") if isinstance(body, dict) else None
    if isinstance(d, list):  # pydantic validation errors
        return "; ".join(f"{'.'.join(str(x) for x in e.get('loc', []))}: {e.get('msg')}" for e in d)
    return str(d) if d is not None else str(body)


def split_id(model_id: str) -> tuple[str, str]:
    """``"name/version"`` -> (name, version)."""
    parts = model_id.split("/")
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"model id must be NAME/VERSION, got {model_id!r}")
    return parts[0], parts[1]


class ModelsClient:
    """Model registry calls against one service.

    Args:
        url: base URL (default ``$GRANROM_URL`` or http://127.0.0.1:8000).
        token: bearer token for upload/activate/delete (default ``$GRANROM_TOKEN``).
        timeout: per-request timeout, s (uploads and activation may take longer: 120 s).
    """

    def __init__(self, url: str | None = None, token: str | None = None, timeout: float = 30.0) -> None:
        self.url = (url or os.environ.get("GRANROM_URL") or DEFAULT_URL).rstrip("/")
        if not self.url.startswith(("http://", "https://")):
            raise ValueError(f"URL must start with http:// or https://, got {self.url!r}")
        tok = token if token is not None else os.environ.get("GRANROM_TOKEN")
        headers = {"Authorization": f"Bearer {tok}"} if tok else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def _call(self, method: str, path: str, **kw):
        try:
            r = self._http.request(method, path, **kw)
        except httpx.HTTPError as exc:
            raise RestError(0, f"cannot reach {self.url}: {exc}") from None
        if r.status_code >= 400:
            raise RestError(r.status_code, _reason(r))
        return r.json()

    def list(self) -> list[dict]:
        return self._call("GET", "/models")

    def show(self, name: str, version: str) -> dict:
        return self._call("GET", f"/models/{name}/{version}")

    def upload(self, path: str | Path, name: str | None = None, version: str | None = None) -> dict:
        p = Path(path)
        if not p.is_file():
            raise RestError(0, f"model file {p} does not exist")
        data = {k: v for k, v in (("name", name), ("version", version)) if v}
        with p.open("rb") as fh:
            return self._call("POST", "/models", files={"file": (p.name, fh, "application/x-hdf5")}, data=data,
                              timeout=120.0)

    def activate(self, name: str, version: str) -> dict:
        return self._call("POST", f"/models/{name}/{version}/activate", timeout=120.0)

    def delete(self, name: str, version: str) -> dict:
        return self._call("DELETE", f"/models/{name}/{version}")

    def status(self) -> dict:
        return self._call("GET", "/status")

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "ModelsClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
