"""Metric-learning losses via pytorch-metric-learning, fed index tuples from pose distances.

Each :class:`PlaceRecLoss` keeps distance, tuple miner and loss separate: ``loss(emb, positions)``
builds the pose masks (:func:`placerec.mining.pose_masks`), mines tuples, and calls the PML loss
with ``indices_tuple`` (no labels). Reduction: the mean over tuples (PML ``MeanReducer``). With
domain ids (sim:real mixing) no tuple pairs frames of two domains, unless
``cross_domain_negatives`` (config ``loss.cross_domain_negatives``; harmful when the domains share
a layout, see :mod:`placerec.mining`).

Distance: ``D(a, b) = |a/|a| - b/|b||``, the Euclidean distance between the L2-normalised
embeddings (pytorch-metric-learning's ``LpDistance`` normalises by default; ``power=2`` for the
triplet loss's ``D^2``), so ``D`` lies in [0, 2] and the margins are in that unit. The model's
descriptors are unit vectors already (:meth:`placerec.model.PlaceRecNet.forward_head`), so for
them this is the plain Euclidean distance, as in the thesis and cnnimageretrieval (L2-normalised
descriptors); embeddings of another norm are normalised, not used raw. Batch-hard mining picks
the hardest positive / negative by the same distance.

- ``contrastive`` (thesis eq. 3.4, cnnimageretrieval): ``1/2 D^2`` for matching pairs,
  ``1/2 max(0, tau - D)^2`` for non-matching pairs; the mean of each, summed.
- ``triplet`` (eq. 3.5): ``[D^2(a, p) - D^2(a, n) + alpha]_+`` over all in-batch triplets.
- ``hermans``: batch-hard soft-margin triplet ``log(1 + exp(D(a, p*) - D(a, n*)))`` (Hermans et
  al.), hardest positive/negative per anchor.
- ``hermans_lg``: the generalised lifted structure loss of eq. 3.6 / Publication II eq. 2,
  ``[log sum_p e^{D(a,p)} + log sum_n e^{alpha - D(a,n)}]_+`` per anchor.
- ``lifted`` (eq. 3.7, Oh Song et al.): ``J_ij = log(sum_{(i,k) in N} e^{alpha - D_ik} +
  sum_{(j,l) in N} e^{alpha - D_jl}) + D_ij``, ``1/(2|P|) sum_P max(0, J_ij)^2``.
"""
from __future__ import annotations

import torch
from pytorch_metric_learning import distances, losses, reducers

from .mining import all_pairs, all_triplets, batch_hard_triplets, pose_masks

__all__ = ["LOSSES", "PlaceRecLoss", "make_loss", "SquaredContrastiveLoss"]

LOSSES = ("contrastive", "triplet", "hermans", "hermans_lg", "lifted")


class SquaredContrastiveLoss(losses.ContrastiveLoss):
    """cnnimageretrieval's contrastive loss: halves of squared distance / squared hinge."""

    def pos_calc(self, pos_pair_dist, margin):
        return 0.5 * torch.relu(self.distance.margin(pos_pair_dist, margin)) ** 2

    def neg_calc(self, neg_pair_dist, margin):
        return 0.5 * torch.relu(self.distance.margin(margin, neg_pair_dist)) ** 2


class PlaceRecLoss:
    def __init__(self, name: str, margin: float, pos_threshold: float, neg_threshold: float | None = None,
                 cross_domain_negatives: bool = False):
        if name not in LOSSES:
            raise ValueError(f"unknown loss {name!r} (expected one of: {', '.join(LOSSES)})")
        self.name = name
        self.margin = float(margin)
        self.pos_threshold = float(pos_threshold)
        self.neg_threshold = float(pos_threshold if neg_threshold is None else neg_threshold)
        self.cross_domain_negatives = bool(cross_domain_negatives)
        mean = reducers.MeanReducer()
        if name == "contrastive":
            self.distance = distances.LpDistance(p=2, power=1)
            self.loss = SquaredContrastiveLoss(pos_margin=0.0, neg_margin=margin, distance=self.distance, reducer=mean)
            self.miner = "all_pairs"
        elif name == "triplet":
            self.distance = distances.LpDistance(p=2, power=2)
            self.loss = losses.TripletMarginLoss(margin=margin, distance=self.distance, reducer=mean)
            self.miner = "all_triplets"
        elif name == "hermans":
            self.distance = distances.LpDistance(p=2, power=1)
            self.loss = losses.TripletMarginLoss(margin=0.0, smooth_loss=True, distance=self.distance, reducer=mean)
            self.miner = "batch_hard"
        elif name == "hermans_lg":
            self.distance = distances.LpDistance(p=2, power=1)
            self.loss = losses.GeneralizedLiftedStructureLoss(neg_margin=margin, pos_margin=0.0,
                                                              distance=self.distance, reducer=mean)
            self.miner = "all_pairs"
        else:
            self.distance = distances.LpDistance(p=2, power=1)
            self.loss = losses.LiftedStructureLoss(neg_margin=margin, pos_margin=0.0, distance=self.distance,
                                                   reducer=mean)
            self.miner = "all_pairs"

    def tuples(self, emb: torch.Tensor, positions: torch.Tensor, domains: torch.Tensor | None = None):
        pos, neg = pose_masks(positions, self.pos_threshold, self.neg_threshold, domains,
                              cross_domain_negatives=self.cross_domain_negatives)
        pos, neg = pos.to(emb.device), neg.to(emb.device)
        if self.miner == "all_pairs":
            return all_pairs(pos, neg)
        if self.miner == "all_triplets":
            return all_triplets(pos, neg)
        return batch_hard_triplets(emb, pos, neg, distance=self.distance)

    def __call__(self, emb: torch.Tensor, positions: torch.Tensor, domains: torch.Tensor | None = None) -> torch.Tensor:
        """Loss of (B, D) embeddings with (B, 3) positions; ``domains`` (B,) ids keep positives
        and negatives within one domain (:func:`~placerec.mining.pose_masks`)."""
        t = self.tuples(emb, positions, domains)
        if len(t[0]) == 0:
            return emb.sum() * 0.0
        if self.name == "hermans_lg":  # mat-based: anchors with both kinds of pairs only
            a1, _, a2, _ = t
            has = torch.zeros(len(emb), dtype=torch.bool, device=emb.device)
            has[a1] = True
            keep = torch.zeros_like(has)
            keep[a2] = True
            ok = has & keep
            m1, m2 = ok[t[0]], ok[t[2]]
            t = (t[0][m1], t[1][m1], t[2][m2], t[3][m2])
        return self.loss(emb.float(), indices_tuple=t)


def make_loss(cfg_loss, pos_threshold: float, neg_threshold: float | None = None) -> PlaceRecLoss:
    return PlaceRecLoss(cfg_loss.name, cfg_loss.margin, pos_threshold, neg_threshold,
                        cross_domain_negatives=getattr(cfg_loss, "cross_domain_negatives", False))
