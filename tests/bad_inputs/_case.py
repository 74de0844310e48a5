"""One row of the table-driven bad-input suite (issue 14).

Case modules import it as ``from bad_inputs._case import BadCase`` (pytest puts tests/ on sys.path).
A case names a command line, the files it needs (made by ``setup`` in a fresh folder) and a
fragment of the one-line error it must print. The runner (``test_bad_inputs.py``) checks exit
code 2, exactly one line on stderr starting ``simgen: error:``, no traceback, and that the whole
folder (inputs and --out) is byte-identical before and after the command.

``argv`` items and the ``fragment`` may contain ``{tmp}``, replaced by the case's folder.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable


@dataclass(frozen=True)
class BadCase:
    id: str                      # short unique name, e.g. "scene-layer-id-string"
    klass: str                   # the issue-14 class: output, damaged, config, bounds, silent, wording, training
    argv: tuple[str, ...]        # the simgen command line (without "simgen")
    fragment: str                # text the error line must contain
    setup: Callable[[Path], None] | None = None   # writes the inputs into the case folder
    code: int = 2
    slow: bool = False           # needs a scene build / cast (still run in CI, listed for timing)
    env: dict = field(default_factory=dict)

    def resolved_argv(self, tmp: Path) -> list[str]:
        return [a.replace("{tmp}", str(tmp)) for a in self.argv]
