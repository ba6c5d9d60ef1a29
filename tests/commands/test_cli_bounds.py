"""Numeric options out of range are one line on stderr and exit 2, before anything runs."""

from __future__ import annotations

import pytest

from kerchief.cli import main


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["demo", "--duration-s", "nan"], "--duration-s"),
        (["demo", "--duration-s", "inf"], "--duration-s"),
        (["demo", "--seed", "-1"], "--seed"),
        (["sim", "run", "--duration-s", "1e9"], "--duration-s"),
        (["sim", "run", "--seed", "-1"], "--seed"),
        (["sim", "run", "--record-hz", "1e12"], "--record-hz"),
        (["sim", "strategies", "--seeds", "-3"], "--seeds"),
        (["wrist", "design", "--points", "1000000000"], "--points"),
        (["wrist", "design", "--psi-max-deg", "nan"], "--psi-max-deg"),
        (["wrist", "fk", "--alpha-deg", "nan", "--beta-deg", "1"], "--alpha-deg"),
        (["wrist", "run", "--duration-s", "1e9"], "--duration-s"),
        (["wrist", "run", "--rate-hz", "0"], "--rate-hz"),
        (["batch", "x", "--jobs", "0"], "--jobs"),
        (["export", "lerobot", "x", "--out", "y", "--crf", "99"], "--crf"),
        (["segment", "x", "--chunk-frames", "0"], "--chunk-frames"),
        (["record", "--out", "r", "--seed", "-1"], "--seed"),
        (["record", "--out", "r", "--duration-s", "nan"], "--duration-s"),
        (["record", "--out", "r", "--duration-s", "1e9"], "--duration-s"),
    ],
)
def test_out_of_range_numbers_are_one_line_exit_2(argv, flag, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"argument {flag}:" in err, err
    assert list(tmp_path.iterdir()) == []  # nothing was created


def test_help_and_version_still_exit_0(capsys):
    assert main(["--version"]) == 0
    assert main(["wrist", "design", "--help"]) == 0
    assert "--points" in capsys.readouterr().out
