"""Errors a user can cause or meet, and fix: ``femxdem`` prints them as one line, exit code 2.

Raise :class:`UserError` (or a subclass) wherever an input, a file or a folder is refused;
the message names the file or key, the hint says what to do::

    raise UserError(f"scene file {path} not found", "check the path")

prints ``femxdem: error: scene file x.toml not found — check the path``. Being a
``ValueError``, it is caught by code that already expects one for bad input.
"""
from __future__ import annotations


class UserError(ValueError):
    """Bad input the user can fix: ``what`` names the file or key, ``hint`` what to do."""

    def __init__(self, what: str, hint: str = ""):
        self.what, self.hint = what, hint
        super().__init__(f"{what} — {hint}" if hint else what)

