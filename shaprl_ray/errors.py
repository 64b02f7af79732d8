"""The project's error types.

A :class:`ShaprlError` is a problem with the user's input: the CLI prints its message as one line
and exits with status 2, and nothing is half-written. Any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class ShaprlError(Exception):
    """A problem with the user's input: the CLI prints it as one line and exits with status 2."""


class StudyError(ShaprlError):
    """An invalid study description (names the offending field)."""


class DatasetError(ShaprlError):
    """A results dataset that is missing, unreadable or does not match the schema."""


class UnknownNameError(ShaprlError, ValueError):
    """A name outside the vocabulary (a task, an engine, a target...).

    Also a :class:`ValueError`, so library callers that catch that keep working.
    """


def did_you_mean(value: str, valid: Iterable[str]) -> str:
    """`` (did you mean 'Hopper'?)`` for the closest valid name (case-insensitive), or ``""``."""
    valid = list(valid)
    lowered = {v.lower(): v for v in valid}
    if value.lower() in lowered:
        return f" (did you mean {lowered[value.lower()]!r}?)"
    close = difflib.get_close_matches(value, valid, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_name(what: str, value: str, valid: Iterable[str]) -> str:
    """``value`` if it is one of ``valid``; otherwise :class:`UnknownNameError` naming the valid ones.

    :param what: what the name names, for the message (``"task"``, ``"engine"``).
    """
    valid = tuple(valid)
    if value not in valid:
        raise UnknownNameError(f"unknown {what} {value!r}{did_you_mean(str(value), valid)}; valid: {', '.join(valid)}")
    return value
