"""User-facing errors.

Every mistake a user can make (a bad config value, a missing file, an unknown
registry name) raises :class:`EMSUserError`. The CLI prints its message as one
line and exits with code 2; nothing else turns into a traceback for the user.
"""

from __future__ import annotations


class EMSUserError(Exception):
    """An error caused by user input. ``str(err)`` is a complete one-line message."""

    exit_code = 2


class ConfigError(EMSUserError, ValueError):
    """An invalid configuration value. The message names the offending key."""


class DataError(EMSUserError):
    """A missing or corrupt data file. The message names the file."""


class RegistryError(EMSUserError, KeyError):
    """An unknown or duplicate registry name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""
