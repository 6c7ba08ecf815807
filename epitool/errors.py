"""Exceptions and warnings raised by epitool.

Bad input is reported once, at the boundary, with an :class:`InputError` that names the
file, frame or label concerned and says what to do. The command line turns it into a
single line on stderr and exit status 2.
"""

from __future__ import annotations


class InputError(ValueError):
    """Input that epitool cannot analyse correctly.

    The message names the offending file, frame or cell and what the user can do.
    """


class EpitoolWarning(UserWarning):
    """A result is valid but deserves attention (e.g. an empty frame, a constant signal)."""
