"""CLI subcommand groups, one module each (discovered by :mod:`kerchief.cli`).

A module defines ``register(subparsers)``; it adds its parsers with
``set_defaults(func=handler)``. Handlers only turn arguments into a call of one
pipeline/package function and return its result. Modules starting with ``_`` are helpers.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any


@dataclass
class Result:
    """A command's answer: ``data`` for ``--json``, ``text`` for people."""

    data: dict[str, Any]
    text: str | None = None
    exit_code: int = 0  # non-zero when the command finished but something failed (batch)


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout instead of text"
    )


class _Renamed(argparse.Action):
    """An old option spelling: refused with the one that replaced it (exit 2, one line)."""

    def __init__(self, option_strings, dest, hint: str = "", **kwargs):
        kwargs.pop("help", None)
        super().__init__(option_strings, argparse.SUPPRESS, help=argparse.SUPPRESS, **kwargs)
        self.hint = hint

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} is renamed: {self.hint}")


def add_renamed_flag(parser: argparse.ArgumentParser, old: str, hint: str, nargs=None) -> None:
    """Refuse ``old`` (a spelling kerchief used before) with ``hint`` naming the new one."""
    parser.add_argument(old, action=_Renamed, hint=hint, nargs=nargs)


SIM_PARAM_HELP = (
    "set a simulator parameter (a SimParams field, docs/sim.md), repeatable, "
    "e.g. --sim-param k_tension_n_m=2000 (default: the reference scene)"
)
STRATEGY_PARAM_HELP = (
    "set a strategy parameter, repeatable, e.g. --strategy-param vt_rev_s=3 "
    "(default: the strategy's own defaults)"
)


def add_sim_param_flag(parser: argparse.ArgumentParser, help: str = SIM_PARAM_HELP) -> None:
    """``--sim-param NAME=VALUE``: one simulator parameter, the same name everywhere."""
    parser.add_argument("--sim-param", action="append", default=[], metavar="NAME=VALUE", help=help)
    add_renamed_flag(
        parser, "--param", "a simulator parameter is --sim-param NAME=VALUE, a strategy "
        "parameter --strategy-param NAME=VALUE", nargs=1,
    )  # fmt: skip


def add_strategy_flags(
    parser: argparse.ArgumentParser, *, extra: tuple[str, ...] = (), params: bool = True
) -> None:
    """``--strategy`` (choices in one order everywhere: the registry's) and, with
    ``params``, ``--strategy-param NAME=VALUE``."""
    from kerchief.control.strategies import STRATEGIES

    names = (*STRATEGIES, *extra)
    parser.add_argument(
        "--strategy", choices=names, default="accel", metavar="NAME",
        help=f"initiation strategy: {', '.join(names)} (default accel)",
    )  # fmt: skip
    if params:
        parser.add_argument(
            "--strategy-param", action="append", default=[], metavar="NAME=VALUE",
            help=STRATEGY_PARAM_HELP,
        )  # fmt: skip
