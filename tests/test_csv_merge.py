"""Keyed CSV merges (sim.io.atomic.atomic_merge_csv) and the benchmark phases that write with it:
``dr_seg_sweep.py tune`` called twice keeps the first call's rows (it used to overwrite tune.csv)."""
from __future__ import annotations

import csv
import importlib.util
import types
from pathlib import Path

from sim.io.atomic import atomic_merge_csv

ROOT = Path(__file__).resolve().parents[1]


def _read(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.DictReader(f)
        rows = list(r)
        return list(r.fieldnames or []), rows


def test_merge_keeps_other_rows_replaces_same_key_and_appends_new_columns(tmp_path):
    p = tmp_path / "t.csv"
    atomic_merge_csv(p, [{"v": "a", "seed": 0, "iou": 0.5}, {"v": "a", "seed": 1, "iou": 0.25}], ("v", "seed"))
    first = p.read_bytes()
    assert first == b"v,seed,iou\na,0,0.5\na,1,0.25\n"
    atomic_merge_csv(p, [{"v": "b", "seed": 0, "iou": 0.125, "extra": None},
                         {"v": "a", "seed": 1, "iou": 0.75}], ("v", "seed"))
    cols, rows = _read(p)
    assert cols == ["v", "seed", "iou", "extra"]
    assert [(r["v"], r["seed"], r["iou"], r["extra"]) for r in rows] == [
        ("a", "0", "0.5", ""), ("a", "1", "0.75", ""), ("b", "0", "0.125", "")]  # in place, then appended
    atomic_merge_csv(p, [], ("v", "seed"))  # nothing new: the file as it was
    assert _read(p)[1] == rows
    assert not [q for q in tmp_path.iterdir() if q.name != "t.csv"]  # no temp file left


def _dr_seg_sweep():
    spec = importlib.util.spec_from_file_location("dr_seg_sweep_t", ROOT / "tests/benchmarks/dr_seg_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tune_twice_keeps_the_first_calls_rows(tmp_path, monkeypatch, capsys):
    m = _dr_seg_sweep()
    iou = {"sim_dr-town": 0.4, "sim_dr-town_no-lighting": 0.3, "sim_dr-town_no-camera": 0.2}

    def run_cells(args, folder, sim, cells, steps, eval_test, seeds, init=None):  # the trained runs' rows
        return [{"real": r, "sim": s, "seed": k, "sim_share": 1.0, "steps": steps, "val_iou_tree": iou[sim] + k / 100,
                 "run": f"real{r}_sim{s}_seed{k}"} for r, s in cells for k in seeds]

    monkeypatch.setattr(m, "run_cells", run_cells)
    monkeypatch.setattr(m, "_complete", lambda args, ds: True)
    args = types.SimpleNamespace(out=tmp_path, scenario="dr-town", sim_only=50, tune_sim=0, real=20, steps=100,
                                 tune_seeds=2, variants=["all", "lighting"], phase="tune")
    m.tune(args)
    args.variants = ["camera"]
    m.tune(args)
    _, rows = _read(tmp_path / "tune.csv")
    got = {(r["variant"], int(r["seed"])): float(r["val_iou_tree"]) for r in rows}
    assert got == {(v, k): iou[v] + k / 100 for v in iou for k in (0, 1)}
    # the same variant again with new results replaces its rows, the others stay
    iou["sim_dr-town_no-lighting"] = 0.35
    args.variants = ["lighting"]
    m.tune(args)
    _, rows = _read(tmp_path / "tune.csv")
    assert len(rows) == 6
    assert {(r["variant"], int(r["seed"])): float(r["val_iou_tree"]) for r in rows} == {
        (v, k): iou[v] + k / 100 for v in iou for k in (0, 1)}
