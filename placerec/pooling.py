"""Global pooling heads: plain functions (:func:`gem`, :func:`avg`, :func:`mac`) and modules
(:class:`GeM`, :class:`Average`, :class:`Max`, :class:`NetVLAD`), as in cnnimageretrieval.

GeM (thesis eq. 3.1, Radenović et al.): ``f_k = (mean_{x in X_k} x^{p_k})^(1/p_k)`` per channel
k of the (B, K, H, W) feature map; p = 1 is average pooling, p -> inf max pooling. The pooled
vector is L2-normalised by the model (:mod:`placerec.model`), not here.

NetVLAD (eq. 3.3, Arandjelović et al.): soft-assignment ``a_k(x) = softmax_k(w_k^T x + b_k)``,
``V(j, k) = sum_i a_k(x_i) (x_i(j) - c_k(j))``, intra-normalised per cluster, flattened and
L2-normalised. :meth:`NetVLAD.init_from_features` sets the centres by k-means (faiss) on local
descriptors of training images and ``w_k = 2 alpha c_k``, ``b_k = -alpha ||c_k||^2`` (the
paper's initialisation, alpha from the ratio of the two nearest centre distances).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["gem", "avg", "mac", "GeM", "Average", "Max", "NetVLAD", "create_pool", "POOLS"]


def gem(x: torch.Tensor, p: torch.Tensor | float = 3.0, eps: float = 1e-6) -> torch.Tensor:
    """Generalised mean over the spatial axes of (B, C, H, W) -> (B, C). ``p`` a scalar or (C,)."""
    if not torch.is_tensor(p):
        p = torch.tensor(float(p), dtype=x.dtype, device=x.device)
    p = p.to(x.dtype).reshape(1, -1, 1, 1) if p.numel() > 1 else p.to(x.dtype).reshape(())
    m = x.clamp(min=eps).pow(p).mean(dim=(-2, -1), keepdim=True)
    return m.pow(1.0 / p).flatten(1)


def avg(x: torch.Tensor) -> torch.Tensor:
    return x.mean(dim=(-2, -1))


def mac(x: torch.Tensor) -> torch.Tensor:
    """Maximum activation of convolutions (global max pooling)."""
    return x.amax(dim=(-2, -1))


class GeM(nn.Module):
    """GeM pooling; ``p`` learnable (default) or fixed, one p shared or one per channel."""

    def __init__(self, channels: int, p: float = 3.0, learnable: bool = True, per_channel: bool = False,
                 eps: float = 1e-6):
        super().__init__()
        init = torch.full((channels if per_channel else 1,), float(p))
        self.p = nn.Parameter(init) if learnable else nn.Buffer(init)
        self.eps = eps
        self.out_dim = channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return gem(x, self.p, self.eps)

    def extra_repr(self) -> str:
        p = self.p.detach()
        return f"p={p.item():.4f}" if p.numel() == 1 else f"p=per-channel({p.numel()}), mean {p.mean():.4f}"


class Average(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.out_dim = channels

    def forward(self, x):
        return avg(x)


class Max(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.out_dim = channels

    def forward(self, x):
        return mac(x)


class NetVLAD(nn.Module):
    """NetVLAD layer with ``clusters`` centres over ``channels``-dim local features."""

    def __init__(self, channels: int, clusters: int = 64, alpha: float = 100.0, normalize_input: bool = True,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.clusters, self.channels, self.alpha = int(clusters), int(channels), float(alpha)
        self.normalize_input = normalize_input
        self.conv = nn.Conv2d(channels, clusters, kernel_size=1, bias=True)
        self.centroids = nn.Parameter(torch.rand(clusters, channels, generator=generator))
        self.out_dim = self.clusters * self.channels

    @torch.no_grad()
    def init_from_features(self, local: np.ndarray | torch.Tensor, seed: int = 0, niter: int = 25) -> None:
        """k-means (faiss, seeded) on (N, channels) local descriptors; sets centres, w and b."""
        import faiss

        x = np.ascontiguousarray(local.detach().cpu().numpy() if torch.is_tensor(local) else local, np.float32)
        if self.normalize_input:
            x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        if len(x) < self.clusters:
            raise ValueError(f"NetVLAD k-means needs >= {self.clusters} local descriptors, got {len(x)}")
        km = faiss.Kmeans(x.shape[1], self.clusters, niter=niter, seed=int(seed), verbose=False)
        km.train(x)
        c = km.centroids.astype(np.float32)
        # alpha from the paper's code: -log(0.01) / mean(d1 - d2) of the two nearest centres
        d = ((x[:, None, :] - c[None]) ** 2).sum(-1) if len(x) * len(c) < 5e7 else None
        if d is not None:
            s = np.sort(d, axis=1)
            gap = float(np.mean(s[:, 1] - s[:, 0]))
            if gap > 0:
                self.alpha = float(-math.log(0.01) / gap)
        ct = torch.from_numpy(c)
        self.centroids.copy_(ct)
        self.conv.weight.copy_((2.0 * self.alpha * ct).unsqueeze(-1).unsqueeze(-1))
        self.conv.bias.copy_(-self.alpha * ct.pow(2).sum(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C = x.shape[:2]
        if self.normalize_input:
            x = F.normalize(x, p=2, dim=1)
        a = F.softmax(self.conv(x).flatten(2), dim=1)          # (B, K, HW)
        xf = x.flatten(2)                                       # (B, C, HW)
        # V(k, j) = sum_i a_k(x_i) x_i(j) - c_k(j) sum_i a_k(x_i)
        v = torch.einsum("bki,bci->bkc", a, xf) - self.centroids.unsqueeze(0) * a.sum(-1, keepdim=True)
        v = F.normalize(v, p=2, dim=2)                          # intra-normalisation
        return v.reshape(B, -1)


POOLS = ("gem", "avg", "max", "netvlad")


def create_pool(name: str, channels: int, *, p: float = 3.0, learnable: bool = True, per_channel: bool = False,
                clusters: int = 64) -> nn.Module:
    if name == "gem":
        return GeM(channels, p=p, learnable=learnable, per_channel=per_channel)
    if name == "avg":
        return Average(channels)
    if name == "max":
        return Max(channels)
    if name == "netvlad":
        return NetVLAD(channels, clusters)
    raise ValueError(f"unknown pooling {name!r} (expected one of: {', '.join(POOLS)})")
