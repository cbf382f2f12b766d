"""Command-line commands contributed by granrom.clients (registered via entry points)."""
from __future__ import annotations

import importlib

_MODULES = ("granrom.clients.client_commands",)


def register(tree) -> None:
    for name in _MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        mod.register(tree)
