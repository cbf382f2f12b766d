"""The ``granrom`` command line.

Subcommands are contributed by each layer through the ``granrom.commands`` entry-point group
(see pyproject.toml): ``granrom.core.commands``, ``granrom.server.commands`` and
``granrom.clients.commands`` each define ``register(cli: CommandTree) -> None``. core discovers
them by name only, so it never imports server or clients.

A command is registered under a path such as ``("simulate",)`` or ``("bench", "dem")``; groups
(``bench``, ``client``, ``models``, ``validate``) are created on first use, so several layers can
add to the same group.

Registration is lazy, so ``granrom --help`` imports neither numpy, numba nor httpx: a layer's
``register`` only declares its commands (:meth:`CommandTree.lazy`: path, help and the module that
implements it). The module itself -- whose ``register(tree)`` adds the arguments and the handler
with :meth:`CommandTree.add` -- is imported only when its command is run or its own ``--help`` is
asked for (:meth:`CommandTree.load_for`). Handlers import their heavy modules inside the handler.
"""
from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from typing import Callable

Handler = Callable[[argparse.Namespace], int | None]

EXTRAS: dict[str, str] = {
    "sklearn": "train", "matplotlib": "plot", "distributed": "campaign", "dask": "campaign",
    "meshio": "export", "pyevtk": "export", "h5netcdf": "export", "schemathesis": "bench", "lammps": "lammps",
}
"""Optional packages -> the extra of granrom that installs them (pyproject.toml)."""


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
        self._stubs: dict[tuple[str, ...], argparse.ArgumentParser] = {}
        self.declared: dict[tuple[str, ...], tuple[str, str]] = {}
        """Lazily declared commands: path -> (module, help)."""
        self.registered: dict[tuple[str, ...], str] = {}
        """Commands added by their modules (:meth:`add`): path -> help."""
        self.group_helps: dict[tuple[str, ...], list[str]] = {}
        """Every help text given to :meth:`group`, by path (declarations and modules agree)."""
        self._loaded: set[str] = set()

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
        self.group_helps.setdefault(tuple(path), []).append(help)
        self._group(tuple(path), help=help)

    def lazy(self, *path: str, module: str, help: str) -> None:
        """Declare the command ``granrom <path...>``, implemented by ``module`` (whose
        ``register(tree)`` adds it with :meth:`add`); the module is imported only by
        :meth:`load_for` / :meth:`load_all`. ``help`` is shown in the command listing."""
        key = tuple(path)
        parent = self._group(key[:-1])
        p = self._subs(key[:-1], parent).add_parser(key[-1], help=help, description=help)
        p.set_defaults(_handler=_unavailable(module, key))
        self._stubs[key] = p
        self.declared[key] = (module, help)

    def declare(self, groups=(), commands=()) -> None:
        """Declare ``groups`` ((path, help), ...) and lazy ``commands`` ((path, module, help), ...)
        -- a layer's whole ``register`` (see :mod:`granrom.core.commands`)."""
        for path, help in groups:
            self.group(*path, help=help)
        for path, module, help in commands:
            self.lazy(*path, module=module, help=help)

    def add(self, *path: str, help: str, configure: Callable[[argparse.ArgumentParser], None] | None = None,
            handler: Handler) -> argparse.ArgumentParser:
        """Register the command ``granrom <path...>``; ``handler(args)`` returns an exit code.
        A command declared with :meth:`lazy` is completed in place."""
        key = tuple(path)
        self.registered[key] = help
        p = self._stubs.pop(key, None)
        if p is None:
            parent = self._group(key[:-1])
            p = self._subs(key[:-1], parent).add_parser(key[-1], help=help, description=help)
        else:
            p.description = help
        if configure is not None:
            configure(p)
        p.set_defaults(_handler=handler)
        return p

    def load(self, module: str) -> None:
        """Import ``module`` and call its ``register(tree)`` (once)."""
        import importlib

        if module not in self._loaded:
            self._loaded.add(module)
            importlib.import_module(module).register(self)

    def selected(self, argv: list[str]) -> tuple[str, ...]:
        """The command path that ``argv`` selects: its longest leading run of words naming a
        group or a command (``("bench", "dem")`` for ``bench dem --json x``)."""
        path: tuple[str, ...] = ()
        for word in argv:
            nxt = path + (word,)
            if nxt not in self._groups and nxt not in self.declared and nxt not in self.registered:
                break
            path = nxt
        return path

    def load_for(self, argv: list[str]) -> None:
        """Import the module of the command that ``argv`` runs, if it was declared lazily; every
        module when ``argv`` names a command that was not declared (one a module adds on its own)."""
        path = self.selected(argv)
        rest = argv[len(path):]
        if path not in self.declared and path not in self.registered and rest and not rest[0].startswith("-"):
            self.load_all()
        elif path in self.declared:
            module = self.declared[path][0]
            try:
                self.load(module)
            except ModuleNotFoundError as exc:
                if exc.name != module:
                    raise  # a missing dependency of an installed module: say which
                # the module is not installed: the command's handler says so

    def load_all(self) -> None:
        """Import every declared command's module (the full parser, e.g. for documentation); a
        module that is not installed is skipped."""
        for module, _ in list(self.declared.values()):
            try:
                self.load(module)
            except ModuleNotFoundError as exc:
                if exc.name != module:
                    raise


def parse_assignments(items: list[str], option: str = "--set") -> dict:
    """``["a=1", "b=true", "c=x"]`` -> ``{"a": 1, "b": True, "c": "x"}`` (values as JSON when they
    parse, else strings). Raises ValueError for an item without ``=`` or with an empty key."""
    import json

    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{option} expects KEY=VALUE, got {it!r}")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def _unavailable(module: str, path: tuple[str, ...]) -> Handler:
    def handler(args: argparse.Namespace) -> int:
        print(f"granrom: error: {' '.join(path)!r} is not provided by {module}", file=sys.stderr)
        return 2

    return handler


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


def build_tree() -> CommandTree:
    """A tree with every installed layer's commands declared (their modules not yet imported)."""
    tree = CommandTree()
    for ep in sorted(entry_points(group="granrom.commands"), key=lambda e: e.name):
        ep.load()(tree)
    return tree


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for ``argv``: every command listed, the selected one complete; with
    ``argv=None`` every command complete (all command modules imported)."""
    tree = build_tree()
    if argv is None:
        tree.load_all()
    else:
        tree.load_for(argv)
    return tree.parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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
    except ModuleNotFoundError as exc:
        extra = EXTRAS.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"granrom: error: this command needs {exc.name}, an optional dependency: "
              f"pip install 'granrom[{extra}]' (or granrom[all])", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        # Bad input from the user: say what is wrong, without a traceback.
        print(f"granrom: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
