"""Errors that a user can fix (a bad value, a missing file, an output folder in the way) as opposed to bugs.

:class:`UserError` is the common base. Every console entry point runs under :func:`blockrl.utils.cli.hydra_main`,
which prints a ``UserError`` as one line, ``blockrl-<tool>: error: <message>``, and exits with code 2 and no
traceback (``HYDRA_FULL_ERROR=1`` or ``debug=true`` shows it); any other exception is treated as a bug and keeps
its traceback. So an error class for a mistake the user can fix should subclass ``UserError`` (keeping
``ValueError`` or ``FileNotFoundError`` as a second base where callers already catch those), and its message
should name the file or setting and say what would be accepted. ``blockrl.data.storage.DatasetError`` is
recognised as a user error too (see :data:`FOREIGN_USER_ERRORS`) until it subclasses ``UserError`` itself.
"""
from __future__ import annotations

import sys


class UserError(Exception):
    """A mistake in what the user asked for; the message alone (one line) tells them what to change."""


class ConfigError(UserError, ValueError):
    """A config value outside what the tool accepts: ``rl.batch_size=-3: must be an integer > 0``."""


class CheckpointError(UserError, ValueError):
    """A file that is not a readable blockrl checkpoint (corrupt, truncated, another format)."""


class MissingCheckpointError(CheckpointError, FileNotFoundError):
    """The checkpoint file does not exist."""


class OutputError(UserError, ValueError):
    """The output folder cannot be used as asked (it holds a run, it is a file, there is nothing to resume)."""


# Error classes defined elsewhere that are user errors but do not subclass UserError (yet): "module:Class".
# They are looked up only in modules already imported, so this costs no import.
FOREIGN_USER_ERRORS = ("blockrl.data.storage:DatasetError",)


def is_user_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a mistake the user can fix (printed as one line) rather than a bug (a traceback)."""
    if isinstance(exc, UserError):
        return True
    for spec in FOREIGN_USER_ERRORS:
        module, name = spec.split(":")
        cls = getattr(sys.modules.get(module), name, None)
        if isinstance(cls, type) and isinstance(exc, cls):
            return True
    return False


def one_line(message: str) -> str:
    """``message`` on one line: later lines joined with '; ' (a user error must read as a single line)."""
    parts = [p.strip() for p in str(message).splitlines() if p.strip()]
    return "; ".join(parts)
