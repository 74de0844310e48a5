"""Procedural and image textures for the MuJoCo renderer (near-white patterns, multiplied by the
material colour; see :mod:`sim.backends.mujoco_render`)."""
from __future__ import annotations

import functools
import zlib
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from ...scene import Scene

TEXTURE_NAMES = ("checker", "brick", "grass", "asphalt", "concrete", "wood", "tiles", "noise", "sand",
                 "leaves", "metal", "roof_tiles", "paving", "gravel", "stone", "plaster", "bark", "birch_bark",
                 "fabric", "carpet", "books", "corrugated", "stripes")
N_TEXTURE_VARIANTS = 3
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


# -- procedural textures ----------------------------------------------------------------------
def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable (size, size) value noise in [0, 1] with ``cells`` lattice cells per side."""
    cells = max(1, min(cells, size))
    g = rng.random((cells, cells))
    x = np.arange(size) * cells / size
    i0 = np.floor(x).astype(int) % cells
    i1 = (i0 + 1) % cells
    f = x - np.floor(x)
    f = f * f * (3 - 2 * f)
    a = g[i0][:, i0] * (1 - f)[None, :] + g[i0][:, i1] * f[None, :]
    b = g[i1][:, i0] * (1 - f)[None, :] + g[i1][:, i1] * f[None, :]
    return a * (1 - f)[:, None] + b * f[:, None]


def _fbm(rng: np.random.Generator, size: int, base: int, octaves: int = 4) -> np.ndarray:
    out = np.zeros((size, size))
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        out += amp * _value_noise(rng, size, base * 2 ** o)
        tot += amp
        amp *= 0.5
    return out / tot


# Procedural textures made in this process, per size, mirrored in one entry of the set-up cache
# (sim.cache, kind "textures"): a compile that loads its model from the cache makes no texture,
# so a randomized scene compiled next would make them all again (~20 ms each; town uses ~90).
_DISK: dict[int, dict] = {}
_DIRTY: set[int] = set()


def _disk(size: int) -> dict:
    if size not in _DISK:
        from ... import cache

        hit = cache.load("textures", "procedural", {"size": int(size)})
        _DISK[size] = dict(hit) if isinstance(hit, dict) else {}
    return _DISK[size]


def flush_texture_cache() -> None:
    """Store the procedural textures made since the last flush (one cache entry per size)."""
    from ... import cache

    for size in sorted(_DIRTY):
        cache.store("textures", "procedural", {"size": int(size)}, _DISK[size], [Path(__file__)])
    _DIRTY.clear()


@functools.lru_cache(maxsize=256)  # town alone uses ~90 (texture, variant) pairs; 196 KB each at 256 px
def procedural_texture(name: str, variant: int = 0, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 tileable texture (near white; multiplied by the material colour)."""
    d = _disk(int(size))
    img = d.get((name, int(variant)))
    if not (isinstance(img, np.ndarray) and img.shape == (size, size, 3) and img.dtype == np.uint8):
        img = _make_texture(name, variant, size)
        d[(name, int(variant))] = img
        _DIRTY.add(int(size))
    return img


def _make_texture(name: str, variant: int, size: int) -> np.ndarray:
    key = name if name in TEXTURE_NAMES else "noise"
    seed = zlib.crc32(f"{name}/{variant}".encode())
    rng = np.random.default_rng(seed)
    s = size
    yy, xx = np.mgrid[0:s, 0:s] / s
    tint = np.ones(3)
    if key == "checker":
        n = (8, 4, 16)[variant % 3]
        c = ((np.floor(xx * n) + np.floor(yy * n)) % 2)
        v = 1.0 - (0.45, 0.3, 0.55)[variant % 3] * c
    elif key == "stripes":  # domain randomization's high-contrast pattern
        n = (6, 10, 3)[variant % 3]
        v = 1.0 - 0.5 * (np.floor((xx + (0.0, 0.5, 0.25)[variant % 3] * yy) * n * 2) % 2)
    elif key == "brick":
        nr, nc = (8, 10, 6)[variant % 3], (4, 5, 3)[variant % 3]
        r = np.floor(yy * nr)
        xs = xx * nc + 0.5 * (r % 2)
        cx, cy = xs - np.floor(xs), yy * nr - r
        mortar = (cx < 0.05) | (cy < 0.1)
        bid = (np.floor(xs) % nc + r * nc).astype(int)
        shade = 0.72 + 0.18 * rng.random(int(nr * nc) + nc + 1)[bid]
        v = np.where(mortar, 0.97, shade * (0.9 + 0.1 * _fbm(rng, s, 8)))
        tint = (np.ones(3), np.array([0.85, 0.8, 0.8]), np.array([1.0, 0.92, 0.85]))[variant % 3]
    elif key == "grass":
        v = 0.62 + 0.38 * (0.6 * _value_noise(rng, s, 64) + 0.4 * _fbm(rng, s, 4))
        tint = (np.ones(3), np.array([1.0, 0.93, 0.7]), np.array([0.85, 1.0, 0.85]))[variant % 3]
    elif key == "asphalt":
        v = 0.72 + 0.2 * _value_noise(rng, s, 128) + 0.08 * _fbm(rng, s, 4)
        speck = rng.random((s, s)) < 0.01
        v = np.where(speck, 1.0, v)
        if variant % 3 == 1:  # worn: lighter blotches
            v = np.clip(v + 0.15 * (_fbm(rng, s, 2) > 0.55), 0, 1)
        elif variant % 3 == 2:  # patched
            v = v * (0.85 + 0.15 * (_value_noise(rng, s, 3) > 0.5))
    elif key == "concrete":
        v = 0.8 + 0.2 * _fbm(rng, s, (4, 2, 8)[variant % 3])
        tint = (np.ones(3), np.array([0.95, 0.93, 0.88]), np.array([0.9, 0.92, 0.95]))[variant % 3]
    elif key == "wood":
        w = np.sin((xx * (12, 8, 18)[variant % 3] + 2.5 * _fbm(rng, s, 2)) * 2 * np.pi)
        v = 0.78 + 0.16 * w + 0.06 * _value_noise(rng, s, 64)
    elif key == "tiles":
        n = (6, 4, 10)[variant % 3]
        cx, cy = (xx * n) % 1.0, (yy * n) % 1.0
        grout = (cx < 0.04) | (cy < 0.04)
        tid = (np.floor(xx * n) + n * np.floor(yy * n)).astype(int)
        v = np.where(grout, 0.6, 0.88 + 0.12 * rng.random(n * n + n + 1)[tid])
    elif key == "sand":
        v = 0.82 + 0.12 * _value_noise(rng, s, 128) + 0.06 * _fbm(rng, s, 4)
    elif key == "leaves":
        v = 0.55 + 0.45 * _fbm(rng, s, 16, 3)
        tint = (np.ones(3), np.array([1.0, 0.85, 0.6]), np.array([0.9, 1.0, 0.8]))[variant % 3]
    elif key == "roof_tiles":
        nr, nc = (10, 8, 12)[variant % 3], (8, 6, 10)[variant % 3]
        r = np.floor(yy * nr)
        xs = xx * nc + 0.5 * (r % 2)
        fy_, fx_ = yy * nr - r, xs - np.floor(xs)
        tid = (np.floor(xs) % nc + r * nc).astype(int)
        v = (0.65 + 0.3 * fy_) * (0.85 + 0.15 * rng.random(int(nr * nc) + nc + 1)[tid])
        v = np.where(fx_ < 0.04, 0.55, v)
    elif key == "paving":
        n = (5, 4, 7)[variant % 3]
        r = np.floor(yy * n)
        xs = xx * n + 0.5 * (r % 2)
        joint = ((xs % 1.0) < 0.05) | ((yy * n % 1.0) < 0.05)
        tid = (np.floor(xs) % n + r * n).astype(int)
        v = np.where(joint, 0.62, (0.85 + 0.12 * rng.random(n * n + n + 1)[tid]) * (0.92 + 0.08 * _value_noise(rng, s, 64)))
    elif key == "gravel":
        v = 0.55 + 0.45 * (0.7 * _value_noise(rng, s, 96) + 0.3 * _value_noise(rng, s, 32))
    elif key == "stone":
        v = 0.7 + 0.3 * np.abs(2 * _fbm(rng, s, (4, 6, 3)[variant % 3]) - 1) ** 0.5
    elif key == "plaster":
        v = 0.88 + 0.12 * _fbm(rng, s, (6, 4, 10)[variant % 3])
    elif key == "bark":
        streak = _value_noise(rng, s, 48)
        ridges = np.sin((xx * (24, 16, 32)[variant % 3] + 1.5 * _fbm(rng, s, 3)) * 2 * np.pi) * 0.5 + 0.5
        v = 0.55 + 0.45 * (0.5 * ridges + 0.5 * streak)
    elif key == "birch_bark":
        dash = (_value_noise(rng, s, 40) > 0.72) & (np.sin(yy * 60 * np.pi + 3 * _fbm(rng, s, 4)) > 0.6)
        v = np.where(dash, 0.25, 0.92 + 0.08 * _fbm(rng, s, 8))
    elif key == "fabric":
        n = (64, 48, 96)[variant % 3]
        v = 0.8 + 0.1 * np.sin(xx * n * np.pi) * np.sin(yy * n * np.pi) + 0.1 * _value_noise(rng, s, 16)
    elif key == "carpet":
        v = 0.72 + 0.28 * _value_noise(rng, s, 128) * (0.7 + 0.3 * _fbm(rng, s, 4))
    elif key == "books":
        nb, nrow = (24, 18, 32)[variant % 3], 4
        row = np.floor(yy * nrow)
        bid = (np.floor(xx * nb) + row * nb).astype(int)
        pal = 0.45 + 0.55 * rng.random((nb * nrow + nb + 1, 3))
        gap = (yy * nrow % 1.0) < 0.08
        v = np.where(gap, 0.35, 1.0)
        tint3 = np.where(gap[..., None], 1.0, pal[bid])
        rgb = np.clip(v[..., None] * tint3, 0.0, 1.0)
        return np.ascontiguousarray(np.round(rgb * 255).astype(np.uint8))
    elif key == "corrugated":
        v = 0.78 + 0.2 * np.sin(xx * (24, 16, 32)[variant % 3] * 2 * np.pi) + 0.02 * _value_noise(rng, s, 64)
    elif key == "metal":
        v = 0.85 + 0.1 * _value_noise(rng, s, 4)[:, :1].repeat(s, 1) + 0.05 * _value_noise(rng, s, 128)
    else:  # noise
        v = 0.65 + 0.35 * _fbm(rng, s, 4 * (1 + variant))
    rgb = np.clip(v[..., None] * tint[None, None, :], 0.0, 1.0)
    return np.ascontiguousarray(np.round(rgb * 255).astype(np.uint8))


def _resolve_image(tex: str, scene: Scene) -> Path | None:
    p = Path(tex)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        return None
    cands = [p]
    if not p.is_absolute():
        if scene.source:
            cands.append(Path(scene.source).parent / p)
        try:
            from ..assets import assets_dir
            cands.append(assets_dir() / p)
        except Exception:
            pass
    for c in cands:
        if c.is_file():
            return c
    raise ConfigError(scene.source or None, "materials.texture", f"texture image not found: {tex}")


@functools.lru_cache(maxsize=64)
def _image_texture(path: str, mtime: float, size: int) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        img = img.convert("RGB")
        if max(img.size) > size:
            scale = size / max(img.size)
            img = img.resize((max(1, round(img.width * scale)), max(1, round(img.height * scale))),
                             Image.Resampling.BILINEAR)
        return np.ascontiguousarray(np.asarray(img, np.uint8))
