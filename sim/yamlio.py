"""YAML reading with one-line errors that name the file (and line) on malformed input."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def read_yaml(path: str | Path):
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(p), None, f"cannot read file ({e.__class__.__name__}: {e})") from None
    try:
        return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(str(p), None, f"malformed YAML: {where}{problem}") from None
