"""A small exception tree; each class also inherits the matching built-in.

``except ValueError`` keeps working for callers that do not know kerchief, and the
CLI turns any :class:`KerchiefError` into one line on stderr and exit code 2.
"""

from __future__ import annotations


class KerchiefError(Exception):
    """Base class of every error kerchief raises on purpose."""


class ConfigError(KerchiefError, ValueError):
    """A parameter, manifest field or option is invalid; the message names it."""


class OutputBusy(ConfigError):
    """Another live kerchief process holds the lock on this output: nothing is wrong with
    the input, it is being written right now."""


class DataError(KerchiefError, ValueError):
    """Input data (a frame, a log, an index) is corrupt, truncated or inconsistent."""


class SessionError(DataError):
    """A session folder is missing a required part or cannot be read."""


class CanProtocolError(DataError):
    """A CAN frame does not match the wrist protocol (unknown id, wrong length)."""


class MissingDependencyError(KerchiefError, ImportError):
    """An optional extra is not installed; the message carries the pip command."""

    def __init__(self, package: str, extra: str, purpose: str = "") -> None:
        why = f" for {purpose}" if purpose else ""
        super().__init__(
            f"{package} is needed{why} but is not installed: pip install 'kerchief[{extra}]'"
        )
        self.package = package
        self.extra = extra


class SafetyStop(KerchiefError, RuntimeError):
    """The controller stopped the wrist (encoder timeout, limit fault)."""
