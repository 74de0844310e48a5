"""Index tuples from *metric pose distances* (not class labels), and hard-negative mining.

In a batch with positions ``x`` (B, 3): ``pos[i, j] = |x_i - x_j| <= pos_threshold`` (i != j),
``neg[i, j] = |x_i - x_j| > neg_threshold``. With domain ids (sim:real mixing, :mod:`placerec.mix`)
both masks are restricted to pairs of the *same* domain: a real and a simulated frame are in
different worlds, so their pose distance says nothing, and a cross-domain pair is neither a
positive nor a negative (no loss term pairs a real with a sim frame). ``cross_domain_negatives``
makes every cross-domain pair a negative instead (the rule before issue 15). That is harmful when
the domains share a layout (the sim town is the real town's road network, or a digital twin):
the loss then learns a real-vs-sim direction, pushes a real frame away from the sim frame of the
same place, and changed-condition real queries collapse onto a few gallery frames (the demo's
recall@1 at 5 m fell from 0.78 to 0.08 at a sim share of 0.5). From these masks:

- :func:`all_pairs` -> pytorch-metric-learning pair tuples ``(a1, p, a2, n)`` (ordered pairs);
- :func:`all_triplets` -> ``(a, p, n)`` for every anchor/positive/negative combination;
- :func:`batch_hard_triplets` -> Hermans et al.'s batch-hard triplets: per anchor its farthest
  positive and nearest negative in the current embedding (by the loss's distance: that of the
  L2-normalised embeddings, :mod:`placerec.losses`).

:class:`HardNegativeCache` holds descriptors of every training frame, refreshed every K steps,
and returns each anchor's nearest negatives (beyond ``neg_threshold`` in pose) in feature space:
the offline hard-negative mining of cnnimageretrieval / the thesis' section 4.1 batch recipe.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["pose_masks", "all_pairs", "all_triplets", "batch_hard_triplets", "HardNegativeCache"]


def pose_masks(positions: torch.Tensor, pos_threshold: float, neg_threshold: float | None = None,
               domains: torch.Tensor | None = None, cross_domain_negatives: bool = False):
    """(pos, neg) boolean (B, B) masks from (B, D) positions (metres).

    ``domains`` (B,) integer ids (e.g. 0 real, 1 sim): positions of different domains are in
    different worlds, so a cross-domain pair is never a positive and, by default, never a
    negative either (it enters no loss term). ``cross_domain_negatives=True``: every
    cross-domain pair is a negative (harmful when the domains share a layout: module docstring)."""
    neg_threshold = pos_threshold if neg_threshold is None else neg_threshold
    x = torch.as_tensor(positions, dtype=torch.float64)
    d = torch.cdist(x, x)
    eye = torch.eye(len(x), dtype=torch.bool, device=x.device)
    pos, neg = (d <= pos_threshold) & ~eye, d > neg_threshold
    if domains is not None:
        dm = torch.as_tensor(domains).reshape(-1)
        if len(dm) != len(x):
            raise ValueError(f"{len(dm)} domain ids for {len(x)} positions")
        same = dm[:, None] == dm[None, :]
        pos = pos & same
        neg = neg | ~same if cross_domain_negatives else neg & same
    return pos, neg


def all_pairs(pos: torch.Tensor, neg: torch.Tensor):
    a1, p = torch.nonzero(pos, as_tuple=True)
    a2, n = torch.nonzero(neg, as_tuple=True)
    return a1, p, a2, n


def all_triplets(pos: torch.Tensor, neg: torch.Tensor):
    m = pos.unsqueeze(2) & neg.unsqueeze(1)      # (a, p, n)
    a, p, n = torch.nonzero(m, as_tuple=True)
    return a, p, n


def batch_hard_triplets(emb: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, distance=None):
    """Per anchor with a positive and a negative: argmax_p D(a, p), argmin_n D(a, n). ``distance``:
    a pytorch-metric-learning distance (the loss's, so mining and loss agree: it normalises the
    embeddings); None: the Euclidean distance of ``emb`` as given."""
    with torch.no_grad():
        d = torch.cdist(emb.float(), emb.float()) if distance is None else distance(emb.float())
        pos = pos.to(d.device)
        neg = neg.to(d.device)
        ok = pos.any(1) & neg.any(1)
        hp = torch.where(pos, d, torch.full_like(d, -np.inf)).argmax(1)
        hn = torch.where(neg, d, torch.full_like(d, np.inf)).argmin(1)
        a = torch.nonzero(ok, as_tuple=True)[0]
    return a, hp[a], hn[a]


class HardNegativeCache:
    """Descriptors of all N training frames for offline hard-negative mining.

    ``nonneg[i]``: frames within ``neg_threshold`` of frame i (never negatives; a cKDTree ball query).
    ``refresh(embed_fn, step)`` recomputes descriptors when ``step`` is a multiple of ``every``.
    """

    def __init__(self, positions: np.ndarray, neg_threshold: float, every: int = 100):
        from scipy.spatial import cKDTree

        self.positions = np.asarray(positions, np.float64)
        self.nonneg = [np.asarray(v, np.int64) for v in
                       cKDTree(self.positions).query_ball_point(self.positions, r=neg_threshold)]
        self.every = int(every)
        self.desc: np.ndarray | None = None
        self.refreshed_at: int | None = None

    def due(self, step: int) -> bool:
        return self.desc is None or step % self.every == 0 and self.refreshed_at != step

    def refresh(self, desc: np.ndarray, step: int) -> None:
        self.desc = np.ascontiguousarray(desc, np.float32)
        self.refreshed_at = step

    def hard_negatives(self, anchors, m: int, domains: np.ndarray | None = None) -> np.ndarray:
        """(len(anchors), m) indices of each anchor's m nearest negatives in feature space.

        ``domains`` (N,) ids of all frames: only frames of the anchor's own domain are picked
        (positions of two domains are in different worlds; module docstring)."""
        a = np.asarray(anchors, np.int64)
        D = torch.cdist(torch.from_numpy(self.desc[a]), torch.from_numpy(self.desc)).numpy()
        for r, i in enumerate(a):
            D[r, self.nonneg[i]] = np.inf
        if domains is not None:
            dm = np.asarray(domains)
            D[dm[a][:, None] != dm[None, :]] = np.inf
        idx = np.argsort(D, axis=1, kind="stable")[:, :m]
        return idx

    def state_dict(self) -> dict:
        return {"desc": self.desc, "refreshed_at": self.refreshed_at}

    def load_state_dict(self, s: dict) -> None:
        self.desc, self.refreshed_at = s["desc"], s["refreshed_at"]
