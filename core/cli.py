"""The ``granrom`` command line.

Subcommands are contributed by each layer through the ``granrom.commands`` entry-point group
(see pyproject.toml): ``granrom.core.commands``, ``granrom.server.commands`` and
``granrom.clients.commands`` each define ``register(cli: CommandTree) -> None``. core discovers
them by name only, so it never imports server or clients.

A command is registered under a path such as ``("simulate",)`` or ``("bench", "dem")``; groups
(``bench``, ``client``, ``models``, ``validate``) are created on first use, so several layers can
add to the same group. Handlers import their heavy modules lazily, so ``granrom --help`` is fast.
"""
from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from typing import Callable

Handler = Callable[[argparse.Namespace], int | None]


class CommandTree:
    """Builds a nested argparse parser from (path, help, configure, handler) registrations."""

    def __init__(self, prog: str = "granrom") -> None:
        from granrom.core import __version__

        self.parser = argparse.ArgumentParser(
            prog=prog,
            description="granrom: data-driven model order reduction for granular media (DEM).",
        )
        self.parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
        self._subparsers: dict[tuple[str, ...], argparse._SubParsersAction] = {}
        self._groups: dict[tuple[str, ...], argparse.ArgumentParser] = {(): self.parser}

    def _group(self, path: tuple[str, ...], help: str | None = None) -> argparse.ArgumentParser:
        if path in self._groups:
            return self._groups[path]
        parent = self._group(path[:-1])
        sub = self._subs(path[:-1], parent)
        p = sub.add_parser(path[-1], help=help or f"{path[-1]} commands")
        p.set_defaults(_handler=lambda a, p=p: (p.print_help(), 2)[1])
        self._groups[path] = p
        return p

    def _subs(self, path: tuple[str, ...], parser: argparse.ArgumentParser):
        if path not in self._subparsers:
            self._subparsers[path] = parser.add_subparsers(metavar="COMMAND", dest="_cmd_" + "_".join(path))
        return self._subparsers[path]

    def group(self, *path: str, help: str) -> None:
        """Declare a command group (optional; groups are created on first use)."""
        self._group(tuple(path), help=help)

    def add(self, *path: str, help: str, configure: Callable[[argparse.ArgumentParser], None] | None = None,
            handler: Handler) -> argparse.ArgumentParser:
        """Register the command ``granrom <path...>``; ``handler(args)`` returns an exit code."""
        parent = self._group(tuple(path[:-1]))
        p = self._subs(tuple(path[:-1]), parent).add_parser(path[-1], help=help, description=help)
        if configure is not None:
            configure(p)
        p.set_defaults(_handler=handler)
        return p


def register_modules(tree: CommandTree, module_names: tuple[str, ...]) -> None:
    """Call ``register(tree)`` of each named module; a module that does not exist is skipped
    (an optional part not installed), any other import error is raised."""
    import importlib

    for name in module_names:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        mod.register(tree)


def build_parser() -> argparse.ArgumentParser:
    """The full parser with every installed layer's commands."""
    tree = CommandTree()
    for ep in sorted(entry_points(group="granrom.commands"), key=lambda e: e.name):
        ep.load()(tree)
    return tree.parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "_handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        rc = handler(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        # Bad input from the user: say what is wrong, without a traceback.
        print(f"granrom: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
