"""The schema's exceptions."""
from __future__ import annotations

from collections.abc import Sequence


class SchemaError(ValueError):
    """Data or a file that does not conform to the schema; ``problems`` lists why."""

    def __init__(self, message: str, problems: Sequence[str] = ()):
        self.problems = list(problems) or [message]
        super().__init__(message if not problems else
                         message + "\n  - " + "\n  - ".join(self.problems))


class NotValidatable(SchemaError):
    """A path the validator cannot check at all (a directory, a missing file, a file that is
    not one of the schema's kinds); the message is one line naming the path and saying what
    is accepted."""
