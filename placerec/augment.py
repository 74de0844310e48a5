"""Panorama augmentations (Publication II section III-C), each a flag, seeded by a torch.Generator.

Yaw and columns. In the panorama convention (:mod:`sim.sensors.spec`) column j looks at azimuth
``180 - j * 360 / W`` degrees. Yawing the sensor by +a degrees (counter-clockwise seen from
above) moves a fixed world direction from sensor azimuth phi to phi - a, i.e. from column j to
``j + a * W / 360``: the panorama rolls right by ``a * W / 360`` columns (:func:`yaw_to_columns`,
:func:`roll_panorama`). So random panoramic rotation is ``torch.roll`` by a uniform column count
in [0, W) (a yaw in [0, 360)), and 180-degree direction flipping a roll by W / 2.

Also (generic 2D): random erasing (a rectangle set to 0, Zhong et al.), horizontal flip
(mirror), random crop (a random window of 80-100 % of the size resized back; Krizhevsky-style).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["yaw_to_columns", "roll_panorama", "Augment"]


def yaw_to_columns(yaw_deg: float, width: int) -> float:
    """Columns a panorama moves (to higher indices) when the sensor yaws by +yaw_deg."""
    return yaw_deg * width / 360.0


def roll_panorama(x: torch.Tensor, yaw_deg: float) -> torch.Tensor:
    """The panorama seen after yawing the sensor by ``yaw_deg`` (rounded to whole columns)."""
    W = x.shape[-1]
    return torch.roll(x, int(round(yaw_to_columns(yaw_deg, W))) % W, dims=-1)


class Augment:
    def __init__(self, cfg, generator: torch.Generator | None = None, p: float = 0.5):
        self.cfg = cfg
        self.g = generator if generator is not None else torch.Generator().manual_seed(0)
        self.p = p

    @property
    def enabled(self) -> bool:
        c = self.cfg
        return any((c.roll, c.flip180, c.erase, c.crop, c.hflip))

    def _u(self, n=1):
        return torch.rand(n, generator=self.g)

    def draw(self, B: int, H: int, W: int) -> list[dict]:
        """The random parameters of ``B`` samples of an (H, W) batch, in the generator's order
        (so a rank of a distributed run can draw the global batch's and apply only its share)."""
        c = self.cfg
        out = []
        for _ in range(B):
            p: dict = {}
            if c.roll:
                p["roll"] = int(torch.randint(0, W, (1,), generator=self.g))
            if c.flip180 and self._u() < self.p:
                p["flip180"] = True
            if c.hflip and self._u() < self.p:
                p["hflip"] = True
            if c.crop and self._u() < self.p:
                s = float(0.8 + 0.2 * self._u())
                h, w = max(1, int(round(H * s))), max(1, int(round(W * s)))
                i0 = int(torch.randint(0, H - h + 1, (1,), generator=self.g))
                j0 = int(torch.randint(0, W - w + 1, (1,), generator=self.g))
                p["crop"] = (i0, j0, h, w)
            if c.erase and self._u() < self.p:
                area = float(0.02 + 0.2 * self._u()) * H * W
                ar = float(torch.exp(torch.empty(1).uniform_(-1.2, 1.2, generator=self.g)))
                h = max(1, min(H, int(round((area * ar) ** 0.5))))
                w = max(1, min(W, int(round((area / ar) ** 0.5))))
                i0 = int(torch.randint(0, H - h + 1, (1,), generator=self.g))
                j0 = int(torch.randint(0, W - w + 1, (1,), generator=self.g))
                p["erase"] = (i0, j0, h, w)
            out.append(p)
        return out

    @staticmethod
    def apply(x: torch.Tensor, params: list[dict]) -> torch.Tensor:
        """Apply drawn parameters (one dict per sample) to a (B, C, H, W) batch."""
        B, _, H, W = x.shape
        if len(params) != B:
            raise ValueError(f"{len(params)} parameter sets for a batch of {B}")
        out = []
        for b, p in enumerate(params):
            xi = x[b]
            if "roll" in p:
                xi = torch.roll(xi, p["roll"], dims=-1)
            if p.get("flip180"):
                xi = torch.roll(xi, W // 2, dims=-1)
            if p.get("hflip"):
                xi = torch.flip(xi, dims=(-1,))
            if "crop" in p:
                i0, j0, h, w = p["crop"]
                xi = F.interpolate(xi[None, :, i0:i0 + h, j0:j0 + w], size=(H, W), mode="bilinear",
                                   align_corners=False)[0]
            if "erase" in p:
                i0, j0, h, w = p["erase"]
                xi = xi.clone()
                xi[:, i0:i0 + h, j0:j0 + w] = 0
            out.append(xi)
        return torch.stack(out)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Augment a (B, C, H, W) float batch (on any device; random draws on the CPU generator)."""
        if not self.enabled:
            return x
        B, _, H, W = x.shape
        return self.apply(x, self.draw(B, H, W))
