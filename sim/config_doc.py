"""A config as YAML with a comment on every field (``--print-config`` of the trainers).

``commented_yaml(values, docs)``: ``values`` is the config as nested mappings (sections of
fields), ``docs`` maps ``"section.field"`` (or a top-level ``"field"``) to its one-line meaning
with the unit. Every field must have a doc (:func:`missing_docs` lists those that do not).
"""
from __future__ import annotations

import json


def _scalar(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v) if (not v or any(c in v for c in ":#{}[],&*!|>'\"%@`") or v.strip() != v) else v
    return json.dumps(v)


def missing_docs(values: dict, docs: dict[str, str], prefix: str = "") -> list[str]:
    out = []
    for k, v in values.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key + "." not in docs and any(f"{key}.{s}" in docs for s in v) or (
                isinstance(v, dict) and not docs.get(key)):
            out += missing_docs(v, docs, key + ".")
        elif not docs.get(key):
            out.append(key)
    return out


def commented_yaml(values: dict, docs: dict[str, str], header: str = "") -> str:
    """YAML text of ``values`` (sections one level deep), each field followed by ``# doc``."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    for k, v in values.items():
        if isinstance(v, dict):
            lines.append(f"{k}:" + (f"  # {docs[k]}" if docs.get(k) else ""))
            width = max((len(f"  {f}: {_scalar(x)}") for f, x in v.items()), default=0)
            for f, x in v.items():
                item = f"  {f}: {_scalar(x)}"
                lines.append(f"{item.ljust(width)}  # {docs.get(f'{k}.{f}', '')}".rstrip())
        else:
            lines.append(f"{k}: {_scalar(v)}  # {docs.get(k, '')}".rstrip())
    return "\n".join(lines) + "\n"


def print_config_action(render):
    """An argparse action class for ``--print-config``: prints ``render()`` and exits 0 at parse
    time (like ``--version``), so the command's required flags are not needed for it."""
    import argparse

    class _PrintConfig(argparse.Action):
        def __init__(self, option_strings, dest, **kw):
            kw.setdefault("help", "print the full default config (YAML, a comment per field) and exit")
            super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

        def __call__(self, parser, namespace, values, option_string=None):
            import sys

            sys.stdout.write(render())
            parser.exit(0)

    return _PrintConfig
