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
