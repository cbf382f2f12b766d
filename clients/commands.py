"""Command-line commands contributed by granrom.clients (registered via entry points)."""
from __future__ import annotations

from granrom.core.cli import register_modules

MODULES = ("granrom.clients.client_commands",)


def register(tree) -> None:
    register_modules(tree, MODULES)
