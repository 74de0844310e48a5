"""Dataset statistics from the per-frame labels (``simgen dataset stats DIR``).

Per class (the instances' class layer): 3D boxes (one per instance per frame it is seen in),
distinct instances, 2D boxes, box sizes (length, width, height, m), distances (box centre to
the rig, m), 2D visible fraction (per camera box) and LiDAR visible share (per scan box), and
the pixel and return counts per layer. Printed as a table; ``stats.json`` and ``stats.png``
(class histogram, box sizes, distance and visibility distributions, layer colours) are written
into ``out`` (default ``DIR/stats``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError


def dataset_stats(root, out=None, *, plot: bool = True) -> tuple[dict, Path | None]:
    """(statistics, path of stats.png or None); also writes ``stats.json`` when ``plot``."""
    from ..labelers import read_labels
    from .atomic import atomic_write_json
    from .dataset import open as open_dataset

    ds = open_dataset(root)
    lt = ds.layers
    per: dict[str, dict] = {}
    pixels: dict[str, int] = {}
    points: dict[str, int] = {}
    labelled = 0
    for f in ds:
        lab = read_labels(f)
        if lab is None:
            continue
        labelled += 1
        rig = f.pose[:3, 3]
        names = {int(k): v["layer_name"] for k, v in (lab.get("instances") or {}).items()}
        for b in lab.get("boxes_3d") or []:
            c = per.setdefault(names.get(b["instance"], str(b["layer"])), _empty(b["layer"]))
            c["boxes_3d"] += 1
            c["instances"].add(b["instance"])
            c["size"].append(b["world"]["size"])
            c["distance"].append(float(np.linalg.norm(np.asarray(b["world"]["center"]) - rig)))
            for s in b["sensors"].values():
                if "visible_share" in s and s.get("rays_on_box"):
                    c["lidar_share"].append(s["visible_share"])
        for recs in (lab.get("boxes_2d") or {}).values():
            for r in recs:
                c = per.setdefault(names.get(r["instance"], str(r["layer"])), _empty(r["layer"]))
                c["boxes_2d"] += 1
                c["visible"].append(r["visible_fraction"])
        for cnt in (lab.get("counts") or {}).values():
            tgt = points if cnt.get("kind") == "lidar" else pixels
            for lid, n in (cnt.get("layers") or {}).items():
                name = lt[int(lid)].name if int(lid) in lt else lid
                tgt[name] = tgt.get(name, 0) + int(n)
    if labelled == 0:
        raise ConfigError(str(ds.root), "labels", "no frame has labels.json (the dataset was generated without "
                          "labelers); regenerate it with this simgen")
    classes = {}
    for name, c in sorted(per.items(), key=lambda kv: -kv[1]["boxes_3d"]):
        sz = np.asarray(c["size"], float).reshape(-1, 3)
        classes[name] = {"layer": c["layer"], "boxes_3d": c["boxes_3d"], "instances": len(c["instances"]),
                         "boxes_2d": c["boxes_2d"],
                         "size_median_m": np.median(sz, 0).tolist() if len(sz) else None,
                         "distance_m": _summary(c["distance"]), "visible_fraction": _summary(c["visible"]),
                         "lidar_visible_share": _summary(c["lidar_share"]),
                         "_size": sz, "_distance": c["distance"], "_visible": c["visible"], "_share": c["lidar_share"]}
    st = {"dataset": str(ds.root), "frames": len(ds), "labelled_frames": labelled, "classes": classes,
          "pixels_per_layer": dict(sorted(pixels.items())), "returns_per_layer": dict(sorted(points.items()))}
    png = None
    if plot:
        out = Path(out) if out is not None else ds.root / "stats"
        atomic_write_json(out / "stats.json", _public(st))
        png = _plot(st, lt, out / "stats.png", ds.root.name)
    return _public(st), png


def _empty(layer: int) -> dict:
    return {"layer": int(layer), "boxes_3d": 0, "boxes_2d": 0, "instances": set(), "size": [], "distance": [],
            "visible": [], "lidar_share": []}


def _summary(v) -> dict | None:
    if not len(v):
        return None
    a = np.asarray(v, float)
    return {"n": int(a.size), "min": float(a.min()), "median": float(np.median(a)), "max": float(a.max()),
            "mean": float(a.mean())}


def _public(st: dict) -> dict:
    return {**st, "classes": {k: {kk: vv for kk, vv in v.items() if not kk.startswith("_")}
                              for k, v in st["classes"].items()}}


def print_stats(st: dict) -> None:
    print(f"{st['dataset']}: {st['frames']} frames ({st['labelled_frames']} labelled), {len(st['classes'])} classes")
    print(f"{'class':14s} {'3D boxes':>8s} {'inst':>5s} {'2D boxes':>8s} {'median l x w x h (m)':>22s} "
          f"{'dist med (m)':>12s} {'vis2D med':>9s} {'lidar med':>9s}")
    for name, c in st["classes"].items():
        sz = "x".join(f"{v:.2f}" for v in c["size_median_m"]) if c["size_median_m"] else "-"
        med = (lambda s: f"{s['median']:.2f}" if s else "-")
        print(f"{name:14s} {c['boxes_3d']:8d} {c['instances']:5d} {c['boxes_2d']:8d} {sz:>22s} "
              f"{med(c['distance_m']):>12s} {med(c['visible_fraction']):>9s} {med(c['lidar_visible_share']):>9s}")


def _plot(st: dict, lt, path: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_save_figure

    cls = st["classes"]
    names = list(cls)
    col = {n: np.asarray(lt[cls[n]["layer"]].color if cls[n]["layer"] in lt else (128, 128, 128)) / 255 for n in names}
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), dpi=90)
    a = ax[0][0]
    a.bar(range(len(names)), [cls[n]["boxes_3d"] for n in names], color=[col[n] for n in names], edgecolor="k")
    a.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    a.set_ylabel("3D boxes (instance x frame)")
    a.set_title("class histogram")
    a = ax[0][1]
    for n in names:
        s = cls[n]["_size"]
        if len(s):
            a.scatter(s[:, 0], s[:, 2], s=12, color=col[n], edgecolors="k", linewidths=0.3, label=n)
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("box length (m)")
    a.set_ylabel("box height (m)")
    a.set_title("box sizes")
    a = ax[1][0]
    data = [cls[n]["_distance"] for n in names if len(cls[n]["_distance"])]
    if data:
        a.hist(data, bins=20, stacked=True, color=[col[n] for n in names if len(cls[n]["_distance"])],
               label=[n for n in names if len(cls[n]["_distance"])])
    a.set_xlabel("distance from the rig (m)")
    a.set_ylabel("boxes")
    a.set_title("distances")
    a = ax[1][1]
    vis = [v for n in names for v in cls[n]["_visible"]]
    sh = [v for n in names for v in cls[n]["_share"]]
    bins = np.linspace(0, 1, 21)
    if vis:
        a.hist(vis, bins=bins, alpha=0.6, label=f"camera visible fraction ({len(vis)})")
    if sh:
        a.hist(sh, bins=bins, alpha=0.6, label=f"LiDAR visible share ({len(sh)})")
    a.set_xlabel("visible share")
    a.set_title("visibility")
    a.legend(fontsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=col[n]) for n in names]
    fig.legend(handles, names, loc="center right", fontsize=8, title="layers")
    fig.suptitle(f"{title}: {st['frames']} frames", fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.88, 0.96))
    atomic_save_figure(path, fig)
    plt.close(fig)
    return path
