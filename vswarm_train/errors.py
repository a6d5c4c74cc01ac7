"""The library's errors: every error it raises on purpose (a bad input, setting or state) is a
``VswarmError``, whose message is one line naming the file or the parameter and the problem.

Messages name the parameters of the function that was called, in backticks (``pass
`overwrite=True` to replace it``), so they read right to a Python caller; the CLI shows each such
parameter as its command-line flag (``--overwrite``). Each error also keeps the built-in class it
has always been (ValueError, RuntimeError), so code catching those still does.
"""

from __future__ import annotations


class VswarmError(Exception):
    """Base of the library's own errors; the CLI prints one line and exits with status 1."""


class SettingsError(VswarmError, ValueError):
    """A setting out of its range, or settings that contradict each other."""


class OutputExistsError(VswarmError, FileExistsError):
    """An output that exists already and would be replaced without being asked to."""
