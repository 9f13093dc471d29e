"""The two exceptions a user sees: ``UserError`` for any bad input, ``ConfigError`` for a bad setting.

They live apart from the config tree because the whole package raises ``UserError`` (run folders,
checkpoints, command-line arguments), not only the config code.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user (a setting, a file, a command-line argument, a run folder).

    The command line prints the message as one line and exits with status 2; the message names
    what was wrong and what was expected.
    """


class ConfigError(UserError):
    """A configuration file, override or command-line setting is invalid; the message names the key."""
