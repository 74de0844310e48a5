"""train.init (issue 15: sim pretraining, then real fine-tuning): another run's weights loaded
exactly (BN buffers too, whitening not), optimizer / step / sampler fresh, the file's sha256 in the
run's config, one-line refusals before the run folder exists, resume never re-reads the file."""
from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest
import torch

from sim.errors import ConfigError

CFG = {"data": {"train": ["train"], "gallery": "gallery"},
       "model": {"backbone": "tiny", "tiny_width": 2, "pool": "gem"},
       "loss": {"name": "triplet", "margin": 0.3},
       "batch": {"P": 4, "K": 2},
       "augment": {"roll": True},
       "train": {"epochs": 2, "steps_per_epoch": 3, "lr": 3e-3, "seed": 0, "eval_every": 0},
       "eval": {"recall_n": [1]}}


def _set(seq: str, n: int, rng, noise: float):
    """Panoramas of a straight route (2 m spacing): a place's look is a fixed random pattern."""
    from placerec.data import from_arrays

    base = np.random.default_rng(7).uniform(2, 40, (n, 16, 48))
    r = np.clip(base + rng.normal(0, noise, base.shape), 0.5, 50).astype(np.float32)
    pos = np.stack([np.arange(n) * 2.0, np.zeros(n), np.zeros(n)], 1)
    return from_arrays(r, pos, max_range=50.0, sequences=[seq] * n)


@pytest.fixture(scope="module")
def sets():
    rng = np.random.default_rng(0)
    return _set("train", 16, rng, 1.0), _set("gallery", 16, rng, 1.0), {"q1": _set("q1", 16, rng, 2.0)}


def _cfg(**train):
    from placerec.config import config_from_dict

    d = {**CFG, "train": {**CFG["train"], **train}}
    return config_from_dict(d)


def _train(cfg, out, sets, **kw):
    from placerec.train import train

    return train(None, cfg, out, device="cpu", progress=False, sets=sets, **kw)


@pytest.fixture(scope="module")
def source(sets, tmp_path_factory):
    """A finished 'pretraining' run (seed 5): its model.pt and checkpoint_last.pt."""
    out = tmp_path_factory.mktemp("src") / "run"
    _train(_cfg(seed=5), out, sets)
    return out


def _tensors(sd):
    return {k: v.detach().clone() for k, v in sd.items() if torch.is_tensor(v) and not k.startswith("whiten.")}


@pytest.mark.parametrize("name", ["model.pt", "checkpoint_last.pt"])
def test_init_loaded_exactly_before_step_one(sets, source, tmp_path, monkeypatch, name):
    import sim.ddp

    init = source / name
    want = torch.load(init, map_location="cpu", weights_only=False)["model"]
    seen = {}
    real_wrap = sim.ddp.wrap_model

    def spy(model, ctx, dev):  # called once, after init and before the first optimizer step
        seen.update(_tensors(model.state_dict()))
        return real_wrap(model, ctx, dev)

    monkeypatch.setattr(sim.ddp, "wrap_model", spy)
    s = _train(_cfg(seed=1, init=str(init)), tmp_path / "ft", sets)
    bn = [k for k in seen if k.endswith("running_mean") or k.endswith("running_var")]
    assert bn and set(seen) == set(_tensors(want))
    for k, v in seen.items():
        assert torch.equal(v, want[k]), k  # every tensor, batch-norm buffers included
    # the seed-1 random init differs from the source (so the equality above is not a coincidence)
    from placerec.model import build_model

    rnd = _tensors(build_model(_cfg(seed=1).model, 1, seed=1).state_dict())
    assert not torch.equal(rnd["backbone.net.features.0.weight"], want["backbone.net.features.0.weight"])
    # fresh optimizer / step / sampler: this run's own history only; the weights moved
    ck = torch.load(tmp_path / "ft" / "checkpoint_last.pt", map_location="cpu", weights_only=False)
    assert ck["step"] == 6 and [r["epoch"] for r in ck["history"]] == [1, 2]
    assert len(ck["optimizer"]["state"]) == len(list(s["model"].parameters()))
    assert not torch.equal(s["model"].state_dict()["backbone.net.features.0.weight"],
                           want["backbone.net.features.0.weight"])
    sha = hashlib.sha256(init.read_bytes()).hexdigest()
    for f in ("model.pt", "checkpoint_last.pt"):
        c = torch.load(tmp_path / "ft" / f, map_location="cpu", weights_only=False)["config"]["train"]
        assert c["init"] == str(init) and c["init_sha256"] == sha, f


def test_log_names_the_init_file_not_a_random_initialisation(sets, source, tmp_path, caplog):
    """Under train.init the log said "backbone tiny: random initialisation" (every backbone logs
    that line from create_backbone): now only the init file's line; a run without init keeps it."""
    import logging

    with caplog.at_level(logging.INFO, logger="placerec"):
        _train(_cfg(seed=1, init=str(source / "model.pt"), epochs=1, steps_per_epoch=1), tmp_path / "ft", sets)
        assert logging.getLogger("placerec").level == logging.INFO  # held back only while the model was built
    lines = [r.getMessage() for r in caplog.records]
    assert not any("random init" in line for line in lines), lines
    assert any(line.startswith(f"model initialised from the train.init file {source / 'model.pt'} (") for line in lines)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="placerec"):
        _train(_cfg(seed=1, epochs=1, steps_per_epoch=1), tmp_path / "scratch", sets)
    assert "backbone tiny: random initialisation" in caplog.text and "train.init" not in caplog.text


def test_fine_tuned_model_loads_and_old_configs_unchanged(sets, source, tmp_path):
    from placerec.config import config_from_dict
    from placerec.train import load_model

    _train(_cfg(seed=2, epochs=1, init=str(source / "model.pt")), tmp_path / "ft", sets)
    shutil.move(str(source / "model.pt"), str(tmp_path / "moved.pt"))  # the init file gone: model.pt still loads
    try:
        m, cfg = load_model(tmp_path / "ft" / "model.pt")
        assert cfg.train.init_sha256 is not None and m is not None
    finally:
        shutil.move(str(tmp_path / "moved.pt"), str(source / "model.pt"))
    assert "init" not in config_from_dict(CFG).to_dict()["train"]  # unset: the config bytes as before


def test_resume_equals_uninterrupted_and_never_rereads_init(sets, source, tmp_path):
    init = tmp_path / "init.pt"
    shutil.copy(source / "model.pt", init)
    cfg = _cfg(seed=3, epochs=3, init=str(init))
    _train(cfg, tmp_path / "full", sets)
    part = _train(cfg, tmp_path / "res", sets, stop_after_epoch=1)
    assert part["stopped"] == 1
    # the init file replaced by other weights (the finished run's own model): a resume must not read it
    shutil.copy(tmp_path / "full" / "model.pt", init)
    _train(cfg, tmp_path / "res", sets)
    # model.pt: every tensor's bytes and the config equal; the history too but for its wall-clock seconds
    a, b = (torch.load(tmp_path / r / "model.pt", map_location="cpu", weights_only=False) for r in ("full", "res"))
    assert a["config"] == b["config"] and a["config"]["train"]["init_sha256"] == hashlib.sha256(
        (source / "model.pt").read_bytes()).hexdigest()  # the sha256 of the file the run started from
    assert list(a["model"]) == list(b["model"])
    for k, v in a["model"].items():
        if torch.is_tensor(v):
            assert v.numpy().tobytes() == b["model"][k].numpy().tobytes(), k
    strip = lambda h: [{k: v for k, v in r.items() if k != "seconds"} for r in h]  # noqa: E731
    assert strip(a["history"]) == strip(b["history"])
    import csv

    def rows(run):  # log.csv without the wall-clock column
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(open(run / "log.csv"))]
    assert rows(tmp_path / "full") == rows(tmp_path / "res") and len(rows(tmp_path / "res")) == 3
    # a fresh run from the replaced file would differ (the file matters when it is read)
    _train(cfg, tmp_path / "other", sets)
    c = torch.load(tmp_path / "other" / "model.pt", map_location="cpu", weights_only=False)
    w = "backbone.net.features.0.weight"
    assert not torch.equal(c["model"][w], a["model"][w]) and c["config"] != a["config"]


def test_refusals_leave_no_run_folder(sets, source, tmp_path):
    from placerec.init_weights import validate_init

    good = str(source / "model.pt")
    bad = tmp_path / "trunc.pt"
    bad.write_bytes((source / "model.pt").read_bytes()[:200])
    wrong = _cfg(init=good)
    wrong.model.tiny_width = 3
    cases = [
        (_cfg(init=str(tmp_path / "none.pt")), "train.init: expected a placerec model.pt or checkpoint file, got"),
        (_cfg(init=str(bad)), f"{bad}: train.init: expected a placerec model.pt or checkpoint, got a damaged"),
        (wrong, f"{good}: model.backbone.net.features.0.weight: expected shape (3, 1, 3, 3) (this config's model), "
                "got (2, 1, 3, 3)"),
        (_cfg(init=good, init_sha256="ab" * 32), f"train.init_sha256: expected the sha256 of {good}"),
    ]
    for k, (cfg, msg) in enumerate(cases):
        with pytest.raises(ConfigError) as e:
            _train(cfg, tmp_path / f"o{k}", sets)
        assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)
        assert not (tmp_path / f"o{k}").exists()
        with pytest.raises(ConfigError, match=msg.split(": ", 1)[1][:30]):
            validate_init(cfg, 1)
    # an extra tensor in the file (e.g. a NetVLAD run's centres for a GeM config) is named too
    ck = torch.load(good, map_location="cpu", weights_only=False)
    ck["model"]["pool.centroids"] = torch.zeros(4, 16)
    torch.save(ck, tmp_path / "extra.pt")
    with pytest.raises(ConfigError, match=r"extra.pt: model.pool.centroids: expected no such tensor"):
        validate_init(_cfg(init=str(tmp_path / "extra.pt")), 1)
    # the sha256 pin that matches is accepted
    sha = hashlib.sha256((source / "model.pt").read_bytes()).hexdigest()
    assert validate_init(_cfg(init=good, init_sha256=sha), 1).sha256 == sha


def test_mixed_run_validates_before_its_folder(sets, source, tmp_path):
    from placerec.mix import MixPools, train_mixed
    from sim.io.mixing import MixSpec

    tr, gal, qs = sets
    pools = MixPools(tr, tr, gal, qs, str(tmp_path / "real"), str(tmp_path / "sim"))
    with pytest.raises(ConfigError, match="no such file"):
        train_mixed(pools, _cfg(init=str(tmp_path / "none.pt")), MixSpec(real=16, sim_share=0.0), 0,
                    tmp_path / "cell", progress=False)
    assert not (tmp_path / "cell").exists()


def test_mixed_run_reads_the_init_file_once(sets, source, tmp_path, monkeypatch):
    import placerec.init_weights as IW
    from placerec.mix import MixPools, train_mixed
    from sim.io.mixing import MixSpec

    reads = []
    real = IW.read_init
    monkeypatch.setattr(IW, "read_init", lambda cfg: reads.append(cfg.train.init) or real(cfg))
    tr, gal, qs = sets
    pools = MixPools(tr, tr, gal, qs, str(tmp_path / "real"), str(tmp_path / "sim"))
    init = str(source / "model.pt")
    train_mixed(pools, _cfg(init=init), MixSpec(real=16, sim_share=0.0), 0, tmp_path / "cell", progress=False)
    assert reads == [init]  # checked before the folder, then handed to train(): not read again
    ck = torch.load(tmp_path / "cell" / "model.pt", weights_only=False)
    assert ck["config"]["train"]["init_sha256"] == hashlib.sha256((source / "model.pt").read_bytes()).hexdigest()
