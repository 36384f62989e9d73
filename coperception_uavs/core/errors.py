"""Exceptions the CLI turns into one line on stderr and exit status 2.

Every one survives pickling (it crosses process boundaries from generation workers): an error
whose constructor does not take its message alone defines ``__reduce__``.
"""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user: reported as one line, exit status 2, no traceback."""


class ConfigError(UserError):
    """An invalid configuration value; the message names the offending key."""

    def __init__(self, key: str, message: str):
        super().__init__(f"config error: {key}: {message}")
        self.key = key
        self.message = message

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str]]:
        return type(self), (self.key, self.message)


class DatasetError(UserError):
    """A path that is not a (consistent) dataset, or a refused write."""


class FlightError(UserError):
    """A flight failed in a generation worker; the one-line message names the flight."""


class DiskFullError(DatasetError):
    """A write refused for lack of space (ENOSPC, EDQUOT); the message names the file."""
