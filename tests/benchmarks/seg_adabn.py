"""Issue 15, segmentation: AdaBN on the sim-only checkpoints (``simgen seg adapt-bn``).

For each sim-only run of seed k (a finished ``seg train`` folder), the batch-norm statistics are
re-estimated on the 20 real *training* images that the real-only run of seed k was trained on,
without their labels (a list file of their ``rgb.png`` paths), and the adapted model is scored::

    python tests/benchmarks/seg_adabn.py adapt --out /tmp/seg-adabn       # validation only
    python tests/benchmarks/seg_adabn.py test  --out /tmp/seg-adabn --settings dr-town/all,...  # test, once
    python tests/benchmarks/seg_adabn.py table --out /tmp/seg-adabn

``--layers all`` is AdaBN as published; ``encoder`` re-estimates the encoder's layers only.
``diag-prior`` (validation only, a diagnostic and not a method: it uses the real pool's labels to
pick the images) adapts on the 20 real pool images whose tree fraction is closest to the sim
training set's mean, to test whether the class-prior shift is what AdaBN trips over.
The run folders are the issue-15 scratch runs (``--sim-runs`` / ``--real-runs`` patterns).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

SIM_RUNS = {"dr-town": ("/tmp/segdr2/sweep/randomized/runs/real0_sim120_seed{k}", 5),
            "dr-town-veg": ("/tmp/lead/tune/out/tune/sim_dr-town-veg/runs/real0_sim120_seed{k}", 3),
            "neutral": ("/tmp/segdr2/sweep/neutral/runs/real0_sim120_seed{k}", 5),
            # seg_dr-town-night.yaml sim-only (dr_seg_sweep.py tune, 2026-12-17, this analysis's item 3)
            "dr-town-night": ("/tmp/seg-adabn/tune/tune/sim_seg_dr-town-night/runs/real0_sim120_seed{k}", 5)}
REAL_TRAIN = "/tmp/segdr2/sweep/real/runs/real20_sim0_seed{k}"     # whose 20 training images are used
REAL_600 = "/tmp/segdr4/sweep/real/runs/real20_sim0_seed{k}"       # converged real-only (seeds 0-2)
SCOPES = ("all", "encoder")


def _keys(run: Path, name: str, dom: str | None = None) -> list[str]:
    rows = [line.split("\t") for line in (run / name).read_text().splitlines() if line.strip()]
    return [k for d, k in rows if dom is None or d == dom]


def image_list(out: Path, k: int) -> Path:
    """The 20 real training images of the real-only run of seed ``k``: their rgb.png paths only."""
    run = Path(REAL_TRAIN.format(k=k))
    real = Path(json.loads((run / "config.json").read_text())["data"]["real"])
    f = out / "lists" / f"real_train_seed{k}.txt"
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text("".join(f"{real}/frames/{key}/camera/rgb.png\n" for key in _keys(run, "train.txt", "real")))
    return f


def prior_list(out: Path, sim_run: Path, k: int) -> Path:
    """Diagnostic: the 20 real-pool training-side images (neither validation nor test) whose tree
    pixel fraction is closest to the mean of the sim run's training images (labels used to pick)."""
    import numpy as np
    from PIL import Image

    cfg = json.loads((sim_run / "config.json").read_text())["data"]
    real, sim = Path(cfg["real"]), Path(cfg["sim"])

    def frac(root, key):
        return float(np.isin(np.asarray(Image.open(root / "frames" / key / "camera" / "semantic.png")), [8, 9]).mean())

    target = float(np.mean([frac(sim, key) for key in _keys(sim_run, "train.txt", "sim")]))
    held = set(_keys(sim_run, "val.txt")) | set(_keys(sim_run, "test.txt"))
    pool = sorted(p.name for p in (real / "frames").iterdir() if p.name not in held)
    pick = sorted(pool, key=lambda key: (abs(frac(real, key) - target), key))[:20]
    f = out / "lists" / f"prior_seed{k}.txt"
    f.write_text("".join(f"{real}/frames/{key}/camera/rgb.png\n" for key in pick))
    return f


def adapt(args) -> None:
    from segmentation.adapt_bn import adapt_run

    for kind, (pat, n) in SIM_RUNS.items():
        for k in range(n):
            src = Path(pat.format(k=k))
            lst = image_list(args.out, k)
            for scope in SCOPES:
                m = adapt_run(src, lst, args.out / "runs" / kind / scope / f"seed{k}", scope=scope, eval_test=False,
                              log=lambda s: None)
                print(kind, scope, k, "val tree IoU", round(m["val"]["iou"][1], 4),
                      "(sim-only", round(m["source_metrics"]["val"]["iou"][1], 4), ")", flush=True)
            if kind in ("dr-town", "dr-town-veg"):
                m = adapt_run(src, prior_list(args.out, src, k), args.out / "runs" / kind / "diag-prior" / f"seed{k}",
                              eval_test=False, log=lambda s: None)
                print(kind, "diag-prior", k, "val tree IoU", round(m["val"]["iou"][1], 4), flush=True)


def test(args) -> None:
    from dr_seg_sweep import score_test_once

    for setting in args.settings.split(","):
        kind, scope = setting.split("/")
        if scope.startswith("diag"):
            raise SystemExit("the diagnostic is validation only")
        for run in sorted((args.out / "runs" / kind / scope).glob("seed*")):
            print(setting, run.name, "test tree IoU", round(score_test_once(run), 4), flush=True)


def _confusion_stats(m: dict) -> tuple[float, float, float]:
    (tn, fp), (fn, tp) = m["confusion"]
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1), (tp + fp) / (tn + fp + fn + tp)


def table(args) -> list[dict]:
    import numpy as np

    real_test = [json.loads((Path(REAL_600.format(k=k)) / "metrics.json").read_text())["test"]["iou"][1]
                 for k in range(3)]
    ref = float(np.mean(real_test))
    rows = []
    for kind, (pat, n) in SIM_RUNS.items():
        for scope in ("none",) + SCOPES + (("diag-prior",) if kind in ("dr-town", "dr-town-veg") else ()):
            vals, tests, prec, rec, frac = [], [], [], [], []
            for k in range(n):
                if scope == "none":
                    m = json.loads((Path(pat.format(k=k)) / "metrics.json").read_text())
                    t = m["test"]["iou"][1] if "test" in m else None
                    if (Path(pat.format(k=k)) / "test_once.json").is_file():
                        t = json.loads((Path(pat.format(k=k)) / "test_once.json").read_text())["test"]["iou"][1]
                else:
                    run = args.out / "runs" / kind / scope / f"seed{k}"
                    m = json.loads((run / "metrics.json").read_text())
                    t = (json.loads((run / "test_once.json").read_text())["test"]["iou"][1]
                         if (run / "test_once.json").is_file() else None)
                vals.append(m["val"]["iou"][1])
                tests.append(t)
                p, r, f = _confusion_stats(m["val"])
                prec.append(p), rec.append(r), frac.append(f)
            rows.append({"kind": kind, "bn": scope, "seeds": n, "val": vals, "test": tests, "val_precision": prec,
                         "val_recall": rec, "val_pred_tree_frac": frac})
    for r in rows:
        fmt = lambda v: f"{np.mean(v):.3f} ({min(v):.3f}-{max(v):.3f})"  # noqa: E731
        t = [x for x in r["test"] if x is not None]
        print(f"| {r['kind']} | {r['bn']} | {r['seeds']} | {fmt(r['val'])} | "
              f"{fmt(t) + f' = {np.mean(t) / ref:.2f}x' if len(t) == len(r['test']) else '-'} | "
              f"{np.mean(r['val_precision']):.3f} / {np.mean(r['val_recall']):.3f} / {np.mean(r['val_pred_tree_frac']):.3f} | "
              f"{', '.join(f'{v:.3f}' for v in r['val'])} | "
              f"{', '.join('-' if v is None else f'{v:.3f}' for v in r['test'])} |")
    print(f"real-only 600 steps test (seeds 0-2): {', '.join(f'{v:.3f}' for v in real_test)}, mean {ref:.3f}")
    if args.json:
        args.json.write_text(json.dumps({"real_only_test": real_test, "rows": rows}, indent=1))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("phase", choices=("adapt", "test", "table"))
    p.add_argument("--out", type=Path, default=Path("/tmp/seg-adabn"))
    p.add_argument("--settings", default="dr-town/all,dr-town-veg/all", help="test: KIND/LAYERS,... scored once")
    p.add_argument("--json", type=Path, default=None, help="table: also write the rows here")
    args = p.parse_args(argv)
    {"adapt": adapt, "test": test, "table": table}[args.phase](args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
