"""One line per field of the segmentation run config (:mod:`segmentation.train`): meaning and
unit, for ``simgen seg train --print-config``."""
from __future__ import annotations

DOCS: dict[str, str] = {
    "data.real": "real dataset: a path or {path, kind: ade20k|cityscapes|folder|simgen, classes, ignore, ...}",
    "data.sim": "simgen dataset folder (or a source mapping like data.real); null: no sim pool",
    "data.test": "a separate real test source (null: held out from data.real)",
    "data.test_count": "real test images held out from data.real (null: none)",
    "data.target": "target class names (one: binary target / not-target)",
    "data.size": "training size [height, width] in pixels (images are squashed to it)",
    "data.val_count": "a fixed real-only validation split of this many images (null: a share of the training mix)",
    "mix.real": "real training images",
    "mix.sim": "sim training images",
    "mix.sim_share": "sim share of the training total (0..1), instead of mix.sim",
    "mix.sim_per_real": "sim images per real image, instead of mix.sim",
    "mix.total": "a fixed training total (sim replaces real as its share grows)",
    "mix.val_fraction": "share of the mix held out for validation (0..1)",
    "model.encoder": "DeepLabV3+ encoder: resnet50, mobilenet_v2 or another smp encoder name",
    "model.weights": "local encoder weights file (nothing is downloaded; null: from scratch)",
    "model.init": "local file with the whole model's initial weights: a run's checkpoint.pt or a state dict "
                  "of the whole DeepLabV3+ (same encoder and classes; null: random init / model.weights)",
    "model.dropout": "dropout of the ASPP projection (smp's DeepLabV3+ default 0.5)",
    "train.steps": "optimizer steps (null: from train.epochs)",
    "train.epochs": "epochs over the training mix (null: from train.steps)",
    "train.batch": "images per batch",
    "train.lr": "learning rate at step 0",
    "train.weight_decay": "weight decay",
    "train.lr_power": "poly schedule (DeepLab): lr * (1 - step / steps) ** power",
    "train.optimizer": "adamw | sgd (momentum 0.9, the DeepLab papers' choice)",
    "train.eval_every": "steps between validations (0: at the end only)",
    "train.checkpoint_every": "steps between checkpoints (a killed run resumes from the last)",
    "train.log_every": "steps between log lines",
    "train.precise_bn": "batches to recompute BN statistics with the final weights (0: off)",
    "train.flip": "random horizontal flips",
    "train.amp": "bf16 autocast on CUDA (ignored on CPU)",
    "train.workers": "DataLoader worker processes",
    "train.device": "auto | cpu | cuda | cuda:N",
    "train.tensorboard": "also write TensorBoard event files",
    "train.eval_test": "score the test split at the end (false while tuning on validation)",
    "seed": "selection and initialisation seed",
}


def default_config_yaml() -> str:
    """The full default config as YAML, a comment per field (``seg train --print-config``)."""
    from dataclasses import MISSING, asdict, fields

    from sim.config_doc import commented_yaml
    from sim.io.mixing import MixSpec

    from .config import DataConfig, ModelConfig, TrainConfig

    # MixSpec has no valid default (the counts are the experiment): its fields at their defaults
    mix = {f.name: (None if f.default is MISSING else f.default) for f in fields(MixSpec) if f.name != "source"}
    values = {"data": asdict(DataConfig()), "mix": mix, "model": asdict(ModelConfig()),
              "train": asdict(TrainConfig()), "seed": 0}
    return commented_yaml(values, DOCS, header="simgen seg train: the default config (--config FILE overrides "
                          "any field; mix needs real and sim counts, or sim_share / sim_per_real)")
