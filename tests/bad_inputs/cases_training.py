"""Bad-input rows (issue 14) for the training configs (placerec, segmentation): NaN/inf or wrongly
typed hyperparameters, duplicate keys, and devices this machine does not have."""
from __future__ import annotations

from pathlib import Path

from bad_inputs._case import BadCase
from bad_inputs.cases_config import files
from bad_inputs.cases_output import _record, both, fake_dataset, garbage_checkpoint


def traversals(name: str = "ds", sequences=("train", "gallery", "q1")):
    """A placerec-looking dataset index (no frame files): one frame per traversal of ``sequences``."""
    import json
    recs = [json.dumps({**_record(k), "sequence": s}) for k, s in enumerate(sequences)]
    return fake_dataset(name, lines=recs, frames=len(recs))


def placerec(key: str, cfg: str, fragment: str, *extra: str) -> BadCase:
    return BadCase(f"train-placerec-{key}", "training",
                   ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", *extra),
                   fragment, files(c_yaml=cfg))


SEG_DATA = "data: {sim: simdir}\n"


def seg(key: str, cfg: str, fragment: str, *extra: str) -> BadCase:
    return BadCase(f"train-seg-{key}", "training",
                   ("seg", "train", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", "--quiet", *extra),
                   fragment, files(c_yaml=cfg if cfg.startswith("data:") else SEG_DATA + cfg))


def init_file(name: str = "init.pt", *, tiny_width: int = 2, config: dict | None = None, state: bool = True):
    """A setup saving a tiny placerec network (``tiny_width``) as ``name``, with ``config`` as its
    run config (default: the tiny model's); ``state=False``: a torch file of another kind."""
    def setup(tmp: Path) -> None:
        import torch

        from placerec.config import config_from_dict
        from placerec.model import build_model

        cfg = config_from_dict({"model": {"backbone": "tiny", "tiny_width": tiny_width}})
        obj = {"model": build_model(cfg.model, 1).state_dict(), "config": config or cfg.to_dict()} if state \
            else {"weights": [1, 2, 3]}
        torch.save(obj, tmp / name)
    return setup


INIT_CFG = "model: {backbone: tiny, tiny_width: 4}\ntrain: {init: init.pt}\n"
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
    # session 9: where a scenario run's next-iteration set-up runs (sim.generation.setup_fork)
    BadCase("generate-setup-worker-unknown", "config", ("generate", "--scene", "yard", "--scenario", "dr-town",
            "--frames", "1", "--out", "{tmp}/o"), "SIMGEN_SETUP_WORKER: expected process or thread, got 'fork'",
            env={"SIMGEN_SETUP_WORKER": "fork"}),
    BadCase("generate-embree-packets-unknown", "config", ("generate", "--scene", "yard", "--frames", "1", "--out",
            "{tmp}/o"), "SIMGEN_EMBREE_PACKETS: expected on, off, 1 or 0, got 'yes please'",
            env={"SIMGEN_EMBREE_PACKETS": "yes please"}),
    BadCase("generate-placerec-embree-packets-unknown", "config", ("generate-placerec", "--scene", "yard", "--frames",
            "1", "--out", "{tmp}/o"), "SIMGEN_EMBREE_PACKETS: expected on, off, 1 or 0, got 'true'",
            env={"SIMGEN_EMBREE_PACKETS": "true"}),
    # session 8: checked after the dataset folder (an incomplete dataset.json) was made
    BadCase("generate-encode-workers-hex", "config", ("generate", "--scene", "yard", "--frames", "1", "--out", "{tmp}/o"),
            "SIMGEN_ENCODE_WORKERS: expected a positive integer, got '0x10'", env={"SIMGEN_ENCODE_WORKERS": "0x10"}),
    BadCase("generate-placerec-encode-workers-zero", "config",
            ("generate-placerec", "--scene", "yard", "--frames", "1", "--out", "{tmp}/o"),
            "SIMGEN_ENCODE_WORKERS: expected a positive integer, got '0'", env={"SIMGEN_ENCODE_WORKERS": "0"}),
    # session 8: capture seeds are 32-bit words: 2**32 gave seed 0's poses (other noise), -1 those of 2**32 - 1
    BadCase("generate-seed-negative", "silent", ("generate", "--scene", "yard", "--frames", "1", "--seed", "-1",
                                                 "--out", "{tmp}/o"),
            "--seed: expected an integer in 0..4294967295 (32-bit), got -1"),
    BadCase("generate-placerec-seed-2-32", "silent", ("generate-placerec", "--scene", "yard", "--frames", "1",
                                                      "--seed", "4294967296", "--out", "{tmp}/o"),
            "--seed: expected an integer in 0..4294967295 (32-bit), got 4294967296"),
    # every --...seed flag of every command, checked before any work (scene seeds wrapped too)
    BadCase("scene-show-seed-negative", "silent", ("scene", "show", "town", "--seed", "-1"),
            "--seed: expected an integer in 0..4294967295 (32-bit), got -1"),
    BadCase("lidar-seed-2-32", "silent", ("lidar", "--scene", "yard", "--seed", "4294967296", "--out", "{tmp}/o"),
            "--seed: expected an integer in 0..4294967295 (32-bit), got 4294967296"),
    BadCase("scenario-show-seed-huge", "silent", ("scenario", "show", "dr-town", "--seed", "99999999999999999999"),
            "--seed: expected an integer in 0..4294967295 (32-bit), got 99999999999999999999"),
    BadCase("generate-scene-seed-negative", "silent", ("generate", "--scene", "yard", "--frames", "1",
                                                       "--scene-seed", "-1", "--out", "{tmp}/o"),
            "--scene-seed: expected an integer in 0..4294967295 (32-bit), got -1"),
    seg("seed-huge", "seed: 18446744073709551616\n", "c.yaml: seed: expected an integer in 0..2**63-1"),
    seg("lr-nan", "train: {lr: .nan}\n", "c.yaml: train.lr: expected a finite number, got .nan"),
    seg("dropout-inf", "model: {dropout: .inf}\n", "c.yaml: model.dropout: expected a finite number, got .inf"),
    seg("size-string", "data: {sim: simdir, size: big}\n", "c.yaml: data.size: expected"),
    # session 10: a streamed sim alone said "train.batch: batch 8 is larger than the training set (0 items)"
    seg("stream-without-real", "data: {sim: {stream: dr-town, mode: random, share: 1.0}}\n",
        "c.yaml: data.real: missing: a streamed sim (data.sim.stream) is mixed into the real training images"),
    seg("device-unknown", "{}\n", "--device: expected auto or a device of this machine (cpu", "--device", "gpu0"),
    seg("device-in-config", "train: {device: npu}\n", "c.yaml: train.device: expected auto or a device of this machine"),
    # session 8: refused up front instead of after a run (or a sweep's first cell) was trained
    BadCase("train-placerec-gallery-unknown", "training",
            ("placerec", "train", "--data", "{tmp}/ds", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", "--quiet"),
            "c.yaml: data.gallery: expected a sequence of {tmp}/ds (train, gallery, q1) or null (train without "
            "evaluation), got 'galery'", both(traversals(), files(c_yaml="data: {gallery: galery}\n"))),
    BadCase("train-placerec-train-unknown", "training",
            ("placerec", "train", "--data", "{tmp}/ds", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", "--quiet"),
            "c.yaml: data.train[0]: expected a sequence of {tmp}/ds (train, gallery, q1), got 'trian'",
            both(traversals(), files(c_yaml="data: {train: [trian]}\n"))),
    BadCase("train-placerec-query-unknown", "training",
            ("placerec", "train", "--data", "{tmp}/ds", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o", "--quiet"),
            "c.yaml: data.queries[1]: expected a sequence of {tmp}/ds (train, gallery, q1), got 'q2'",
            both(traversals(), files(c_yaml="data: {queries: [q1, q2]}\n"))),
    placerec("margin-huge", "loss: {margin: 1.0e+300}\n", "c.yaml: loss.margin: expected a number in [0, 4] "
             "(descriptor distances are in [0, 2], squared in [0, 4]), got 1e+300"),
    BadCase("placerec-sweep-mix-sim-is-real", "training",
            ("placerec", "sweep-mix", "--real", "{tmp}/ds", "--sim", "{tmp}/ds", "--seeds", "1", "--out", "{tmp}/o",
             "--quiet"), "--sim: expected a dataset other than --real (or --sim-sequences naming traversals it "
            "neither trains on nor evaluates on), got {tmp}/ds, the --real dataset itself: train would be real and sim "
            "training frames at once", traversals()),
    # session 9: accepted before (the real training traversal drawn again as sim)
    BadCase("placerec-sweep-mix-sim-sequences-are-real-training", "training",
            ("placerec", "sweep-mix", "--real", "{tmp}/ds", "--sim", "{tmp}/ds", "--sim-sequences", "train", "--seeds",
             "1", "--out", "{tmp}/o", "--quiet"), "--sim-sequences: expected traversals other than the real training "
            "ones (data.train of --real; their frames would be both real and sim), got train", traversals()),
    BadCase("placerec-sweep-mix-sim-sequence-unknown", "training",
            ("placerec", "sweep-mix", "--real", "{tmp}/ds", "--sim", "{tmp}/sim", "--sim-sequences", "sim_b",
             "--seeds", "1", "--out", "{tmp}/o", "--quiet"),
            "--sim-sequences: expected a sequence of {tmp}/sim (sim_a), got 'sim_b'",
            both(traversals(), traversals("sim", ("sim_a",)))),
    # session 8: train.init (sim pretraining, then real fine-tuning), checked before the run folder is made
    placerec("init-missing", INIT_CFG, "c.yaml: train.init: expected a placerec model.pt or checkpoint file, got "
             "'{tmp}/init.pt' (no such file)"),
    BadCase("train-placerec-init-damaged", "training",
            ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o"),
            "{tmp}/model.pt: train.init: expected a placerec model.pt or checkpoint, got a damaged or truncated file",
            both(garbage_checkpoint, files(c_yaml="model: {backbone: tiny}\ntrain: {init: model.pt}\n"))),
    BadCase("train-placerec-init-not-placerec", "training",
            ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o"),
            "{tmp}/init.pt: train.init: expected a placerec model.pt or checkpoint (a dict with the network's tensors "
            "under 'model'), got another file", both(init_file(state=False), files(c_yaml=INIT_CFG))),
    BadCase("train-placerec-init-shape", "training",
            ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o"),
            "{tmp}/init.pt: model.backbone.net.features.0.weight: expected shape (4, 1, 3, 3) (this config's model), "
            "got (2, 1, 3, 3)", both(init_file(), files(c_yaml=INIT_CFG))),
    BadCase("train-placerec-init-backbone", "training",
            ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o"),
            "{tmp}/init.pt: config.model.backbone: expected 'tiny' (model.backbone of {tmp}/c.yaml), got 'resnet18'",
            both(init_file(config={"model": {"backbone": "resnet18"}}), files(c_yaml=INIT_CFG))),
    BadCase("train-placerec-init-sha256", "training",
            ("placerec", "train", "--data", "{tmp}/d", "--config", "{tmp}/c.yaml", "--out", "{tmp}/o"),
            "c.yaml: train.init_sha256: expected the sha256 of {tmp}/init.pt (", both(init_file(tiny_width=4), files(
                c_yaml=INIT_CFG.replace("init.pt}", "init.pt, init_sha256: " + "ab" * 32 + "}")))),
    placerec("init-sha256-no-init", "train: {init_sha256: abc}\n", "c.yaml: train.init_sha256: expected 64 lowercase "
             "hex digits (the sha256 of train.init) with train.init set, or null, got 'abc'"),
]
