"""LiDAR place recognition on panoramas (the reference thesis' sections 2.5, 3, 4; Publications II-III).

Modules: :mod:`~placerec.data` (panoramas + poses, positives, P x K batches),
:mod:`~placerec.backbones`, :mod:`~placerec.pooling` (GeM, NetVLAD), :mod:`~placerec.model`
(network, learned whitening, PCA), :mod:`~placerec.losses` / :mod:`~placerec.mining`,
:mod:`~placerec.augment`, :mod:`~placerec.evaluate` (recall@N, loop closure, figures),
:mod:`~placerec.train`, :mod:`~placerec.config`, :mod:`~placerec.cli`. Heavy imports (torch) happen
inside these modules, not here; nothing imports :mod:`sim.backends`.
"""
