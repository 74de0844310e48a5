"""One line per field of the place-recognition config (:mod:`placerec.config`): meaning and unit,
for ``simgen placerec train --print-config``."""
from __future__ import annotations

DOCS: dict[str, str] = {
    "data.sensor": "LiDAR sensor name in the dataset's rig (null: the first LiDAR)",
    "data.channels": "network input: depth | intensity | both (2 channels)",
    "data.bits": "8: the reference's 8-bit images; 32: float range / max_range",
    "data.height": "resize panoramas to this many rows (pixels; null: as stored; 2D scanners: rows to expand to)",
    "data.width": "resize panoramas to this many columns (pixels; null: as stored)",
    "data.environment": "outdoor: 5 m train / 25,10,5,2 m test thresholds; indoor: 1 m / 1,0.5,0.25,0.1 m",
    "data.train": "sequences (traversals) to train on",
    "data.gallery": "the gallery sequence (the map queries are matched against; null: train without evaluation)",
    "data.queries": "query sequences (empty: every other sequence)",
    "data.pos_threshold_m": "training positives: frames within this distance (m; null: the environment's default)",
    "data.neg_threshold_m": "training negatives: frames farther than this (m; null: = pos_threshold_m)",
    "model.backbone": "feature extractor: tiny, vgg16, resnet18, resnet50, mobilenet_v2, efficientnet_b0..b3, densenet121",
    "model.pool": "global pooling: gem | avg | max | netvlad",
    "model.gem_p": "GeM exponent p (1 = average, large = max pooling)",
    "model.gem_learnable": "learn p during training",
    "model.gem_per_channel": "one p per feature channel instead of one for all",
    "model.netvlad_clusters": "NetVLAD: number of cluster centres K (descriptor = K x channels)",
    "model.whitening": "descriptor whitening fitted after training: none | pca | learned",
    "model.whitening_dim": "whitened descriptor size (null: keep the size)",
    "model.weights": "local pretrained backbone weights file (nothing is downloaded; null: random init)",
    "model.tiny_width": "channels of the tiny backbone's first stage",
    "loss.name": "contrastive | triplet | hermans | hermans_lg | lifted",
    "loss.margin": "loss margin in [0, 4] (in descriptor distance, descriptors are L2-normalised)",
    "loss.cross_domain_negatives": "sim:real mixing: make every real-sim pair a negative (harmful when the domains share a layout)",
    "batch.P": "places per batch",
    "batch.K": "frames per place (batch size = P x K)",
    "batch.hard_negatives": "hard negatives added per batch, mined from a descriptor cache (0: off)",
    "batch.refresh_every": "steps between refreshes of the hard-negative descriptor cache",
    "augment.roll": "random horizontal roll of the panorama (yaw change)",
    "augment.flip180": "random 180 deg yaw flip",
    "augment.erase": "random erasing of a rectangle",
    "augment.crop": "random crop and resize back",
    "augment.hflip": "random horizontal mirror",
    "train.epochs": "training epochs",
    "train.steps_per_epoch": "optimizer steps per epoch",
    "train.lr": "learning rate",
    "train.weight_decay": "weight decay (the optimizer's weight_decay)",
    "train.seed": "seed of initialisation, batches and augmentation",
    "train.amp": "bf16 autocast on CUDA (ignored on CPU)",
    "train.eval_every": "epochs between evaluations on the queries (0: at the end only)",
    "train.batch_size_eval": "frames per batch when embedding for evaluation",
    "train.optimizer": "adam | sgd (momentum 0.9)",
    "train.bn_stats": "frames the final batch-norm statistics are recomputed on: all (the training set) | real "
                      "(a sim:real mix's real training frames only; refused for sim-only runs) | real-unlabeled "
                      "(a mix's real pool, images only, poses never used: AdaBN, sim-only runs too)",
    "train.init": "start from another placerec run's weights: a local model.pt or checkpoint_*.pt (relative to "
                  "the config; its batch-norm statistics too, optimizer / step / sampler fresh, whitening not taken; "
                  "resuming uses the run's own checkpoint; null: the backbone's init)",
    "train.init_sha256": "sha256 of the train.init file: recorded by the run in its config; given, the file must match",
    "eval.recall_n": "N of recall@N",
    "eval.thresholds_m": "test distances (m) a retrieved frame must be within (null: the environment's)",
    "eval.approximate": "approximate nearest neighbours (faiss HNSW) instead of exact search",
}


def default_config_yaml() -> str:
    """The full default config as YAML, a comment per field (``placerec train --print-config``)."""
    from sim.config_doc import commented_yaml

    from .config import Config

    d = Config().to_dict()
    d["train"].setdefault("bn_stats", Config().train.bn_stats)  # to_dict leaves the default out (old bytes)
    d["train"].setdefault("init", None)
    d["train"].setdefault("init_sha256", None)
    return commented_yaml(d, DOCS, header="simgen placerec train: the default config "
                          "(every section and field optional; --config FILE overrides any of them)")
