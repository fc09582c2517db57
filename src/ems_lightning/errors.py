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


def user_error_cause(err: BaseException | None) -> EMSUserError | None:
    """The project's own error that ``err`` is or wraps (OmegaConf reports a resolver's error as "DataError
    raised while resolving interpolation: ..."), following ``__cause__`` / ``__context__``; None if none."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, EMSUserError):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def did_you_mean(name: object, options) -> str:
    """``"; did you mean 'x'?"``, the end of an error message naming the option closest to ``name``, or ``""``
    when none is close (:func:`difflib.get_close_matches`)."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(option) for option in options], n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


class RegistryError(EMSUserError, KeyError):
    """An unknown or duplicate registry name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, SLURM's time limit, ``docker stop``), raised in the main thread like Ctrl-C so that
    the same clean-up runs: atomic writes and staging folders are removed on the way out. The CLI prints
    one line and exits with code 143 (128 + 15). ``train`` leaves SIGTERM itself to Lightning, which stops
    at the end of a batch, and raises this once Lightning has shut down."""
