"""granrom.clients: what operators, HIL rigs and engineers run against ``granrom serve``.

    from granrom.clients import GranromClient, ConnectionConfig
    with GranromClient(ConnectionConfig()) as c:
        c.send_controls({"outlet_velocity": 0.3})
        for out in c.outputs(): ...

Clients share only the wire format and key names with the server (``granrom.core.wire``).
Submodules import lazily so that ``import granrom.clients`` stays cheap.
"""
from __future__ import annotations

_EXPORTS = {
    "GranromClient": "granrom.clients.session",
    "Output": "granrom.clients.session",
    "ClientError": "granrom.clients.session",
    "ConnectionConfig": "granrom.clients.config",
    "ModelsClient": "granrom.clients.rest",
    "RestError": "granrom.clients.rest",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'granrom.clients' has no attribute {name!r}")
