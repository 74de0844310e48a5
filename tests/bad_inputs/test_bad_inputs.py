"""Table-driven bad-input suite (issue 14): every row exits 2 with one clear line and changes nothing.

Rows live in ``cases_*.py`` modules of this folder (each exports ``CASES``); this runner collects
them all and goes through ``sim.cli.main`` itself (not a copy of its error handling).
"""
from __future__ import annotations

import hashlib
import importlib
import os
import pkgutil
from pathlib import Path

import pytest

from bad_inputs._case import BadCase


def _all_cases() -> list[BadCase]:
    here = Path(__file__).parent
    cases: list[BadCase] = []
    for m in sorted(pkgutil.iter_modules([str(here)]), key=lambda m: m.name):
        if m.name.startswith("cases_"):
            cases += list(importlib.import_module(f"bad_inputs.{m.name}").CASES)
    ids = [c.id for c in cases]
    dup = {i for i in ids if ids.count(i) > 1}
    assert not dup, f"duplicate case ids: {sorted(dup)}"
    return cases


CASES = _all_cases()


def tree_digest(root: Path) -> dict[str, str]:
    """Relative path -> sha256 (or 'dir' / 'link'), for every entry under ``root``."""
    out: dict[str, str] = {}
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            p = Path(dirpath, d)
            out[str(p.relative_to(root))] = "link" if p.is_symlink() else "dir"
        for f in files:
            p = Path(dirpath, f)
            out[str(p.relative_to(root))] = ("link" if p.is_symlink()
                                             else hashlib.sha256(p.read_bytes()).hexdigest())
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: BadCase, tmp_path: Path, capsys, monkeypatch):
    from sim.cli import main

    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    if case.setup is not None:
        case.setup(tmp_path)
    before = tree_digest(tmp_path)
    capsys.readouterr()
    code = main(case.resolved_argv(tmp_path))
    captured = capsys.readouterr()
    err = captured.err
    assert code == case.code, f"exit {code}, stderr: {err!r}"
    assert "Traceback" not in err + captured.out
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
    assert lines[0].startswith("simgen: error: "), lines[0]
    frag = case.fragment.replace("{tmp}", str(tmp_path))
    assert frag in lines[0], f"{frag!r} not in {lines[0]!r}"
    assert tree_digest(tmp_path) == before, "the command changed files in its folder"


def test_table_is_large_enough():
    assert len(CASES) >= 60, f"issue 14 asks for >= 60 rows, the table has {len(CASES)}"
