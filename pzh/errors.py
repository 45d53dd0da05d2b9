"""The one base class of every error that bad input raises.

An :class:`InputError` is the user's to fix: its message is one line that names the file or
flag, the key or line, and the fix. ``pzh.cli`` prints it as ``pzh: error: ...`` and exits
with code 2. Any other exception is a fault of pzh and keeps its traceback, so that it is
reported rather than mistaken for a bad file. Each input has its own subclass (``RigError``,
``ExperimentError``, ``SpecError``, ...); all are ``ValueError`` as well, for callers of the
library that catch that.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input; the message names where it came from and how to fix it."""


class ExperimentError(InputError):
    """An experiment description or its recording is not usable; the message says where and
    how."""
