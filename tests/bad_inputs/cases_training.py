"""Bad-input rows (issue 14) for the training configs (placerec, segmentation): NaN/inf or wrongly
typed hyperparameters, duplicate keys, and devices this machine does not have."""
from __future__ import annotations

from bad_inputs._case import BadCase
from bad_inputs.cases_config import files


def placerec(key: str, cfg: str, fragment: str, *extra: str) -> BadCase:
    return BadCase(f"train-placerec-{key}", "training",
                   ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", *extra),
                   fragment, files(c_yaml=cfg))


SEG_DATA = "data: {sim: simdir}\n"


def seg(key: str, cfg: str, fragment: str, *extra: str) -> BadCase:
    return BadCase(f"train-seg-{key}", "training",
                   ("seg", "train", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", "--quiet", *extra),
                   fragment, files(c_yaml=cfg if cfg.startswith("data:") else SEG_DATA + cfg))


CASES = [
    placerec("lr-nan", "train: {lr: .nan}\n", "c.yaml: train.lr: expected a finite number, got .nan"),
    placerec("lr-string", "train: {lr: 1e-4}\n", "c.yaml: train.lr: expected a finite number, got '1e-4' (a string: YAML"),
    placerec("weight-decay-inf", "train: {weight_decay: .inf}\n", "c.yaml: train.weight_decay: expected a finite number, got .inf"),
    placerec("margin-nan", "loss: {margin: .nan}\n", "c.yaml: loss.margin: expected a finite number, got .nan"),
    placerec("gem-p-inf", "model: {gem_p: -.inf}\n", "c.yaml: model.gem_p: expected a finite number, got -.inf"),
    placerec("threshold-nan", "data: {pos_threshold_m: .nan}\n", "c.yaml: data.pos_threshold_m: expected a finite number"),
    placerec("eval-threshold-negative", "eval: {thresholds_m: [5, -1]}\n", "c.yaml: eval.thresholds_m[1]: expected a distance > 0 m"),
    placerec("batch-p-string", "batch: {P: eight}\n", "c.yaml: batch.P: expected an integer, got 'eight'"),
    placerec("duplicate-key", "train: {lr: 0.001}\ntrain: {epochs: 2}\n", "c.yaml: train: expected each key once"),
    placerec("device-unknown", "{}\n", "--device: expected auto or a device of this machine (cpu", "--device", "tpu"),
    placerec("device-cuda-missing", "{}\n", "--device: expected auto or a device of this machine", "--device", "cuda:7"),
    # session 7: bounds that used to load and then crash or hang training, and the new options
    placerec("lr-huge", "train: {lr: 1.0e+300}\n", "c.yaml: train.lr: expected a number in (0, 1000], got"),
    placerec("tiny-width-huge", "model: {tiny_width: 1000000}\n", "c.yaml: model.tiny_width: expected an integer in 1..256"),
    placerec("height-huge", "data: {height: 1000000000000}\n", "c.yaml: data.height: expected an integer in 1..16384"),
    placerec("seed-negative", "train: {seed: -1}\n", "c.yaml: train.seed: expected an integer in 0..2**63-1, got -1"),
    placerec("bn-stats-unknown", "train: {bn_stats: sim}\n",
             "c.yaml: train.bn_stats: expected one of all, real, real-unlabeled, got 'sim'"),
    placerec("epochs-zero", "{}\n", "--epochs: expected an integer >= 1, got 0", "--epochs", "0"),
    BadCase("placerec-eval-n-zero", "training", ("placerec", "eval", "--checkpoint", "{tmp}/m.pt", "--gallery", "{tmp}/d",
            "--query", "{tmp}/d", "--n", "0"), "--n: expected comma-separated integers >= 1, got '0'"),
    BadCase("placerec-eval-loop-radius-nan", "training", ("placerec", "eval", "--checkpoint", "{tmp}/m.pt", "--gallery",
            "{tmp}/d", "--query", "{tmp}/d", "--loop-radius", "nan"), "--loop-radius: expected a distance > 0 m, got nan"),
    BadCase("seg-adapt-bn-no-run", "training", ("seg", "adapt-bn", "--run", "{tmp}/none", "--images", "{tmp}/imgs",
            "--out", "{tmp}/o"), "--run: expected a finished seg train run folder"),
    BadCase("generate-setup-mode-unknown", "config", ("generate", "--scene", "town", "--frames", "1", "--out", "{tmp}/o"),
            "SIMGEN_SETUP: expected auto, serial or concurrent, got 'fast'", env={"SIMGEN_SETUP": "fast"}),
    seg("seed-huge", "seed: 18446744073709551616\n", "c.yaml: seed: expected an integer in 0..2**63-1"),
    seg("lr-nan", "train: {lr: .nan}\n", "c.yaml: train.lr: expected a finite number, got .nan"),
    seg("dropout-inf", "model: {dropout: .inf}\n", "c.yaml: model.dropout: expected a finite number, got .inf"),
    seg("size-string", "data: {sim: simdir, size: big}\n", "c.yaml: data.size: expected"),
    seg("device-unknown", "{}\n", "--device: expected auto or a device of this machine (cpu", "--device", "gpu0"),
    seg("device-in-config", "train: {device: npu}\n", "c.yaml: train.device: expected auto or a device of this machine"),
]
