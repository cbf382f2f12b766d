"""Command-line commands contributed by granrom.core (registered via entry points).

Each subsystem keeps its commands in its own module next to its code, with a
``register(tree)`` function; this module only lists them. Handlers import lazily.
"""
from __future__ import annotations

from granrom.core.cli import CommandTree, register_modules

MODULES = (
    "granrom.core.dem.commands",
    "granrom.core.scene.commands",
    "granrom.core.cg.commands",
    "granrom.core.campaign.commands",
    "granrom.core.rom.commands",
    "granrom.core.experiments.commands",
    "granrom.core.io.commands",
    "granrom.core.profiles.commands",
)


def register(tree: CommandTree) -> None:
    tree.group("bench", help="benchmarks that print tables and write JSON")
    tree.group("validate", help="validation suites that print expected/measured tables")
    register_modules(tree, MODULES)
