"""Segmentation datasets: one interface over ADE20K, Cityscapes, generic folders and simgen datasets.

Every source lists :class:`Sample` s (a key unique in the source, an image path, a label path) and
reads a sample's RGB image and its *source* class-id map; :class:`ClassMap` turns source ids into
training classes (0 = background, 1..K = the targets, e.g. ``["tree"]`` -> tree / not-tree).

Sources (``kind``)::

    ade20k     ADE20K full release: NAME.jpg + NAME_seg.png, class = R // 10 * 256 + G
               (``*_parts_N.png`` ignored). Targets by id (``classes: {tree: [ids]}``) or by name
               from a names file: ``objects.txt`` / ``objectInfo*.csv`` in the folder (or ``names``).
    cityscapes leftImg8bit/<split>/<city>/X_leftImg8bit.png + gtFine/<split>/<city>/X_gtFine_labelIds.png
               (give the dataset root and ``split``); built-in names: the Cityscapes label table
               ids (tree = vegetation, 21).
    folder     images/NAME.{jpg,png} + masks/NAME.png (8-bit or 16-bit class ids) and a
               ``classes.yaml`` (``classes: {tree: [3, 4]}``; optional ``ignore: [ids]``) or
               inline ``classes`` / ``ignore``. Void: id 255 (VOC/Cityscapes/ADE convention) is
               ignored -- in the loss and in IoU -- unless ``ignore`` says otherwise (``ignore: []``
               keeps it) or a class lists 255 as its own id.
    simgen     a simgen dataset folder read with :func:`sim.dataset.open` (camera ``rgb.png`` +
               ``semantic.png`` layer ids); target names are layers or layer groups
               (``tree`` = tree_trunk + tree_canopy).

The reference's post-processing (:func:`scan`): keep only samples where a target class is
visible, binarise (one target) and write 8-bit greyscale masks (:func:`write_prepared`).
Unreadable or corrupt files are reported by path (:class:`ScanReport`) and skipped.
Images are squashed (no aspect-ratio preservation) to the training size: bilinear for RGB,
nearest for labels.
"""
from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from sim.errors import ConfigError, SimgenError

__all__ = ["Sample", "Source", "Ade20kSource", "CityscapesSource", "FolderSource", "SimgenSource", "ClassMap",
           "ScanReport", "open_source", "scan", "load_sample", "resize_pair", "write_prepared", "SOURCE_KINDS",
           "CITYSCAPES_IDS", "ImageReadError"]

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
IGNORE = 255  # training label of ignored pixels
VOID_IDS = (255,)  # source ids that are void by default in folder sources (VOC, Cityscapes trainIds, ADE 8-bit)


class ImageReadError(SimgenError):
    """An image or label file could not be read (the message names the file)."""


@dataclass(frozen=True)
class Sample:
    key: str  # unique within the source (a relative path or frame id)
    image: Path
    label: Path


def _read_image(path: Path, mode: str | None = None) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as img:
            img.load()
            if mode is not None and img.mode != mode:
                img = img.convert(mode)
            return np.asarray(img).copy()
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageReadError(f"{path}: unreadable image ({e.__class__.__name__}: {e})") from None


def _read_rgb(path: Path) -> np.ndarray:
    a = _read_image(path, "RGB")
    return a


def _read_ids(path: Path) -> np.ndarray:
    """A greyscale class-id image (8 or 16 bit) as int32."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                a = np.asarray(img.convert("I")).astype(np.int32)
            elif img.mode in ("L", "P"):
                a = np.asarray(img).astype(np.int32)
            else:
                raise ImageReadError(f"{path}: expected a greyscale class-id image, got mode {img.mode}")
            return a
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageReadError(f"{path}: unreadable image ({e.__class__.__name__}: {e})") from None


# ---------------------------------------------------------------------------------------------
# sources
# ---------------------------------------------------------------------------------------------
class Source:
    """A segmentation dataset. ``samples()`` lists them (no decoding); ``read(sample)`` gives
    (rgb uint8 (H, W, 3), source ids int32 (H, W)); ``class_ids(name)`` the source ids of a
    target name (``ignore_ids``: ids whose pixels are ignored in training)."""

    kind = "?"

    def __init__(self, root: str | os.PathLike, *, classes: dict | None = None, source: str | None = None):
        self.root = Path(root)
        self.config_source = source
        self.classes = _classes_arg(classes, source)
        self.ignore_ids: list[int] = []
        if not self.root.exists():
            raise ConfigError(source, f"data.{self.kind}", f"{self.root} does not exist")
        self._samples: list[Sample] | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r})"

    def samples(self) -> list[Sample]:
        if self._samples is None:
            self._samples = sorted(self._discover(), key=lambda s: s.key)
        return self._samples

    def sample(self, key: str) -> Sample:
        if not hasattr(self, "_by_key"):
            self._by_key = {s.key: s for s in self.samples()}
        try:
            return self._by_key[key]
        except KeyError:
            raise ConfigError(None, "selection", f"{self.root}: no sample '{key}'") from None

    def _discover(self) -> list[Sample]:
        raise NotImplementedError

    def read(self, s: Sample) -> tuple[np.ndarray, np.ndarray]:
        return _read_rgb(s.image), _read_ids(s.label)

    def class_ids(self, name: str) -> list[int]:
        if name in self.classes:
            return self.classes[name]
        ids = self._builtin_ids(name)
        if ids is None:
            raise ConfigError(self.config_source, "data.classes",
                              f"{self.kind} source {self.root}: no class '{name}'; give its ids "
                              f"(classes: {{{name}: [id, ...]}})")
        return ids

    def _builtin_ids(self, name: str) -> list[int] | None:
        return None


def _classes_arg(classes, source) -> dict[str, list[int]]:
    if classes is None:
        return {}
    if not isinstance(classes, dict):
        raise ConfigError(source, "data.classes", f"expected a mapping name -> [ids], got {type(classes).__name__}")
    out = {}
    for k, v in classes.items():
        v = [v] if isinstance(v, int) and not isinstance(v, bool) else v
        if not isinstance(v, (list, tuple)) or not v or not all(isinstance(i, int) and not isinstance(i, bool)
                                                               and i >= 0 for i in v):
            raise ConfigError(source, f"data.classes.{k}", f"expected a list of non-negative integer ids, got {v!r}")
        out[str(k)] = sorted(set(int(i) for i in v))
    return out


def ade20k_decode(seg_rgb: np.ndarray) -> np.ndarray:
    """ADE20K full ``_seg.png`` (R, G, B) -> class index ``R // 10 * 256 + G`` (int32)."""
    a = np.asarray(seg_rgb).astype(np.int32)
    return (a[..., 0] // 10) * 256 + a[..., 1]


class Ade20kSource(Source):
    kind = "ade20k"

    def __init__(self, root, *, classes=None, names: str | None = None, source=None):
        super().__init__(root, classes=classes, source=source)
        self.names_file = Path(names) if names else None

    def _discover(self) -> list[Sample]:
        out = []
        for seg in self.root.rglob("*_seg.png"):
            stem = seg.name[:-len("_seg.png")]
            img = next((seg.with_name(stem + e) for e in (".jpg", ".jpeg", ".png", ".JPG")
                        if seg.with_name(stem + e).is_file()), None)
            if img is None:
                continue
            out.append(Sample(str(seg.parent.relative_to(self.root) / stem), img, seg))
        return out

    def read(self, s: Sample):
        return _read_rgb(s.image), ade20k_decode(_read_image(s.label, "RGB"))

    def _names(self) -> dict[str, list[int]]:
        files = [self.names_file] if self.names_file else (
            sorted(self.root.glob("objects.txt")) + sorted(self.root.glob("objectInfo*.csv")))
        table: dict[str, list[int]] = {}
        for f in files:
            if not f.is_file():
                raise ConfigError(self.config_source, "data.names", f"{f}: file not found")
            text = f.read_text(encoding="utf-8", errors="replace")
            dialect = "excel-tab" if "\t" in text.splitlines()[0] else "excel"
            rows = list(csv.reader(text.splitlines(), dialect=dialect))
            head = [h.strip().lower() for h in rows[0]] if rows else []
            i_id = next((i for i, h in enumerate(head) if h in ("idx", "id", "index")), None)
            i_nm = next((i for i, h in enumerate(head) if h in ("name", "wordnet_name", "objectnames")), None)
            body = rows[1:] if i_id is not None and i_nm is not None else rows
            if i_id is None or i_nm is None:
                i_id, i_nm = 0, 1
            for r in body:
                try:
                    cid = int(r[i_id])
                except (ValueError, IndexError):
                    continue
                for syn in r[i_nm].split(","):
                    if syn.strip():
                        table.setdefault(syn.strip().lower(), []).append(cid)
        return table

    def _builtin_ids(self, name):
        return self._names().get(name.lower())


# Cityscapes label ids (cityscapesScripts labels.py); "tree" means vegetation
CITYSCAPES_IDS = {"unlabeled": 0, "ego vehicle": 1, "rectification border": 2, "out of roi": 3, "static": 4,
                  "dynamic": 5, "ground": 6, "road": 7, "sidewalk": 8, "parking": 9, "rail track": 10,
                  "building": 11, "wall": 12, "fence": 13, "guard rail": 14, "bridge": 15, "tunnel": 16,
                  "pole": 17, "polegroup": 18, "traffic light": 19, "traffic sign": 20, "vegetation": 21,
                  "terrain": 22, "sky": 23, "person": 24, "rider": 25, "car": 26, "truck": 27, "bus": 28,
                  "caravan": 29, "trailer": 30, "train": 31, "motorcycle": 32, "bicycle": 33}


class CityscapesSource(Source):
    kind = "cityscapes"

    def __init__(self, root, *, split: str = "train", classes=None, source=None):
        super().__init__(root, classes=classes, source=source)
        self.split = split
        if not (self.root / "leftImg8bit" / split).is_dir():
            raise ConfigError(source, "data.split", f"{self.root / 'leftImg8bit' / split} is not a folder "
                              "(give the Cityscapes root holding leftImg8bit/ and gtFine/)")

    def _discover(self):
        out = []
        base = self.root / "leftImg8bit" / self.split
        for img in base.rglob("*_leftImg8bit.png"):
            rel = img.relative_to(base)
            stem = img.name[:-len("_leftImg8bit.png")]
            lab = self.root / "gtFine" / self.split / rel.parent / f"{stem}_gtFine_labelIds.png"
            if lab.is_file():
                out.append(Sample(str(rel.parent / stem), img, lab))
        return out

    def _builtin_ids(self, name):
        name = {"tree": "vegetation"}.get(name, name)
        return [CITYSCAPES_IDS[name]] if name in CITYSCAPES_IDS else None


class FolderSource(Source):
    kind = "folder"

    def __init__(self, root, *, classes=None, class_map: str | None = None, ignore=None, source=None):
        super().__init__(root, classes=classes, source=source)
        cm = Path(class_map) if class_map else self.root / "classes.yaml"
        ign_given = ignore is not None
        if ign_given:
            if not isinstance(ignore, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ignore):
                raise ConfigError(source, "data.ignore", f"expected a list of integer ids, got {ignore!r}")
            self.ignore_ids = sorted(set(ignore))
        if not classes:
            if not cm.is_file():
                raise ConfigError(source, "data.class_map", f"{cm}: file not found (a folder source needs a "
                                  "class-map YAML: classes: {tree: [ids]})")
            from sim.yamlio import read_yaml
            d = read_yaml(cm)
            if not isinstance(d, dict) or "classes" not in d:
                raise ConfigError(str(cm), "classes", "missing: expected classes: {name: [ids]}")
            unknown = set(d) - {"classes", "ignore"}
            if unknown:
                raise ConfigError(str(cm), sorted(unknown)[0], "unknown field (expected classes, ignore)")
            self.classes = _classes_arg(d["classes"], str(cm))
            if "ignore" in d and not ign_given:
                ign = d.get("ignore") or []
                if not isinstance(ign, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ign):
                    raise ConfigError(str(cm), "ignore", f"expected a list of integer ids, got {ign!r}")
                self.ignore_ids = sorted(set(ign))
                ign_given = True
        if not ign_given:  # default: the void ids, unless a class claims one as its own
            used = {i for ids in self.classes.values() for i in ids}
            self.ignore_ids = [i for i in VOID_IDS if i not in used]
        for sub in ("images", "masks"):
            if not (self.root / sub).is_dir():
                raise ConfigError(source, "data.path", f"{self.root / sub} is not a folder (expected images/ and masks/)")

    def _discover(self):
        out = []
        masks = {p.stem: p for p in (self.root / "masks").iterdir() if p.suffix.lower() in IMAGE_EXTS}
        for img in (self.root / "images").iterdir():
            if img.suffix.lower() in IMAGE_EXTS and img.stem in masks:
                out.append(Sample(img.stem, img, masks[img.stem]))
        return out


class SimgenSource(Source):
    kind = "simgen"

    def __init__(self, root, *, camera: str | None = None, classes=None, source=None):
        super().__init__(root, classes=classes, source=source)
        import sim.dataset

        self.ds = sim.dataset.open(self.root)
        try:
            self.camera = camera or self.ds._first("camera")
        except KeyError:
            raise ConfigError(source, "data.sim", f"{self.root}: the dataset has no camera") from None
        self._layers = self.ds.layers

    def _discover(self):
        out = []
        for f in self.ds:
            try:
                c = f[self.camera]
            except KeyError:
                continue
            if "rgb.png" in c and "semantic.png" in c:
                out.append(Sample(f.id, c.path("rgb.png"), c.path("semantic.png")))
        return out

    def _builtin_ids(self, name):
        try:
            return self._layers.group_ids(name)
        except (ConfigError, KeyError):
            return None


SOURCE_KINDS = {"ade20k": Ade20kSource, "cityscapes": CityscapesSource, "folder": FolderSource,
                "simgen": SimgenSource}


def detect_kind(root: Path) -> str:
    if (root / "dataset.json").is_file():
        return "simgen"
    if (root / "leftImg8bit").is_dir():
        return "cityscapes"
    if (root / "images").is_dir() and (root / "masks").is_dir():
        return "folder"
    if next(root.rglob("*_seg.png"), None) is not None:
        return "ade20k"
    raise ConfigError(None, "data", f"{root}: cannot tell the dataset kind (no dataset.json, leftImg8bit/, "
                      "images/+masks/ or *_seg.png); give kind: ade20k|cityscapes|folder|simgen")


def open_source(spec, *, source: str | None = None, field_name: str = "data") -> Source:
    """A :class:`Source` from a path (kind detected) or a mapping ``{path, kind, classes, ...}``."""
    if isinstance(spec, Source):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        spec = {"path": str(spec)}
    if not isinstance(spec, dict) or "path" not in spec:
        raise ConfigError(source, field_name, f"expected a path or {{path: ..., kind: ...}}, got {spec!r}")
    d = dict(spec)
    root = Path(d.pop("path"))
    if not root.exists():
        raise ConfigError(source, field_name + ".path", f"{root} does not exist")
    kind = d.pop("kind", None) or detect_kind(root)
    if kind not in SOURCE_KINDS:
        raise ConfigError(source, field_name + ".kind", f"expected one of {', '.join(SOURCE_KINDS)}, got {kind!r}")
    allowed = {"ade20k": {"classes", "names"}, "cityscapes": {"classes", "split"},
               "folder": {"classes", "class_map", "ignore"}, "simgen": {"classes", "camera"}}[kind]
    for k in d:
        if k not in allowed:
            raise ConfigError(source, f"{field_name}.{k}", f"unknown field for a {kind} source "
                              f"(expected path, kind, {', '.join(sorted(allowed))})")
    return SOURCE_KINDS[kind](root, source=source, **d)


# ---------------------------------------------------------------------------------------------
# class mapping, resizing, post-processing
# ---------------------------------------------------------------------------------------------
@dataclass
class ClassMap:
    """Source ids -> training classes: 0 = background ("not-<target>"), k = ``targets[k-1]``,
    255 = ignored. ``names``: ``["not-tree", "tree"]`` for one target."""

    targets: list[str]
    ids: list[list[int]]
    ignore: list[int] = field(default_factory=list)

    @classmethod
    def for_source(cls, src: Source, targets: Sequence[str]) -> "ClassMap":
        return cls(list(targets), [src.class_ids(t) for t in targets], list(src.ignore_ids))

    @property
    def names(self) -> list[str]:
        bg = f"not-{self.targets[0]}" if len(self.targets) == 1 else "background"
        return [bg] + list(self.targets)

    @property
    def num_classes(self) -> int:
        return len(self.targets) + 1

    def apply(self, src_ids: np.ndarray) -> np.ndarray:
        out = np.zeros(src_ids.shape, np.uint8)
        for k, ids in enumerate(self.ids, start=1):
            out[np.isin(src_ids, ids)] = k
        if self.ignore:
            out[np.isin(src_ids, self.ignore)] = IGNORE
        return out


def resize_pair(rgb: np.ndarray, mask: np.ndarray, size: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray]:
    """Squash an image (bilinear) and its label (nearest) to ``size`` = (height, width)."""
    if size is None or (rgb.shape[0], rgb.shape[1]) == tuple(size):
        return rgb, mask
    from PIL import Image

    h, w = int(size[0]), int(size[1])
    r = np.asarray(Image.fromarray(rgb).resize((w, h), Image.BILINEAR))
    m = np.asarray(Image.fromarray(mask).resize((w, h), Image.NEAREST))
    return r, m


def load_sample(src: Source, s: Sample, cmap: ClassMap, size=None) -> tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 (H, W, 3), training label uint8 (H, W)) at ``size``; raises ImageReadError."""
    rgb, ids = src.read(s)
    if rgb.shape[:2] != ids.shape[:2]:
        raise ImageReadError(f"{s.label}: label is {ids.shape[1]}x{ids.shape[0]}, image {s.image} is "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
    return resize_pair(rgb, cmap.apply(ids), size)


@dataclass
class ScanReport:
    """What :func:`scan` found: kept keys, samples without any target pixel, unreadable files."""

    source: str
    kept: list[str] = field(default_factory=list)
    no_target: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # one line each, naming the file

    def summary(self) -> str:
        s = (f"{self.source}: {len(self.kept)} samples with the target visible, {len(self.no_target)} without "
             f"(dropped)")
        return s + (f", {len(self.problems)} unreadable (skipped)" if self.problems else "")


def scan(src: Source, cmap: ClassMap, *, progress: bool = False, log=None) -> ScanReport:
    """The reference's filter: keep samples in which a target class is visible. Every image and
    label is decoded once; a corrupt or unreadable file is reported (``log(line)``) and skipped."""
    rep = ScanReport(str(src.root))
    items = src.samples()
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc=f"scanning {src.root.name}", unit="img", leave=False)
    for s in items:
        try:
            rgb, lab = load_sample(src, s, cmap)
        except ImageReadError as e:
            rep.problems.append(str(e))
            if log:
                log(f"skipped: {e}")
            continue
        has = (lab > 0) & (lab != IGNORE)
        (rep.kept if has.any() else rep.no_target).append(s.key)
    return rep


def write_prepared(src: Source, keys: Sequence[str], cmap: ClassMap, out: str | os.PathLike, size=None,
                   *, mask_value: int = 255) -> Path:
    """Write the reference's prepared format as a ``folder`` source: ``images/KEY.png`` and 8-bit
    greyscale ``masks/KEY.png`` (target pixels = ``mask_value`` for one target, else k), with a
    ``classes.yaml``; atomic per file. Void (ignored) pixels stay void: written as 255, or as 127
    when ``mask_value`` is 255, and listed under ``ignore:`` in ``classes.yaml``."""
    from sim.io.atomic import atomic_save_png, atomic_write_bytes

    out = Path(out)
    binary = cmap.num_classes == 2
    void = IGNORE if not binary or mask_value != IGNORE else 127
    if binary and mask_value in (0, void):
        raise ConfigError(None, "mask_value", f"expected an id other than 0 (background) and {void} (void), got {mask_value}")
    for k in keys:
        rgb, lab = load_sample(src, src.sample(k), cmap, size)
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", k)
        if binary:
            lab = np.where(lab == IGNORE, void, np.where(lab == 1, mask_value, 0)).astype(np.uint8)
        atomic_save_png(out / "images" / f"{name}.png", np.ascontiguousarray(rgb))
        atomic_save_png(out / "masks" / f"{name}.png", np.ascontiguousarray(lab))
    ids = {t: [mask_value if binary else i + 1] for i, t in enumerate(cmap.targets)}
    import yaml
    atomic_write_bytes(out / "classes.yaml", yaml.safe_dump({"classes": ids, "ignore": [void]}, sort_keys=True).encode())
    return out


# ---------------------------------------------------------------------------------------------
# torch dataset
# ---------------------------------------------------------------------------------------------
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


class SegDataset:
    """A torch-style dataset over mixer items: ``items`` are (domain, key) pairs, ``sources`` maps
    a domain to its :class:`Source` and ``cmaps`` to its :class:`ClassMap`. Returns
    (image float32 (3, H, W) normalised, label int64 (H, W)). ``cache``: keep the decoded, resized
    arrays in memory (uint8). Flip augmentation, when on, is decided by the trainer (``flip``
    argument of :meth:`get`) so that it stays tied to the trainer's seeded generator."""

    def __init__(self, items, sources: dict, cmaps: dict, size, *, cache: bool = True):
        self.items = list(items)
        self.sources = sources
        self.cmaps = cmaps
        self.size = tuple(size) if size is not None else None
        self.cache = {} if cache else None

    def __len__(self) -> int:
        return len(self.items)

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if self.cache is not None and i in self.cache:
            return self.cache[i]
        dom, key = self.items[i]
        src = self.sources[dom]
        r = load_sample(src, src.sample(key), self.cmaps[dom], self.size)
        if self.cache is not None:
            self.cache[i] = r
        return r

    def get(self, i: int, flip: bool = False):
        import torch

        rgb, lab = self.arrays(i)
        if flip:
            rgb, lab = rgb[:, ::-1], lab[:, ::-1]
        x = (rgb.astype(np.float32) / 255.0 - MEAN) / STD
        return (torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))),
                torch.from_numpy(np.ascontiguousarray(lab).astype(np.int64)))

    def __getitem__(self, i):
        if isinstance(i, tuple):
            return self.get(*i)
        return self.get(i)
