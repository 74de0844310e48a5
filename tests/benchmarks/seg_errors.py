"""Issue 15, segmentation error analysis on the stand-in real domain's VALIDATION split.

For finished ``seg train`` runs (real-only, sim-only dr-town / dr-town-veg, their AdaBN copies):
the binary confusion, which source layers the falsely-called-tree pixels come from (and which
tree pixels are missed: trunk or canopy), tree IoU by the frame's time of day, tree-pixel recall
by tree-instance distance and size, and an image grid (image | truth | one column per model)::

    python tests/benchmarks/seg_errors.py --grid tests/benchmarks/results/seg_error_grid.png \\
        --json tests/benchmarks/results/seg_error_analysis.json

Per-instance numbers: the stand-in frames have no instance image or depth, so an instance's pixels
are approximated by the true tree pixels inside its visible 2D box (``labels.json`` boxes_2d) and
its distance is the norm of its 3D box centre in the camera frame (boxes_3d); overlapping boxes
count a pixel for each box. Only the validation split is read (never the test split).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

MODELS = {  # label: (run pattern, seeds)
    "real-only (20 real, 600 steps)": ("/tmp/segdr4/sweep/real/runs/real20_sim0_seed{k}", 3),
    "sim-only dr-town": ("/tmp/segdr2/sweep/randomized/runs/real0_sim120_seed{k}", 5),
    "sim-only dr-town-veg": ("/tmp/lead/tune/out/tune/sim_dr-town-veg/runs/real0_sim120_seed{k}", 3),
    "sim-only neutral": ("/tmp/segdr2/sweep/neutral/runs/real0_sim120_seed{k}", 5),
    "sim-only dr-town-night": ("/tmp/seg-adabn/tune/tune/sim_seg_dr-town-night/runs/real0_sim120_seed{k}", 5),
    "sim-only dr-town-veg-night": ("/tmp/seg-adabn/tune/tune/sim_dr-town-veg-night/runs/real0_sim120_seed{k}", 3),
    "dr-town + AdaBN": ("/tmp/seg-adabn/runs/dr-town/all/seed{k}", 5),
    "dr-town-veg + AdaBN": ("/tmp/seg-adabn/runs/dr-town-veg/all/seed{k}", 3),
    "dr-town-night + AdaBN": ("/tmp/seg-adabn/runs/dr-town-night/all/seed{k}", 5),
}
GRID = ["real-only (20 real, 600 steps)", "sim-only dr-town", "sim-only dr-town-veg", "sim-only dr-town-night",
        "dr-town + AdaBN"]
TREE = (8, 9)
DIST_BINS = [0, 10, 20, 40, 1e9]
SIZE_BINS = [0, 30, 150, 600, 1e9]  # visible pixels at the rendered 96 x 96


def predict(run: Path):
    """(val keys, predicted labels (N, H, W) uint8, config) of a finished run, on its validation split."""
    import torch

    from segmentation.data import ClassMap, SegDataset, open_source
    from segmentation.model import build_model
    from segmentation.run_files import load_run_checkpoint
    from segmentation.train import RunConfig

    cfg = RunConfig.from_dict(json.loads((run / "config.json").read_text()), str(run / "config.json"))
    keys = [line.split("\t")[1] for line in (run / "val.txt").read_text().splitlines() if line.strip()]
    src = open_source(cfg.data.real)
    ds = SegDataset([("real", k) for k in keys], {"real": src}, {"real": ClassMap.for_source(src, cfg.data.target)},
                    cfg.data.size)
    model = build_model(cfg.model.encoder, 2, log=lambda s: None)
    model.load_state_dict(load_run_checkpoint(run / "checkpoint.pt")["model"])
    model.eval()
    preds = []
    with torch.no_grad():
        for i in range(0, len(ds), 8):
            x = torch.stack([ds.get(j)[0] for j in range(i, min(i + 8, len(ds)))])
            preds.append(model(x).argmax(1).numpy().astype(np.uint8))
    return keys, np.concatenate(preds), cfg, src


def frame_info(root: Path, key: str, size) -> dict:
    """Source layer ids at the training size (nearest), rgb, time of day, tree instances."""
    from PIL import Image

    cam = root / "frames" / key / "camera"
    h, w = size
    sem = np.asarray(Image.open(cam / "semantic.png").resize((w, h), Image.NEAREST)).astype(np.int32)
    rgb = np.asarray(Image.open(cam / "rgb.png").convert("RGB").resize((w, h), Image.BILINEAR))
    meta = json.loads((cam / "meta.json").read_text())
    lab = json.loads((root / "frames" / key / "labels.json").read_text())
    H0, W0 = meta["camera"]["height"], meta["camera"]["width"]
    centres = {b["instance"]: b["sensors"]["camera"]["center"] for b in lab["boxes_3d"] if "camera" in b["sensors"]}
    inst = []
    for b in lab["boxes_2d"]["camera"]:
        if b["layer"] in TREE and b["pixels"] > 0 and b["instance"] in centres:
            x0, y0, x1, y1 = b["visible_box"]
            inst.append({"pixels": b["pixels"], "dist": float(np.linalg.norm(centres[b["instance"]])),
                         "box": (int(y0 * h / H0), int(np.ceil(y1 * h / H0)), int(x0 * w / W0), int(np.ceil(x1 * w / W0)))})
    return {"sem": sem, "rgb": rgb, "tod": meta["appearance"]["time_of_day"], "inst": inst}


def _iou(tp, fp, fn):
    return tp / max(tp + fp + fn, 1)


def analyse(pred: np.ndarray, frames: list[dict], names: dict[int, str]) -> dict:
    sem = np.stack([f["sem"] for f in frames])
    truth = np.isin(sem, TREE)
    p = pred == 1
    tp, fp, fn = int((p & truth).sum()), int((p & ~truth).sum()), int((~p & truth).sum())
    out = {"iou": _iou(tp, fp, fn), "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1),
           "pred_tree_frac": float(p.mean()), "true_tree_frac": float(truth.mean())}
    layers = {}
    for lid in np.unique(sem):
        m = sem == lid
        layers[names.get(int(lid), str(lid))] = {"pixels": int(m.sum()), "called_tree": float(p[m].mean()),
                                                 "share_of_fp": (float((p & m).sum() / max(fp, 1)) if lid not in TREE
                                                                 else None),
                                                 "share_of_fn": (float((~p & m).sum() / max(fn, 1)) if lid in TREE
                                                                 else None)}
    out["layers"] = layers
    tod = {}
    for t in sorted({f["tod"] for f in frames}):
        idx = [i for i, f in enumerate(frames) if f["tod"] == t]
        a, b = p[idx], truth[idx]
        tod[t] = {"images": len(idx), "iou": _iou(int((a & b).sum()), int((a & ~b).sum()), int((~a & b).sum()))}
    out["time_of_day"] = tod
    for name, field, bins in (("distance_m", "dist", DIST_BINS), ("size_px96", "pixels", SIZE_BINS)):
        acc = {}
        for i, f in enumerate(frames):
            for ins in f["inst"]:
                j = int(np.searchsorted(bins, ins[field], side="right") - 1)
                y0, y1, x0, x1 = ins["box"]
                t = truth[i, y0:y1, x0:x1]
                hit = (p[i, y0:y1, x0:x1] & t).sum()
                a = acc.setdefault(j, [0, 0, 0])
                a[0] += int(hit)
                a[1] += int(t.sum())
                a[2] += 1
        out[name] = {f"{bins[j]:g}-{bins[j + 1]:g}": {"instances": v[2], "tree_pixels": v[1],
                                                     "recall": v[0] / max(v[1], 1)} for j, v in sorted(acc.items())}
    return out


def _mean(vals):
    v = [x for x in vals if x is not None]
    return float(np.mean(v)) if v else None


def summary(results: dict) -> None:
    """Markdown tables: mean over seeds (pooled per seed, then averaged)."""
    labels = list(results)
    print("| model | seeds | val tree IoU | precision | recall | predicted / true tree fraction |")
    print("|---|---:|---|---|---|---|")
    for lab in labels:
        rs = results[lab]
        print(f"| {lab} | {len(rs)} | {_mean([r['iou'] for r in rs]):.3f} | {_mean([r['precision'] for r in rs]):.3f} "
              f"| {_mean([r['recall'] for r in rs]):.3f} | {_mean([r['pred_tree_frac'] for r in rs]):.3f} / "
              f"{rs[0]['true_tree_frac']:.3f} |")
    layer_names = sorted(results[labels[0]][0]["layers"], key=lambda n: -results[labels[0]][0]["layers"][n]["pixels"])
    print("\nFraction of each source layer's validation pixels called tree (mean over seeds); "
          "in brackets its share of all false-positive (or, for tree layers, false-negative) pixels")
    print("| layer | pixels | " + " | ".join(labels) + " |")
    print("|---|---:|" + "---|" * len(labels))
    for n in layer_names:
        cells = []
        for lab in labels:
            ls = [r["layers"].get(n) for r in results[lab]]
            share = _mean([x["share_of_fp"] if x["share_of_fp"] is not None else x["share_of_fn"] for x in ls if x])
            cells.append(f"{_mean([x['called_tree'] for x in ls if x]):.3f} [{share:.2f}]")
        print(f"| {n} | {results[labels[0]][0]['layers'][n]['pixels']} | " + " | ".join(cells) + " |")
    for key, title in (("time_of_day", "tree IoU by time of day"), ("distance_m", "tree-pixel recall by instance "
                                                                   "distance (m)"), ("size_px96", "tree-pixel recall "
                                                                                     "by instance size (px at 96x96)")):
        print(f"\n{title}")
        bins = list(results[labels[0]][0][key])
        count = "images" if key == "time_of_day" else "instances"
        print("| model | " + " | ".join(f"{b} ({results[labels[0]][0][key][b][count]})" for b in bins) + " |")
        print("|---|" + "---|" * len(bins))
        f = "iou" if key == "time_of_day" else "recall"
        for lab in labels:
            print(f"| {lab} | " + " | ".join(f"{_mean([r[key].get(b, {}).get(f) for r in results[lab]]):.3f}"
                                             for b in bins) + " |")


def grid(path: Path, frames, keys, preds: dict, layer_colors: dict, rows: int = 8) -> None:
    """image | truth (layer colours) | per model: TP green, FP red, FN blue, the rest dimmed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_tod: dict = {}
    for i, f in enumerate(frames):
        by_tod.setdefault(f["tod"], []).append(i)
    pick = []
    while len(pick) < rows and any(by_tod.values()):
        for t in sorted(by_tod):
            if by_tod[t] and len(pick) < rows:
                pick.append(by_tod[t].pop(0))
    cols = ["image", "truth"] + list(preds)
    fig, ax = plt.subplots(len(pick), len(cols), figsize=(1.5 * len(cols), 1.5 * len(pick)), dpi=80)
    for r, i in enumerate(pick):
        f = frames[i]
        truth = np.isin(f["sem"], TREE)
        ims = [f["rgb"], np.array([layer_colors.get(int(v), (255, 0, 255)) for v in f["sem"].ravel()],
                                  np.uint8).reshape(*f["sem"].shape, 3)]
        for lab in preds:
            p = preds[lab][i] == 1
            im = (f["rgb"] * 0.35).astype(np.uint8)
            im[p & truth] = (40, 220, 40)
            im[p & ~truth] = (235, 40, 40)
            im[~p & truth] = (50, 90, 255)
            ims.append(im)
        for c, im in enumerate(ims):
            a = ax[r, c]
            a.imshow(im, interpolation="nearest")
            a.set_xticks([]), a.set_yticks([])
            if r == 0:
                a.set_title(cols[c].replace(" (20 real, 600 steps)", "").replace(" + ", "\n+ "), fontsize=7)
            if c == 0:
                a.set_ylabel(f"{keys[i]}\n{f['tod']}", fontsize=7)
    fig.suptitle("validation, seed 0: green = tree found, red = falsely called tree, blue = tree missed", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--grid", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--models", default=";".join(MODELS), help="labels of MODELS, separated by ;")
    args = p.parse_args(argv)
    results, seed0 = {}, {}
    frames = keys0 = None
    for lab in args.models.split(";"):
        pat, n = MODELS[lab]
        for k in range(n):
            keys, pred, cfg, src = predict(Path(pat.format(k=k)))
            if frames is None:
                keys0 = keys
                frames = [frame_info(src.root, key, cfg.data.size) for key in keys]
                info = json.loads((src.root / "dataset.json").read_text())
                names = {ly["id"]: ly["name"] for ly in info["layers"]}
                colors = {ly["id"]: tuple(ly["color"]) for ly in info["layers"]}
            assert keys == keys0, "every run must share the validation split"
            results.setdefault(lab, []).append(analyse(pred, frames, names))
            if k == 0:
                seed0[lab] = pred
    summary(results)
    if args.grid:
        grid(args.grid, frames, keys0, {lab: seed0[lab] for lab in GRID if lab in seed0}, colors)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
