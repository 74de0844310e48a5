"""The place-recognition network: backbone -> global pooling -> L2 -> [whitening/PCA -> L2].

timm-style split: ``forward_features(x)`` is the backbone's (B, C, h, w) map, ``forward_head(f)``
pools, normalises and (if fitted) whitens it; ``forward(x) = forward_head(forward_features(x))``.

Learned whitening (:func:`learn_whitening`, Radenović et al.; Publication III eqs. 7-8):
``C_S = mean over matching pairs (f_i - f_j)(f_i - f_j)^T``, ``C_D`` the same over non-matching
pairs; ``P = C_S^(-1/2) eig(C_S^(-1/2) C_D C_S^(-1/2))`` (eigenvectors by decreasing eigenvalue,
the first ``dim`` kept), applied as ``P^T (f - mu)`` (mu the mean descriptor) then L2-normalised.
So the whitened matching-pair differences have identity covariance on the training pairs. PCA
(:func:`learn_pca`): ``P`` = the top-``dim`` principal axes of the descriptors.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .backbones import check_input_size, create_backbone
from .pooling import create_pool

__all__ = ["PlaceRecNet", "Whitening", "learn_whitening", "learn_pca", "build_model", "check_panoramas"]


class Whitening(nn.Module):
    """``y = P^T (x - mu)``; identity (pass-through) until fitted."""

    def __init__(self, dim_in: int):
        super().__init__()
        self.register_buffer("mu", torch.zeros(dim_in))
        self.register_buffer("P", torch.zeros(dim_in, 0))
        self.kind = "none"

    @property
    def fitted(self) -> bool:
        return self.P.shape[1] > 0

    @property
    def out_dim(self) -> int:
        return self.P.shape[1] if self.fitted else self.mu.numel()

    def set(self, mu: np.ndarray, P: np.ndarray, kind: str) -> "Whitening":
        self.mu = torch.as_tensor(np.asarray(mu), dtype=torch.float32).reshape(-1).to(self.mu.device)
        self.P = torch.as_tensor(np.asarray(P), dtype=torch.float32).to(self.mu.device)
        self.kind = kind
        return self

    def forward(self, x):
        if not self.fitted:
            return x
        return (x - self.mu.to(x.dtype)) @ self.P.to(x.dtype)

    # the kind is not a tensor: keep it in the state dict as extra state
    def get_extra_state(self):
        return {"kind": self.kind}

    def set_extra_state(self, state):
        self.kind = state.get("kind", "none")

    def _load_from_state_dict(self, state_dict, prefix, *args, **kw):
        for k in ("mu", "P"):  # buffers change shape when fitted
            if prefix + k in state_dict:
                setattr(self, k, torch.empty_like(state_dict[prefix + k]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kw)


def _inv_sqrt(C: np.ndarray, eps: float) -> np.ndarray:
    C = 0.5 * (C + C.T)
    if eps > 0:
        C = C + eps * np.trace(C) / len(C) * np.eye(len(C))
    w, V = np.linalg.eigh(C)
    if w.min() <= 0:
        raise ValueError("the matching-pair covariance is singular: use more pairs than descriptor dimensions "
                         "or a shrinkage eps > 0")
    return (V / np.sqrt(w)) @ V.T


def learn_whitening(desc: np.ndarray, pos_pairs: np.ndarray, neg_pairs: np.ndarray, dim: int | None = None,
                    eps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Radenović's learned whitening (eqs. 7-8) from (N, D) descriptors and (M, 2) index pairs.
    Returns (mu (D,), P (D, dim))."""
    X = np.asarray(desc, np.float64)
    pos = np.asarray(pos_pairs, int).reshape(-1, 2)
    neg = np.asarray(neg_pairs, int).reshape(-1, 2)
    mu = X.mean(axis=0)
    dS = X[pos[:, 0]] - X[pos[:, 1]]
    dD = X[neg[:, 0]] - X[neg[:, 1]]
    CS = dS.T @ dS / len(dS)
    CD = dD.T @ dD / len(dD)
    W = _inv_sqrt(CS, eps)
    M = W @ CD @ W
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    V = V[:, np.argsort(w)[::-1]]
    P = W @ V
    return mu, P[:, : (dim or P.shape[1])]


def learn_pca(desc: np.ndarray, dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(desc, np.float64)
    mu = X.mean(axis=0)
    C = np.cov((X - mu).T, bias=True)
    w, V = np.linalg.eigh(np.atleast_2d(C))
    V = V[:, np.argsort(w)[::-1]]
    return mu, V[:, : (dim or V.shape[1])]


class PlaceRecNet(nn.Module):
    def __init__(self, backbone: nn.Module, pool: nn.Module):
        super().__init__()
        self.backbone = backbone
        self.pool = pool
        self.whiten = Whitening(pool.out_dim)

    @property
    def out_dim(self) -> int:
        return self.whiten.out_dim

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        return self.backbone(x)

    def forward_head(self, f: torch.Tensor, whiten: bool = True) -> torch.Tensor:
        v = F.normalize(self.pool(f).float(), p=2, dim=1)
        if whiten and self.whiten.fitted:
            v = F.normalize(self.whiten(v), p=2, dim=1)
        return v

    def forward(self, x: torch.Tensor, whiten: bool = True) -> torch.Tensor:
        return self.forward_head(self.forward_features(x), whiten)


def build_model(cfg, in_chans: int, *, seed: int = 0, weights=None, source=None) -> PlaceRecNet:
    """A :class:`PlaceRecNet` from a :class:`~placerec.config.ModelConfig`; random init is seeded
    with ``seed`` inside a forked RNG (the global RNG state is left as it was)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        bb = create_backbone(cfg.backbone, in_chans, weights if weights is not None else cfg.weights,
                             width=cfg.tiny_width, source=source)
        g = torch.Generator().manual_seed(seed)
        if cfg.pool == "netvlad":
            from .pooling import NetVLAD
            pool = NetVLAD(bb.out_channels, cfg.netvlad_clusters, generator=g)
        else:
            pool = create_pool(cfg.pool, bb.out_channels, p=cfg.gem_p, learnable=cfg.gem_learnable,
                               per_channel=cfg.gem_per_channel)
    return PlaceRecNet(bb, pool)


def check_panoramas(cfg, shape, source=None) -> None:
    """Refuse panoramas of ``shape`` (..., C, H, W) that the backbone of ``cfg`` (a
    :class:`~placerec.config.Config`) cannot take (:func:`~placerec.backbones.check_input_size`),
    naming ``data.height`` / ``data.width`` of ``source`` (default ``cfg.source``)."""
    C, H, W = (int(n) for n in tuple(shape)[-3:])
    got = {}
    for f, v, unit in (("height", H, "rows"), ("width", W, "columns")):
        set_to = getattr(cfg.data, f)
        got[f] = set_to if set_to is not None else f"null (the panoramas' {v} {unit} as stored)"
    check_input_size(cfg.model.backbone, C, H, W, tiny_width=cfg.model.tiny_width,
                     source=cfg.source if source is None else source, got=got)
