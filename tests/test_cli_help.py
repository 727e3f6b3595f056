"""Every flag and argument of every ``anerf`` command has help, and every command's ``--help`` renders
(without a doubled or empty ``(default: ...)``)."""

from __future__ import annotations

import argparse

import pytest

from anerf.cli import COMMANDS, HelpFormatter, build_parser, main


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser(command)
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]


def test_the_command_list_is_complete():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(COMMANDS)
    assert all(a.help for a in parser._actions)  # --help, --version, the command
    assert all(action.help for action in sub._choices_actions)  # each command's one-line help


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_flag_of_every_command_has_help(command):
    missing = [a.option_strings or [a.dest] for a in _subparser(command)._actions
               if not (a.help and a.help.strip()) and a.help != argparse.SUPPRESS]
    assert not missing, f"anerf {command}: no help for {missing}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_renders_without_doubled_defaults(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: anerf {command}")
    assert "(default: None)" not in text and "(default: False)" not in text and "(default: [])" not in text
    fmt = HelpFormatter(command)
    for action in _subparser(command)._actions:
        shown = (fmt._get_help_string(action) or "").replace("%(default)s", "X")
        assert shown.lower().count("(default") <= 1, shown
