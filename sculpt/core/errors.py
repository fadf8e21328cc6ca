"""The two kinds of failure a user can be told about.

:class:`UserError` is a mistake in what the user gave (a file, a field, a
value). The command line turns it into ``sculpt <stage>: error: <file>:
<field>: <what is wrong>`` and exit status 2, never a traceback.

:class:`InfeasibleError` means the inputs were well formed but the result
would be unsafe or break a hard constraint (a trajectory that still collides,
a program that would exceed a joint limit). Exit status 3, and nothing is
written under the primary artefact's name.

Any other exception is a bug in sculpt and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input.

    Parameters
    ----------
    message : str
        What is wrong, ideally with what was expected and what was found.
    file : str or path, optional
        The file the mistake is in.
    field : str, optional
        The field path inside that file, e.g. ``patches.forehead.corners[2]``.
    """

    exit_code = 2

    def __init__(self, message: str, file=None, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field

    def __str__(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        parts.append(self.message)
        return ": ".join(parts)

    def located(self, file=None, field: str | None = None) -> "UserError":
        """Return this error with a file (and field prefix) filled in where missing."""
        if self.file is None and file is not None:
            self.file = str(file)
        if field:
            self.field = field if not self.field else f"{field}.{self.field}"
        return self


class InfeasibleError(UserError):
    """Well-formed input whose result would break a hard constraint (exit 3)."""

    exit_code = 3
