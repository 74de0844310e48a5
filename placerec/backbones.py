"""Backbone registry: convolutional feature extractors with the classifier removed.

``create_backbone(name, in_chans=1, weights=None)`` returns a module mapping (B, in_chans, H, W)
to a (B, C, h, w) feature map, with ``out_channels`` = C and ``stride`` (total downsampling).
The ImageNet architectures come from timm (``pretrained=False`` always: nothing is downloaded);
``weights`` is a local checkpoint (timm or torchvision state dict, e.g. ``resnet50-0676ba61.pth``)
loaded with the classifier dropped and the first convolution adapted to ``in_chans`` (summed for
1 channel, repeated and rescaled for others, timm's ``adapt_input_conv``).

Names: vgg16, resnet18, resnet50, mobilenet_v2, efficientnet_b0..b3, densenet121, and ``tiny``
(a 4-stage conv net for tests and CPU smoke runs). VGG16 needs input height >= 32 (5 poolings).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import torch
import torch.nn as nn

from sim.errors import ConfigError

__all__ = ["BACKBONES", "create_backbone", "list_backbones", "TinyNet", "check_input_size"]

log = logging.getLogger("placerec")

# registry name -> timm model name
BACKBONES = {
    "vgg16": "vgg16",
    "resnet18": "resnet18",
    "resnet50": "resnet50",
    "mobilenet_v2": "mobilenetv2_100",
    "efficientnet_b0": "efficientnet_b0",
    "efficientnet_b1": "efficientnet_b1",
    "efficientnet_b2": "efficientnet_b2",
    "efficientnet_b3": "efficientnet_b3",
    "densenet121": "densenet121",
    "tiny": None,
}

# the first convolution's weight key per timm model (for local-weight adaptation)
_FIRST_CONV = {"vgg16": "features.0.weight", "resnet18": "conv1.weight", "resnet50": "conv1.weight",
               "mobilenetv2_100": "conv_stem.weight", "densenet121": "features.conv0.weight"}


def list_backbones() -> list[str]:
    return list(BACKBONES)


class TinyNet(nn.Module):
    """conv-bn-relu x 2 per stage, 4 stages with stride-2 pooling: stride 16, ``width * 8`` channels;
    inputs need ``min_input`` = 16 pixels in height and width (a smaller side pools to nothing)."""

    min_input = 16

    def __init__(self, in_chans: int = 1, width: int = 8):
        super().__init__()
        layers, c = [], in_chans
        for k in range(4):
            o = width * 2 ** k
            layers += [nn.Conv2d(c, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True),
                       nn.Conv2d(o, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True),
                       nn.MaxPool2d(2)]
            c = o
        self.features = nn.Sequential(*layers)
        self.num_features = c

    def forward_features(self, x):
        return self.features(x)

    forward = forward_features


class Backbone(nn.Module):
    """Wraps a timm model (or :class:`TinyNet`): ``forward`` = its ``forward_features``."""

    def __init__(self, name: str, net: nn.Module, out_channels: int):
        super().__init__()
        self.name = name
        self.net = net
        self.out_channels = int(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.net.forward_features(x)
        if self.name == "densenet121":  # timm's densenet ends with norm5; torchvision adds a ReLU
            y = torch.relu(y)
        return y


def _load_state(path: Path) -> dict:
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a user error
        first = (str(e).strip().splitlines() or [""])[0][:200]  # torch's messages run over several lines
        raise ConfigError(str(path), None, f"cannot read weights ({type(e).__name__}: {first})") from None
    for k in ("state_dict", "model", "model_state"):
        if isinstance(sd, dict) and k in sd and isinstance(sd[k], dict):
            sd = sd[k]
    if not isinstance(sd, dict):
        raise ConfigError(str(path), None, "not a state dict")
    return {k.removeprefix("module."): v for k, v in sd.items() if torch.is_tensor(v)}


def _network(name: str, in_chans: int, width: int) -> Backbone:
    """The randomly initialised backbone (on the current default device)."""
    if name == "tiny":
        net = TinyNet(in_chans, width)
    else:
        import timm

        net = timm.create_model(BACKBONES[name], pretrained=False, num_classes=0, global_pool="", in_chans=in_chans)
    return Backbone(name, net, net.num_features)


def _fits(bb: Backbone, in_chans: int, height: int, width: int) -> bool:
    """Whether ``bb`` (eval mode, on the meta device) maps a (height, width) input to a non-empty
    feature map."""
    try:
        with torch.no_grad():
            y = bb(torch.empty((1, in_chans, height, width), device="meta"))
    except (RuntimeError, ValueError):  # "Output size is too small", a kernel larger than the input, ...
        return False
    return y.ndim == 4 and min(y.shape[-2:]) >= 1


def _smallest_above(ok, n: int, cap: int = 1 << 14) -> int | None:
    """The smallest m > n with ``ok(m)`` (``ok`` monotone, false at n), or None below ``cap``:
    doubling, then bisection (a few forward passes)."""
    lo, hi = n + 1, max(2 * n, n + 1)
    while not ok(hi):
        if hi >= cap:
            return None
        lo, hi = hi + 1, min(2 * hi, cap)
    while lo < hi:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid + 1, hi)
    return lo


def check_input_size(name: str, in_chans: int, height: int, width: int, *, tiny_width: int = 8,
                     source: str | None = None, got: dict | None = None) -> None:
    """Refuse a (height, width) panorama (pixels) the backbone cannot take (its downsampling
    leaves no feature map, e.g. ``vgg16`` below 32 rows): one forward pass on the meta device
    (shapes only, no arithmetic, no memory); on failure the smallest size is found the same way.
    Raises :class:`ConfigError` on ``data.height`` / ``data.width`` of ``source``; ``got``: what
    to print for a field instead of its number (e.g. ``null (the dataset's 8 rows)``)."""
    if name not in BACKBONES:
        return  # create_backbone names the field
    with torch.device("meta"):
        bb = _network(name, in_chans, tiny_width).eval()
    if _fits(bb, in_chans, height, width):
        return
    big, got = 1 << 12, got or {}
    if not _fits(bb, in_chans, height, max(width, big)):
        field, v, unit = "height", height, "rows"
        lo = _smallest_above(lambda h: _fits(bb, in_chans, h, max(width, big)), height)
    else:
        field, v, unit = "width", width, "columns"
        lo = _smallest_above(lambda w: _fits(bb, in_chans, height, w), width)
    if lo is None:
        raise ConfigError(source, "data", f"expected a panorama size the {name} backbone can take, got "
                          f"{height} x {width} pixels")
    raise ConfigError(source, f"data.{field}", f"expected >= {lo} {unit} for the {name} backbone (its "
                      f"downsampling leaves no feature map of fewer), got {got.get(field, v)}")


class held_back:
    """``with held_back():`` keeps this package's INFO lines (the backbone's "random
    initialisation" / "loaded N tensors" line) out of the log: for a network whose weights come
    from elsewhere next (``train.init``, a trained model file)."""

    def __enter__(self) -> "held_back":
        self.level = log.level
        log.setLevel(logging.WARNING)
        return self

    def __exit__(self, *exc) -> None:
        log.setLevel(self.level)


def create_backbone(name: str, in_chans: int = 1, weights: str | os.PathLike | None = None, *,
                    width: int = 8, source: str | None = None) -> Backbone:
    """A backbone by registry name (see the module docstring); ``weights``: a local file or None
    (random init, logged)."""
    if name not in BACKBONES:
        raise ConfigError(source, "model.backbone", f"unknown backbone {name!r} (expected one of: {', '.join(BACKBONES)})")
    bb = _network(name, in_chans, width)
    if weights is None:
        log.info("backbone %s: random initialisation (no --weights given; nothing is downloaded)", name)
        return bb
    p = Path(weights)
    if not p.is_file():
        raise ConfigError(str(p), None, "weights file not found")
    sd = _load_state(p)
    own = bb.net.state_dict()
    key = _FIRST_CONV.get(BACKBONES[name] or "", None)
    if key is None:  # find the first 4-d conv weight of the model
        key = next(k for k, v in own.items() if v.ndim == 4)
    if key in sd and sd[key].shape[1] != in_chans:
        from timm.models import adapt_input_conv
        sd[key] = adapt_input_conv(in_chans, sd[key])
    use = {k: v for k, v in sd.items() if k in own and own[k].shape == v.shape}
    if not use:
        raise ConfigError(str(p), None, f"no tensor matches the {name} backbone (is it weights of another model?)")
    missing = [k for k in own if k not in use]
    bb.net.load_state_dict(use, strict=False)
    log.info("backbone %s: loaded %d tensors from %s (%d of the model's not in the file, %d of the file's unused)",
             name, len(use), p, len(missing), len(sd) - len(use))
    return bb
