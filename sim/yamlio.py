"""YAML reading with one-line errors that name the file (and line) on malformed input.

The loader refuses a key given twice in one mapping (PyYAML's default silently keeps the last);
``<<`` merge keys may still be overridden, as YAML intends.
"""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError

_LOADER = None


class DuplicateKeyError(Exception):
    def __init__(self, key, line: int, first: int):
        self.key, self.line, self.first = key, line, first


def _loader():
    """A safe loader class (the C one when available) that rejects duplicate mapping keys."""
    global _LOADER
    if _LOADER is not None:
        return _LOADER
    import yaml

    base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

    class StrictLoader(base):  # type: ignore[misc, valid-type]
        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen: dict = {}
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        continue
                    try:
                        key = self.construct_object(key_node, deep=True)
                        hash(key)
                    except Exception:
                        continue  # unhashable keys: PyYAML's own error follows
                    line = key_node.start_mark.line + 1
                    if key in seen:
                        raise DuplicateKeyError(key, line, seen[key])
                    seen[key] = line
            return super().construct_mapping(node, deep=deep)

    _LOADER = StrictLoader
    return StrictLoader


def loads(text: str, source: str | None = None):
    """Parse YAML text (a safe load that refuses duplicate keys); errors name ``source`` and the line."""
    import yaml

    try:
        return yaml.load(text, Loader=_loader())
    except DuplicateKeyError as e:
        raise ConfigError(source, str(e.key), f"expected each key once in a mapping, got '{e.key}' again "
                          f"at line {e.line} (first at line {e.first})") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(source, None, f"malformed YAML: {where}{problem}") from None
    except (ValueError, TypeError, OverflowError) as e:  # e.g. a bad timestamp scalar
        raise ConfigError(source, None, f"malformed YAML: {e}") from None


def read_yaml(path: str | Path):
    """Load a YAML file (see :func:`loads`); a missing or unreadable file is a :class:`ConfigError`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "file not found" if not p.exists()
                          else "expected a file, got a directory")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(p), None, f"cannot read file ({e.__class__.__name__}: {e})") from None
    return loads(text, str(p))
