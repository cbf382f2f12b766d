"""Command-line commands contributed by granrom.server (registered via entry points)."""
from __future__ import annotations

from granrom.core.cli import register_modules

MODULES = ("granrom.server.serve", "granrom.server.bench.commands", "granrom.server.router")


def register(tree) -> None:
    register_modules(tree, MODULES)
