"""The errors mmteleop raises for its users.

Every error meant for a person derives from :class:`MmteleopError`, and its message is
one line that says what is wrong and, where it helps, what to do. The command line
prints such an error as ``mmteleop COMMAND: error: MESSAGE`` and exits with status 1;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "InputError",
    "MmteleopError",
    "ParamsError",
    "RecordingError",
    "UsageError",
    "one_line",
]


class MmteleopError(Exception):
    """Base of every user-facing mmteleop error; the message is one line."""


class ParamsError(MmteleopError, ValueError):
    """A robot parameter file is missing, unreadable or invalid."""


class RecordingError(MmteleopError):
    """A recording cannot be written or read."""


class InputError(MmteleopError, ValueError):
    """A value given to the controller or the loop is not acceptable (NaN, wrong type)."""


class UsageError(MmteleopError):
    """A command-line request that cannot be carried out (bad path, port in use, ...)."""


def one_line(exc: BaseException) -> str:
    """Short one-line description of an exception (``strerror`` for an OSError)."""
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())
