"""Evaluation: recall@N at test distance thresholds (thesis section 4.6), loop-closure detection
(Publication II), figures and exported embeddings.

recall@N (eqs. 4.1-4.3): the gallery sorted by feature distance per query; ``match = 1`` if the
k-th gallery frame is within tau metres of the query (eq. 4.1); ``topN = 1`` if any of the first N
match (eq. 4.2); ``recall@N`` = the mean of topN over the queries (eq. 4.3). Search: faiss
``IndexFlatL2`` (exact) or, with ``approximate``, ``IndexHNSWFlat``.

Loop closure: each query's top-1 feature distance is its detection score (smaller = more
confident). A query is a true loop (``in_loop``) when the gallery (earlier frames) holds a frame
within ``loop_radius`` m that is at least ``min_gap_s`` older; a detection at threshold t is every
query with top-1 distance <= t; it is a true positive if the query is a true loop and its top-1
gallery frame lies within ``loop_radius``. Sweeping t gives precision = TP / detections and
recall = TP / true loops; AP is sum_k (R_k - R_{k-1}) P_k over the sorted scores, F1max the best
2PR / (P + R). :func:`route_split` gives Publication II's split of one route: training and gallery
overlapping, an unused buffer, then the query part.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sim.io.atomic import atomic_save_figure, atomic_save_npy, atomic_write_bytes

__all__ = ["embed", "search", "recall_at_n", "recall_table", "loop_zones", "loop_closure_metrics",
           "route_split", "plot_distance_along_route", "plot_pr", "plot_top5_map", "evaluate_sets"]


@torch.no_grad()
def embed(model, pset, batch_size: int = 32, device="cpu", progress: bool = False, amp: bool = False) -> np.ndarray:
    """(N, D) float32 L2-normalised descriptors of a :class:`~placerec.data.PanoramaSet`."""
    was = model.training
    model.eval()
    out = []
    rng = range(0, len(pset), batch_size)
    if progress:
        from tqdm import tqdm
        rng = tqdm(rng, desc="embedding", unit="batch", leave=False)
    dev = torch.device(device)
    for s in rng:
        x = pset.batch(np.arange(s, min(s + batch_size, len(pset))), dev)
        with torch.autocast(dev.type, enabled=amp and dev.type == "cuda"):
            out.append(model(x).float().cpu())
    model.train(was)
    return torch.cat(out).numpy().astype(np.float32)


def search(gallery: np.ndarray, query: np.ndarray, k: int, approximate: bool = False, hnsw_m: int = 32):
    """(distances (Q, k) Euclidean, indices (Q, k)) of each query's k nearest gallery descriptors."""
    import faiss

    g = np.ascontiguousarray(gallery, np.float32)
    q = np.ascontiguousarray(query, np.float32)
    k = min(int(k), len(g))
    if approximate:
        index = faiss.IndexHNSWFlat(g.shape[1], hnsw_m)
    else:
        index = faiss.IndexFlatL2(g.shape[1])
    index.add(g)
    D, I = index.search(q, k)
    return np.sqrt(np.maximum(D, 0)), I


def recall_at_n(I: np.ndarray, query_pos: np.ndarray, gallery_pos: np.ndarray, ns: Sequence[int],
                thresholds: Sequence[float]) -> np.ndarray:
    """(len(thresholds), len(ns)) recall@N (eqs. 4.1-4.3) from ranked gallery indices I (Q, >= max N)."""
    q = np.asarray(query_pos, np.float64)[:, None, :]
    d = np.linalg.norm(np.asarray(gallery_pos, np.float64)[I] - q, axis=-1)   # (Q, k)
    out = np.zeros((len(thresholds), len(ns)))
    for a, tau in enumerate(thresholds):
        match = d <= tau                                   # eq. 4.1
        first = np.where(match.any(1), match.argmax(1), np.iinfo(np.int64).max)
        for b, n in enumerate(ns):
            out[a, b] = np.mean(first < n)                 # eqs. 4.2, 4.3
    return out


def _fmt_thr(t: float, indoor: bool) -> str:
    return f"{t * 100:g}cm" if indoor or t < 1 else f"{t:g}m"


def recall_table(rows: Sequence[tuple[str, str, Sequence[float]]], thresholds: Sequence[float], n: int = 1) -> str:
    """Table I layout: per query a header line, then one line per method of recall@n per threshold.
    rows: (query label, method, values per threshold)."""
    indoor = max(thresholds) <= 1.0
    head = ["Method"] + [f"Rec@{n}-{_fmt_thr(t, indoor)}" for t in thresholds]
    wm = max([len(head[0])] + [len(m) for _, m, _ in rows])
    lines = ["  ".join([head[0].ljust(wm)] + [h.rjust(11) for h in head[1:]])]
    last = None
    for q, m, vals in rows:
        if q != last:
            lines.append(f"{q}")
            last = q
        lines.append("  ".join([m.ljust(wm)] + [f"{v:11.3f}" for v in vals]))
    return "\n".join(lines)


def loop_zones(query_pos, query_t, gallery_pos, gallery_t, radius: float, min_gap_s: float | None = None) -> np.ndarray:
    """(Q,) True where the gallery has a frame within ``radius`` m taken >= ``min_gap_s`` earlier
    (``min_gap_s`` None: any gallery frame counts, e.g. a separate earlier traversal)."""
    from scipy.spatial import cKDTree

    qp = np.asarray(query_pos, np.float64)
    gt = np.asarray(gallery_t, np.float64)
    near = cKDTree(np.asarray(gallery_pos, np.float64)).query_ball_point(qp, r=radius)
    qt = np.asarray(query_t, np.float64)
    if min_gap_s is None:
        return np.array([bool(len(v)) for v in near])
    return np.array([bool(len(v)) and bool(np.any(gt[np.asarray(v, int)] <= qt[i] - min_gap_s))
                     for i, v in enumerate(near)])


def loop_closure_metrics(top1_dist: np.ndarray, top1_correct: np.ndarray, in_loop: np.ndarray) -> dict:
    """Threshold sweep over the top-1 feature distances -> precision/recall, AP, F1max."""
    s = np.asarray(top1_dist, np.float64)
    tp_q = np.asarray(top1_correct, bool) & np.asarray(in_loop, bool)
    n_pos = int(np.count_nonzero(in_loop))
    order = np.argsort(s, kind="stable")
    tp = np.cumsum(tp_q[order])
    det = np.arange(1, len(s) + 1)
    prec = tp / det
    rec = tp / max(n_pos, 1)
    # ties: keep the last index of each distinct score
    last = np.r_[np.diff(s[order]) != 0, True]
    prec, rec, thr = prec[last], rec[last], s[order][last]
    ap = float(np.sum(np.diff(np.r_[0.0, rec]) * prec)) if n_pos else 0.0
    f1 = np.where(prec + rec > 0, 2 * prec * rec / np.maximum(prec + rec, 1e-12), 0.0)
    k = int(np.argmax(f1)) if len(f1) else 0
    return {"thresholds": thr, "precision": prec, "recall": rec, "ap": ap, "f1max": float(f1[k]) if len(f1) else 0.0,
            "f1max_threshold": float(thr[k]) if len(thr) else float("nan"), "loops": n_pos}


def route_split(n: int, gallery_frac: float = 0.7, buffer_frac: float = 0.03, train_frac: float = 0.6) -> dict:
    """Publication II's split of one route of n frames: gallery = the first ``gallery_frac``,
    training = its first ``train_frac`` (overlapping), then an unused buffer, then the query."""
    g = int(round(n * gallery_frac))
    b = int(round(n * buffer_frac))
    t = int(round(n * train_frac))
    if not 0 < t <= g < g + b < n:
        raise ValueError(f"cannot split {n} frames as gallery {gallery_frac}, buffer {buffer_frac}, train {train_frac}")
    return {"train": np.arange(t), "gallery": np.arange(g), "buffer": np.arange(g, g + b), "query": np.arange(g + b, n)}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_distance_along_route(path, top1_dist, in_loop, route_m=None, title="") -> Path:
    """Publication II Fig. 4: top-1 feature distance per query along the route, loop zones green."""
    plt = _plt()
    x = np.arange(len(top1_dist)) if route_m is None else np.asarray(route_m)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    loop = np.asarray(in_loop, bool)
    if loop.any():
        ax.fill_between(x, 0, 1, where=loop, color="tab:green", alpha=0.25, transform=ax.get_xaxis_transform(),
                        step="mid", label="loop zone (ground truth)")
    ax.plot(x, top1_dist, "-", color="k", lw=1, label="top-1 feature distance")
    ax.set_xlabel("query index" if route_m is None else "distance along route (m)")
    ax.set_ylabel("Euclidean feature distance")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.set_dpi(120)
    atomic_save_figure(path, fig)
    plt.close(fig)
    return Path(path)


def plot_pr(path, m: dict, title="") -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.plot(m["recall"], m["precision"], "-")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{title} AP {m['ap']:.3f}, F1max {m['f1max']:.3f}")
    fig.tight_layout()
    fig.set_dpi(120)
    atomic_save_figure(path, fig)
    plt.close(fig)
    return Path(path)


def plot_top5_map(path, gallery_pos, query_pos, D, I, queries: Sequence[int], title="") -> Path:
    """Fig. 1.1/2.1: per chosen query its position (green) and top-5 matches (red, feature distances)."""
    plt = _plt()
    n = len(queries)
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 4), squeeze=False)
    g = np.asarray(gallery_pos)
    for ax, q in zip(axes[0], queries):
        ax.plot(g[:, 0], g[:, 1], ".", color="0.75", ms=2)
        top = I[q, :5]
        ax.scatter(g[top, 0], g[top, 1], c="r", s=25, zorder=3)
        for r, k in enumerate(top):
            ax.annotate(f"{r + 1}: {D[q, r]:.2f}", g[k, :2], fontsize=7, color="r")
        ax.scatter([query_pos[q][0]], [query_pos[q][1]], c="g", s=60, marker="*", zorder=4)
        ax.set_aspect("equal")
        ax.set_title(f"query {q}", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    fig.set_dpi(110)
    atomic_save_figure(path, fig)
    plt.close(fig)
    return Path(path)


def evaluate_sets(model, gallery, queries: dict, *, ns=(1, 5, 10), thresholds=(25, 10, 5, 2), batch_size=32,
                  device="cpu", approximate=False, out: str | Path | None = None, loop_radius: float | None = None,
                  min_gap_s: float | None = None, figures: bool = True, progress: bool = False, label: str = "model") -> dict:
    """recall@N per query set; with ``out``: embeddings (.npy), recall CSV, top-5 map and loop figures."""
    g = embed(model, gallery, batch_size, device, progress)
    res = {"thresholds": list(thresholds), "ns": list(ns), "queries": {}}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_save_npy(out / "gallery_embeddings.npy", g)
        atomic_save_npy(out / "gallery_positions.npy", gallery.positions)
    for name, qs in queries.items():
        q = embed(model, qs, batch_size, device, progress)
        D, I = search(g, q, max(max(ns), 5), approximate)
        r = recall_at_n(I, qs.positions, gallery.positions, ns, thresholds)
        entry = {"recall": r, "top1_distance": D[:, 0], "top1_index": I[:, 0]}
        rad = loop_radius if loop_radius is not None else min(thresholds)
        in_loop = loop_zones(qs.positions, qs.timestamps, gallery.positions, gallery.timestamps, rad, min_gap_s)
        correct = np.linalg.norm(gallery.positions[I[:, 0]] - qs.positions, axis=1) <= rad
        entry["loop"] = loop_closure_metrics(D[:, 0], correct, in_loop)
        res["queries"][name] = entry
        if out is not None:
            atomic_save_npy(out / f"{name}_embeddings.npy", q)
            atomic_save_npy(out / f"{name}_positions.npy", qs.positions)
            if figures:
                pick = np.linspace(0, len(qs) - 1, min(3, len(qs))).round().astype(int)
                plot_top5_map(out / f"{name}_top5.png", gallery.positions, qs.positions, D, I, pick, f"{label}: {name}")
                seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(qs.positions, axis=0), axis=1))]
                plot_distance_along_route(out / f"{name}_top1_distance.png", D[:, 0], in_loop, seg, f"{label}: {name}")
                plot_pr(out / f"{name}_loop_pr.png", entry["loop"], name)
    if out is not None:
        text = "query,N," + ",".join(f"tau_{t:g}m" for t in thresholds) + "\n"
        for name, e in res["queries"].items():
            for b, n in enumerate(ns):
                text += f"{name},{n}," + ",".join(f"{e['recall'][a, b]:.4f}" for a in range(len(thresholds))) + "\n"
        atomic_write_bytes(out / "recall.csv", text.encode("utf-8"))
    return res
