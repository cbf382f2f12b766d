"""The command line: lazy registration (``granrom --help`` without numpy, numba, httpx), the
declared commands matching what their modules register, and help texts for users."""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys

from granrom.core.cli import build_tree

HEAVY = ("numpy", "numba", "httpx", "scipy", "h5py", "sklearn", "zenoh")


def _imported_by(argv: list[str]) -> list[str]:
    """Top-level modules imported by ``granrom <argv>`` run in a fresh interpreter."""
    code = ("import json, sys\nfrom granrom.core.cli import main\n"
            "try:\n    main(json.loads(sys.argv[1]))\nexcept SystemExit:\n    pass\n"
            "sys.stdout.flush()\nprint('\\nMODULES ' + json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(argv)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.rsplit("MODULES ", 1)[1])


def test_help_imports_no_numerics_and_no_http():
    for argv in (["--help"], ["bench", "--help"], ["serve", "--help"], ["warmup", "--help"]):
        mods = _imported_by(argv)
        assert not [m for m in HEAVY if m in mods], (argv, [m for m in HEAVY if m in mods])


def test_the_help_lists_every_command():
    out = subprocess.run([sys.executable, "-m", "granrom.core.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for name in ("serve", "warmup", "simulate", "train", "campaign", "bench", "client", "models", "export"):
        assert re.search(rf"^\s+{name}\s", out.stdout, re.M), name


def test_declared_commands_are_what_the_modules_register():
    tree = build_tree()
    declared = {path: help for path, (_, help) in tree.declared.items()}
    tree.load_all()
    assert tree.registered == declared
    for path, helps in tree.group_helps.items():
        assert len(set(helps)) == 1, (path, helps)


def test_the_selected_command_path():
    tree = build_tree()
    assert tree.selected(["bench", "dem", "--json", "x"]) == ("bench", "dem")
    assert tree.selected(["--help"]) == ()
    assert tree.selected(["models", "--help"]) == ("models",)
    assert tree.selected(["serve", "--scene", "blade"]) == ("serve",)


def _helps(parser: argparse.ArgumentParser, path=()):
    """(path, text) of every help and description in the parser tree."""
    if parser.description:
        yield path, parser.description
    for a in parser._actions:
        if a.help and a.help is not argparse.SUPPRESS:
            yield path, a.help
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _helps(sub, path + (name,))


def test_help_texts_carry_no_development_notes():
    tree = build_tree()
    tree.load_all()
    notes = re.compile(r"\bissue\s*#?\d|\bsession\s*#?\d|\bTODO\b|\bFIXME\b|\bXXX\b", re.I)
    bad = [(p, t) for p, t in _helps(tree.parser) if notes.search(t)]
    assert not bad, bad


def test_a_missing_optional_dependency_names_its_extra(monkeypatch, capsys):
    from granrom.core import cli

    def handler(args):
        raise ModuleNotFoundError("No module named 'sklearn'", name="sklearn")

    tree = cli.CommandTree()
    tree.add("needs-sklearn", help="x", handler=handler)
    monkeypatch.setattr(cli, "build_parser", lambda argv=None: tree.parser)
    assert cli.main(["needs-sklearn"]) == 2
    assert "granrom[train]" in capsys.readouterr().err


def test_parse_assignments_reads_json_values_and_refuses_bare_words():
    from granrom.core.cli import parse_assignments

    assert parse_assignments(["a=1", "b=true", "c=x", "d=[1, 2]"]) == {"a": 1, "b": True, "c": "x", "d": [1, 2]}
    import pytest

    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_assignments(["novalue"])
