"""DeepLabV3+ (segmentation-models-pytorch) with a ResNet-50, MobileNetV2 or timm Xception encoder.

Nothing is downloaded: the encoder starts from scratch (smp ``encoder_weights=None``) unless a
local ``weights`` file is given (a torchvision/timm/smp state dict of the encoder, or of a whole
smp model, optionally under a ``state_dict``/``model`` key). Names: ``resnet50``, ``mobilenet_v2``,
``xception65`` / ``xception41`` (timm's, ``tu-xception65`` in smp 0.6: smp's own ``xception``
cannot be dilated, which DeepLabV3+'s output stride 16 needs); any other smp encoder name
(e.g. ``tu-...``) is passed through.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

from sim.errors import ConfigError

__all__ = ["ENCODERS", "encoder_name", "build_model", "load_encoder_weights", "load_model_init", "padded_deeplab_class"]

ENCODERS = {"resnet50": "resnet50", "mobilenet_v2": "mobilenet_v2", "xception": "tu-xception65",
            "xception65": "tu-xception65", "xception41": "tu-xception41"}


def encoder_name(name: str) -> str:
    import segmentation_models_pytorch as smp

    n = ENCODERS.get(name, name)
    if n.startswith("tu-"):
        import timm
        if n[3:] not in timm.list_models():
            raise ConfigError(None, "model.encoder", f"unknown timm encoder {n[3:]!r}")
        return n
    if n not in smp.encoders.get_encoder_names():
        raise ConfigError(None, "model.encoder", f"unknown encoder {name!r} (expected one of: {', '.join(ENCODERS)} "
                          "or an smp encoder name)")
    return n


_PADDED_CLASS = None


def padded_deeplab_class():
    """``PaddedDeepLabV3Plus``: smp's DeepLabV3+ taking any input size, such as the reference's
    513 x 513 (smp itself needs a multiple of the output stride, 16): the input is padded at the
    right and bottom (reflect) to the next multiple of 16 and the logits are cropped back."""
    global _PADDED_CLASS
    if _PADDED_CLASS is None:
        import segmentation_models_pytorch as smp
        import torch.nn.functional as F

        class PaddedDeepLabV3Plus(smp.DeepLabV3Plus):
            multiple = 16

            def forward(self, x):
                h, w = x.shape[-2:]
                ph, pw = (-h) % self.multiple, (-w) % self.multiple
                if not (ph or pw):
                    return super().forward(x)
                mode = "reflect" if min(h, w) > max(ph, pw) else "replicate"
                return super().forward(F.pad(x, (0, pw, 0, ph), mode=mode))[..., :h, :w]

        _PADDED_CLASS = PaddedDeepLabV3Plus
    return _PADDED_CLASS


def build_model(encoder: str, num_classes: int, *, weights: str | os.PathLike | None = None, seed: int = 0,
                log=print, dropout: float = 0.5):
    """A DeepLabV3+ whose random initialisation depends only on ``seed`` (drawn inside a forked
    torch RNG, so the global generator is left alone); then the local encoder ``weights``."""
    import torch

    name = encoder_name(encoder)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = padded_deeplab_class()(encoder_name=name, encoder_weights=None, classes=int(num_classes))
    if dropout != 0.5:  # smp's ASPP projection dropout is fixed at 0.5
        for m in model.modules():
            if isinstance(m, torch.nn.Dropout):
                m.p = float(dropout)
    if weights:
        n, total = load_encoder_weights(model, weights)
        log(f"encoder {name}: {n}/{total} tensors loaded from {weights}")
    else:
        log(f"encoder {name}: trained from scratch (no --weights given; nothing is downloaded)")
    return model


def _unwrap(sd):
    for k in ("state_dict", "model", "model_state"):
        if isinstance(sd, dict) and k in sd and isinstance(sd[k], dict):
            sd = sd[k]
    return sd


def load_encoder_weights(model, path: str | os.PathLike) -> tuple[int, int]:
    """Load a local state dict into ``model.encoder``, matching keys with or without ``encoder.``,
    ``module.`` or ``model.`` prefixes; returns (tensors loaded, encoder tensors). Refuses a file
    that matches fewer than half of the encoder's tensors."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise ConfigError(None, "--weights", f"{p}: file not found")
    try:
        sd = _unwrap(torch.load(p, map_location="cpu", weights_only=True))
    except Exception as e:  # noqa: BLE001  (any unpickling/format error is a bad file)
        raise ConfigError(None, "--weights", f"{p}: not a readable torch state dict ({e.__class__.__name__})") from None
    if not isinstance(sd, dict):
        raise ConfigError(None, "--weights", f"{p}: expected a state dict, got {type(sd).__name__}")
    target = model.encoder.state_dict()
    best = {}
    for strip in ("", "module.", "encoder.", "module.encoder.", "model."):
        for add in ("", "model."):
            cand = {}
            for k, v in sd.items():
                if not isinstance(v, torch.Tensor) or not k.startswith(strip):
                    continue
                kk = add + k[len(strip):]
                if kk in target and target[kk].shape == v.shape:
                    cand[kk] = v
            if len(cand) > len(best):
                best = cand
    if len(best) < len(target) / 2:
        raise ConfigError(None, "--weights", f"{p}: only {len(best)} of the encoder's {len(target)} tensors match "
                          "(wrong encoder?)")
    model.encoder.load_state_dict(best, strict=False)
    return len(best), len(target)


def load_model_init(model, path: str | os.PathLike, source: str | None = None, *,
                    what: str = "a DeepLabV3+") -> dict:
    """Load a local file into the WHOLE ``model`` (``model.init``; unlike :func:`load_encoder_weights`,
    every tensor): an earlier run's ``checkpoint.pt`` (its ``model`` state) or a state dict of the
    whole model (optionally under ``state_dict``/``model``, keys optionally prefixed ``module.`` or
    ``_orig_mod.``). Every key of the model must be there with the same shape and nothing else:
    anything less is a :class:`ConfigError` on ``model.init`` and ``model`` is left untouched.
    Returns ``{"path", "sha256", "tensors"}`` (for train.log and metrics.json)."""
    import hashlib

    import torch

    p = Path(path)
    if not p.is_file():
        raise ConfigError(source, "model.init", "expected an existing file (a run's checkpoint.pt or a state dict of "
                          f"the whole model), got {str(path)!r}{' (a folder)' if p.is_dir() else ''}")
    try:
        raw = p.read_bytes()
        sd = _unwrap(torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True))
    except Exception as e:  # noqa: BLE001  (any read/unpickling/format error is a bad file)
        raise ConfigError(source, "model.init", f"expected a torch state dict file, got {str(path)!r} "
                          f"({e.__class__.__name__})") from None
    if not isinstance(sd, dict) or not any(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ConfigError(source, "model.init", f"expected a state dict of tensors, got {type(sd).__name__} "
                          f"in {str(path)!r}")
    for pre in ("module.", "_orig_mod."):
        if sd and all(isinstance(k, str) and k.startswith(pre) for k in sd):
            sd = {k[len(pre):]: v for k, v in sd.items()}
    target = model.state_dict()
    missing = [k for k in target if k not in sd]
    extra = [k for k in sd if k not in target]
    wrong = [k for k in target if k in sd and (not isinstance(sd[k], torch.Tensor) or sd[k].shape != target[k].shape)]
    if missing or extra or wrong:
        first = (f"{wrong[0]}: shape {list(getattr(sd[wrong[0]], 'shape', []))}, model {list(target[wrong[0]].shape)}"
                 if wrong else f"missing {missing[0]}" if missing else f"unexpected {extra[0]}")
        raise ConfigError(source, "model.init", f"expected the {len(target)} tensors of {what} (same encoder and "
                          f"classes), got {len(target) - len(missing) - len(wrong)} matching, {len(missing)} missing, "
                          f"{len(wrong)} of another shape, {len(extra)} unexpected in {str(path)!r} (first: {first})")
    model.load_state_dict({k: sd[k] for k in target}, strict=True)
    return {"path": str(path), "sha256": hashlib.sha256(raw).hexdigest(), "tensors": len(target)}
