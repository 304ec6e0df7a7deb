"""Every subcommand explains itself: a one-line summary, a description and two examples in its --help."""

from __future__ import annotations

import argparse

import pytest

from graspgait.pipeline.cli import build_parser, main


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    top = build_parser()
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _summaries() -> dict[str, str]:
    top = build_parser()
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    return {a.dest: a.help for a in sub._choices_actions}


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_subcommand_help_has_summary_description_and_two_examples(name, capsys):
    parser = _subcommands()[name]
    summary = _summaries()[name]
    assert summary and "\n" not in summary
    assert parser.description
    assert parser.epilog.startswith("examples:")
    examples = [line.strip() for line in parser.epilog.splitlines()[1:] if line.strip()]
    assert len(examples) >= 2 and all(e.startswith(f"graspgait {name}") for e in examples), examples
    assert main([name, "--help"]) == 0
    out = capsys.readouterr().out
    for e in examples:  # the raw formatter keeps each example on its own line, as typed
        assert f"  {e}\n" in out
    assert "-q, --quiet" in out


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_examples_parse(name):
    """Each example is a command line the parser accepts (what it names exists)."""
    import shlex

    parser = build_parser()
    for line in _subcommands()[name].epilog.splitlines()[1:]:
        words = shlex.split(line.split(">")[0])[1:]
        if words:
            parser.parse_args(words)
