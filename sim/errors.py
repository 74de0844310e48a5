"""User-facing errors: one clear line, no traceback (the CLI prints ``simgen: error: ...``).

Every :class:`ConfigError` reads ``<file or flag>: <field path>: <what was expected>, got <value>``
(e.g. ``park.yaml: scatter[0].z: expected a number, got 'high'``); the CLI prefixes
``simgen: error: ``.
"""
from __future__ import annotations

import re

_ENV_NAME = re.compile(r"^[A-Z][A-Z0-9_]+$")  # an environment variable stands for itself, like a flag


class SimgenError(Exception):
    """An error caused by user input (a file, a field, an argument), not by a bug."""


class ConfigError(SimgenError):
    """A config or scene file field (or a command-line flag) is wrong.

    ``source`` is the file (None: no file, e.g. an API call or a flag), ``field`` the dotted field
    path (``scatter[0].z``) or the flag (``--pose``), ``problem`` what was expected and what was
    found. The message is ``source: field: problem`` (parts that are None left out; a field
    without a file and not a flag reads ``<config>: field: problem``).
    """

    def __init__(self, source: str | None, field: str | None, problem: str):
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(format_where(source, field) + problem)

    def rerooted(self, source: str | None, prefix: str = "") -> "ConfigError":
        """The same error under another file and with ``prefix`` before its field path."""
        f = f"{prefix}.{self.field}" if prefix and self.field else (prefix or self.field)
        e = ConfigError(source, f, self.problem)
        e.__class__ = self.__class__ if type(self).__init__ is ConfigError.__init__ else ConfigError
        return e


def format_where(source: str | None, field: str | None) -> str:
    """``"source: field: "`` (the message prefix of a :class:`ConfigError`)."""
    parts = []
    if source:
        parts.append(str(source))
    elif not (field and (str(field).startswith("-") or _ENV_NAME.match(str(field)))):
        parts.append("<config>")
    if field:
        parts.append(str(field))
    return "".join(p + ": " for p in parts)
