"""``mocap-node --help`` and ``mocap-node CMD --help`` for every command, as a user runs them.

The commands are discovered from the parser, so a new one is covered without touching this
file. Every ``--help`` runs in its own process (the installed console script when there is one,
else ``python -m node.cli``); they start together, so the module costs one start-up, not nine.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from node.cli import build_parser

Command = tuple[str, ...]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _commands(
    parser: argparse.ArgumentParser, prefix: Command = ()
) -> Iterator[tuple[Command, argparse.ArgumentParser]]:
    """Every parser reachable from ``parser``, with the words that select it."""
    yield prefix, parser
    for name, sub in _subparsers(parser).items():
        yield from _commands(sub, (*prefix, name))


PARSERS = dict(_commands(build_parser()))


def _entry_point() -> list[str]:
    script = Path(sys.executable).with_name("mocap-node")
    found = str(script) if script.exists() else shutil.which("mocap-node")
    return [found] if found else [sys.executable, "-m", "node.cli"]


@pytest.fixture(scope="module")
def help_output() -> dict[Command, subprocess.CompletedProcess[str]]:
    """``--help`` of every command, run in parallel processes."""
    procs = {
        cmd: subprocess.Popen(
            [*_entry_point(), *cmd, "--help"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for cmd in PARSERS
    }
    out = {}
    for cmd, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        out[cmd] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    return out


def test_the_parser_has_the_commands_the_readme_names() -> None:
    """Guards the discovery itself: if it found nothing, every test below would be vacuous."""
    top = {cmd[0] for cmd in PARSERS if cmd}
    assert {"info", "convert", "bench", "sim", "send", "recv", "relay", "demo"} <= top


@pytest.mark.parametrize("cmd", list(PARSERS), ids=lambda c: " ".join(("mocap-node", *c)))
def test_help_shows_usage_and_every_option(
    cmd: Command, help_output: dict[Command, subprocess.CompletedProcess[str]]
) -> None:
    r = help_output[cmd]
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    text = r.stdout
    assert text.startswith(f"usage: {' '.join(('mocap-node', *cmd))} ")
    for action in PARSERS[cmd]._actions:
        if action.help == argparse.SUPPRESS:
            continue
        if isinstance(action, argparse._SubParsersAction):
            for name in action.choices:
                assert f"    {name} " in text, f"command {name!r} missing from the help"
            continue
        assert action.help, f"{action.option_strings or action.dest} has no help text"
        if action.option_strings:
            for opt in action.option_strings:
                assert opt in text, f"{opt} missing from the help"
        elif action.choices:
            for choice in action.choices:
                assert str(choice) in text, f"choice {choice!r} missing from the help"
        else:
            name = action.metavar if isinstance(action.metavar, str) else action.dest
            assert name in text, f"argument {name} missing from the help"
