"""Exceptions the CLI turns into one line on stderr and exit status 2."""


class UserError(Exception):
    """Bad input from the user: reported as one line, exit status 2, no traceback."""


class ConfigError(UserError):
    """An invalid configuration value; the message names the offending key."""

    def __init__(self, key: str, message: str):
        super().__init__(f"config error: {key}: {message}")
        self.key = key


class DatasetError(UserError):
    """A path that is not a (consistent) dataset, or a refused write."""
