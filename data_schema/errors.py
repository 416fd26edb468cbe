"""The schema's exceptions, and :func:`writing`: how every writer names its file in an
OSError (a full disk) that names none."""
from __future__ import annotations

import contextlib
import os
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


WRITTEN = "femxdem_written"
"""The attribute :func:`writing` sets on an OSError: the path being written."""


@contextlib.contextmanager
def writing(path):
    """Say which ``path`` was being written in an OSError raised meanwhile.

    ``pickle.dump`` into an open file, ``os.write`` and HDF5's own errors say "No space left
    on device" without saying where; a writer that knows its path wraps its writes in this,
    so the message a user sees says which file or folder met the full disk. The error keeps
    its type, text and ``filename``; the path goes into its ``femxdem_written`` attribute.
    The innermost (most specific) writer's path wins."""
    try:
        yield
    except OSError as exc:
        if getattr(exc, WRITTEN, None) is None:
            setattr(exc, WRITTEN, os.fspath(path))
        raise


def written_path(exc: BaseException) -> str | None:
    """The file an OSError names, or else the path a writer attached (:func:`writing`)."""
    if not isinstance(exc, OSError):
        return None
    return exc.filename or getattr(exc, WRITTEN, None)
