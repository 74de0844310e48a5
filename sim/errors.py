"""User-facing errors: one clear line, no traceback (the CLI prints ``simgen: error: ...``)."""
from __future__ import annotations


class SimgenError(Exception):
    """An error caused by user input (a file, a field, an argument), not by a bug."""


class ConfigError(SimgenError):
    """A config or scene file field is wrong.

    The message names the file and the dotted field path, what was found and what was expected.
    """

    def __init__(self, source: str | None, field: str | None, problem: str):
        self.source = source
        self.field = field
        self.problem = problem
        where = source or "<config>"
        if field:
            where = f"{where}: field '{field}'"
        super().__init__(f"{where}: {problem}")
