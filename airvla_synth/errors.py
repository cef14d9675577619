"""Error types shared by every stage.

`InputError` is bad user input (a config, a scene file, a capture, a PLY): the CLI
prints its message and exits with status 2. Anything else is an internal failure
(exit status 1).
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input; the message names the file and, where there is one, the field."""

    def __init__(self, message: str, path: str | Path | None = None, field: str | None = None):
        self.path = None if path is None else Path(path)
        self.field = field
        where = ""
        if path is not None:
            where = f"{path}"
            if field:
                where += f": {field}"
            where += ": "
        elif field:
            where = f"{field}: "
        super().__init__(where + message)
