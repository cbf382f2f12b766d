"""Command-line commands contributed by granrom.core (registered via entry points).

Each subsystem keeps its commands in its own ``*_commands.py`` module next to its code, with a
``register(tree)`` function; this module only lists them. Handlers import lazily.
"""
from __future__ import annotations

import importlib

from granrom.core.cli import CommandTree

# Modules that define register(tree). A missing module (work in progress) is skipped.
_MODULES = (
    "granrom.core.dem.commands",
    "granrom.core.scene.commands",
    "granrom.core.cg_commands",
    "granrom.core.campaign_commands",
    "granrom.core.rom.commands",
    "granrom.core.rom.bench_commands",
)


def register(tree: CommandTree) -> None:
    tree.group("bench", help="benchmarks that print tables and write JSON")
    tree.group("validate", help="validation suites that print expected/measured tables")
    for name in _MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        mod.register(tree)
