"""``train.init``: start a placerec run from another run's weights (sim pretraining, then real
fine-tuning).

The file is a local ``model.pt`` or ``checkpoint_*.pt`` of a placerec run (nothing is ever
downloaded). Only the network's tensors are taken, batch-norm running statistics included; the
optimizer, step counter, sampler and augmentation RNG start fresh, and the descriptor whitening
(``whiten.*``) is not taken: it is fitted after training (``model.whitening``) or stays the
identity. The file is checked before any run folder is made: missing, damaged or not a placerec
run, another backbone, or a tensor whose name or shape this config's model lacks is one
:class:`~sim.errors.ConfigError` line naming the file and the first mismatching tensor. The
file's sha256 goes into the run's config (``train.init_sha256``, saved in every checkpoint and
``model.pt``); a sha256 given in the config pins the file. A resumed run continues from its own
checkpoint and never reads the init file again (:func:`placerec.train.train`).
"""
from __future__ import annotations

import hashlib
import io
import logging
from dataclasses import dataclass, replace
from pathlib import Path

from sim.errors import ConfigError

__all__ = ["InitWeights", "read_init", "check_init", "apply_init", "with_init_sha", "validate_init"]

log = logging.getLogger("placerec")
SKIP = ("whiten.",)  # not taken from the init file: fitted after training (or identity)


@dataclass
class InitWeights:
    """The tensors of an init file (CPU) and the file's identity."""

    path: str
    sha256: str
    state: dict          # name -> tensor, without the SKIP prefixes
    backbone: str | None  # the init run's model.backbone (None: its config did not say)


def _shape(t) -> str:
    return "(" + ", ".join(str(int(s)) for s in t.shape) + ")"


def read_init(cfg) -> InitWeights | None:
    """Read and hash ``cfg.train.init`` (None when unset); one line naming the file when it is
    missing, damaged, not a placerec run, or not the pinned ``train.init_sha256``."""
    import torch

    path = cfg.train.init
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ConfigError(cfg.source, "train.init", f"expected a placerec model.pt or checkpoint file, got "
                          f"{str(p)!r} (no such file)")
    data = p.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    pinned = cfg.train.init_sha256
    if pinned is not None and pinned != sha:
        raise ConfigError(cfg.source, "train.init_sha256", f"expected the sha256 of {p} ({sha}), got {pinned!r}")
    try:
        ck = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001  (truncated or damaged: torch raises several types)
        first = (str(e).strip().splitlines() or [""])[0][:160]
        raise ConfigError(str(p), "train.init", f"expected a placerec model.pt or checkpoint, got a damaged or "
                          f"truncated file ({type(e).__name__}: {first})") from None
    state = ck.get("model") if isinstance(ck, dict) else None
    if not isinstance(state, dict) or not all(torch.is_tensor(v) for k, v in state.items()
                                              if not k.endswith("_extra_state")):
        raise ConfigError(str(p), "train.init", "expected a placerec model.pt or checkpoint (a dict with the "
                          "network's tensors under 'model'), got another file")
    conf = ck.get("config") if isinstance(ck.get("config"), dict) else {}
    bb = (conf.get("model") or {}).get("backbone", "resnet50") if conf else None  # resnet50: the default
    keep = {k: v for k, v in state.items() if not k.startswith(SKIP)}
    return InitWeights(str(p), sha, keep, bb)


def check_init(init: InitWeights, model, cfg) -> None:
    """Refuse an init whose backbone or tensors (names, shapes) differ from ``model``'s (the
    network this config builds); names the file and the first mismatching tensor."""
    if init.backbone is not None and init.backbone != cfg.model.backbone:
        raise ConfigError(init.path, "config.model.backbone", f"expected {cfg.model.backbone!r} (model.backbone "
                          f"of {cfg.source or 'this config'}), got {init.backbone!r}")
    ours = {k: v for k, v in model.state_dict().items() if not k.startswith(SKIP)}
    for k, v in ours.items():
        if k.endswith("_extra_state"):
            continue
        if k not in init.state:
            raise ConfigError(init.path, f"model.{k}", f"expected a tensor of shape {_shape(v)} (this config's "
                              "model), got none (not in the file)")
        if tuple(init.state[k].shape) != tuple(v.shape):
            raise ConfigError(init.path, f"model.{k}", f"expected shape {_shape(v)} (this config's model), got "
                              f"{_shape(init.state[k])}")
    for k, v in init.state.items():
        if k not in ours:
            raise ConfigError(init.path, f"model.{k}", f"expected no such tensor (this config's model has none), "
                              f"got shape {_shape(v) if hasattr(v, 'shape') else type(v).__name__}")


def apply_init(init: InitWeights, model) -> None:
    """Copy the init tensors into ``model`` (checked first: :func:`check_init`), BN buffers included."""
    import torch

    with torch.no_grad():
        sd = model.state_dict()
        for k, v in init.state.items():
            if not k.endswith("_extra_state"):
                sd[k].copy_(v)
    n = sum(1 for k in init.state if not k.endswith("_extra_state"))
    log.info("model initialised from the train.init file %s (%d tensors, sha256 %s...), not at random: "
             "fine-tuning these weights; optimizer and sampler fresh", init.path, n, init.sha256[:12])


def with_init_sha(cfg, sha256: str):
    """``cfg`` with ``train.init_sha256`` set (the run's recorded config)."""
    return replace(cfg, train=replace(cfg.train, init_sha256=sha256))


def validate_init(cfg, in_chans: int):
    """Read ``train.init`` and check it against the model ``cfg`` builds for ``in_chans`` input
    channels (the CLI and the mixer call it before making a run folder); None when unset."""
    init = read_init(cfg)
    if init is None:
        return None
    from .model import build_model

    from .backbones import held_back
    with held_back():  # the backbone's "random initialisation" line: the init replaces it
        model = build_model(cfg.model, in_chans, seed=cfg.train.seed, weights=None, source=cfg.source)
    check_init(init, model, cfg)
    return init
