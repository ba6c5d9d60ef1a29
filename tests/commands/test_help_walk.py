"""Every subcommand's --help: each option has help text and, where it has a default,
states it; the old option spellings are refused with the new name."""

from __future__ import annotations

import argparse

import pytest

from kerchief.cli import build_parser, main


def _silent(default) -> bool:
    """A default that needs no words: "not given", a flag that is off, an empty list."""
    if default is None or default is False or default is argparse.SUPPRESS:
        return True
    return isinstance(default, (list, tuple)) and not default


def _parsers(parser: argparse.ArgumentParser, prog: tuple[str, ...] = ()):
    yield prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*prog, name))


def _options(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            continue
        if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
            continue
        yield action


PARSERS = list(_parsers(build_parser()))


def test_the_walk_reaches_every_command():
    names = {" ".join(p) for p, _ in PARSERS}
    for command in ("process", "batch", "record", "live", "sim run", "sim fit", "wrist run",
                    "import folder", "export lerobot", "report"):  # fmt: skip
        assert command in names


@pytest.mark.parametrize(
    "prog,parser", PARSERS, ids=[" ".join(p) or "kerchief" for p, _ in PARSERS]
)
def test_every_option_has_help_and_states_its_default(prog, parser, capsys):
    missing, silent = [], []
    formatter = parser._get_formatter()
    for action in _options(parser):
        name = action.option_strings[-1] if action.option_strings else action.dest
        if not action.help:
            missing.append(name)
            continue
        text = formatter._expand_help(action)
        stated = _silent(action.default) or "default" in text or "required" in text
        if action.option_strings and not stated:
            silent.append(f"{name} (default {action.default!r})")
    assert not missing, f"kerchief {' '.join(prog)}: options without help: {missing}"
    assert not silent, f"kerchief {' '.join(prog)}: defaults not stated: {silent}"
    # and --help itself prints (exit 0) with every option named
    assert main([*prog, "--help"]) == 0
    out = capsys.readouterr().out
    for action in _options(parser):
        if action.option_strings:
            assert action.option_strings[0] in out


@pytest.mark.parametrize(
    "argv,new",
    [
        (["sim", "run", "--param", "k_tension_n_m=2000"], "--sim-param"),
        (["sim", "fit", "s", "--params", "gamma_per_s", "--out", "o"], "--fit-param"),
        (["wrist", "run", "--param", "vt_rev_s=3"], "--strategy-param"),
    ],
)
def test_old_option_spellings_are_refused_with_the_new_name(argv, new, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "renamed" in err and new in err


DATA_PRODUCING = ("record", "import folder", "import realsense", "import can", "process", "batch",
                  "segment", "live", "report", "export lerobot", "export table", "sim sweep",
                  "sim fit", "demo")  # fmt: skip


def test_every_data_producing_command_takes_quiet_and_q():
    parsers = {" ".join(p): parser for p, parser in PARSERS}
    for name in DATA_PRODUCING:
        flags = {s for a in parsers[name]._actions for s in a.option_strings}
        assert {"--quiet", "-q", "--json"} <= flags, name


def test_output_cut_short_by_the_reader_is_no_traceback():
    """`kerchief ... --json | head`: the reader closing the pipe early ends quietly."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "kerchief.cli", "wrist", "design", "--points", "100000", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.read(100)  # then stop reading, as head does
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert "Traceback" not in err and "BrokenPipe" not in err, err
