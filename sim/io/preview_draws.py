"""``draws.png``: histograms of a randomized dataset's drawn parameters (issue 15).

Reads the ``draws`` of every frame record (``frames.jsonl``, written by :mod:`sim.randomize`):
one panel per (randomizer, parameter) with a number or a name per draw; a draw shared by the
frames of an iteration or a traversal counts once (distinct draws of that randomizer). Per-object
summaries (``report``) and constant parameters are left out.
"""
from __future__ import annotations

import json
from pathlib import Path

__all__ = ["preview_draws", "collect_draws"]


def _scope_key(rec: dict, scope: str, fpi: int, placerec: bool):
    if scope == "frame":
        return rec.get("frame")
    if scope == "iteration":
        return 0 if placerec else int(rec.get("frame", 0)) // max(1, fpi)
    if scope == "traversal":
        return rec.get("sequence") if placerec else 0
    return 0


def collect_draws(records: list[dict], scenario: dict | None = None, mode: str | None = None) -> dict[str, list]:
    """``"randomizer.parameter"`` -> the values of its distinct draws (numbers or names). With the
    dataset's ``config.scenario`` a draw is one per scope index (frame, iteration, traversal);
    without it, identical draw records count once. Parameters that never vary are left out."""
    scopes = {k: v.get("scope", "frame") for k, v in ((scenario or {}).get("randomizers") or {}).items()}
    fpi = int((scenario or {}).get("frames_per_iteration") or 1)
    seen: dict[str, set] = {}
    out: dict[str, list] = {}
    for r in records:
        for label, vals in (r.get("draws") or {}).items():
            if label in scopes:
                key = json.dumps(_scope_key(r, scopes[label], fpi, mode == "placerec"))
            else:
                key = json.dumps(vals, sort_keys=True)
            if key in seen.setdefault(label, set()):
                continue
            seen[label].add(key)
            for k, v in vals.items():
                if k in ("report", "per_object") or isinstance(v, (dict, list)) or v is None:
                    continue
                out.setdefault(f"{label}.{k}", []).append(v)
    return {k: v for k, v in out.items() if len({json.dumps(x) for x in v}) > 1}


def preview_draws(root: str | Path, out: str | Path | None = None) -> Path | None:
    """Write ``draws.png`` into ``out`` (default ``DIR/preview``); None if the dataset has no draws."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .atomic import atomic_save_figure

    root = Path(root)
    recs = [json.loads(l) for l in (root / "frames.jsonl").read_text().splitlines() if l.strip()]
    info = json.loads((root / "dataset.json").read_text())
    data = collect_draws(recs, (info.get("config") or {}).get("scenario"), info.get("mode"))
    if not data:
        return None
    keys = sorted(data)
    cols = 4
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), squeeze=False, dpi=90)
    for ax, k in zip(axes.ravel(), keys):
        v = data[k]
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            ax.hist(np.asarray(v, float), bins=min(20, max(5, len(v) // 3)), color="tab:blue", alpha=0.8)
        else:
            names, counts = np.unique([str(x) for x in v], return_counts=True)
            ax.bar(range(len(names)), counts, color="tab:orange")
            ax.set_xticks(range(len(names)), names, rotation=30, fontsize=7, ha="right")
        ax.set_title(f"{k} (n={len(v)})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    fig.suptitle(f"{root.name}: drawn parameters ({len(recs)} frames)", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.08, top=1 - 0.9 / fig.get_figheight(), hspace=0.75, wspace=0.3)
    path = (Path(out) if out is not None else root / "preview") / "draws.png"
    atomic_save_figure(path, fig)
    plt.close(fig)
    return path
