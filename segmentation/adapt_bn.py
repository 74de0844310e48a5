"""AdaBN (Li et al. 2016, "Revisiting batch normalization for practical domain adaptation"):
re-estimate every batch-norm layer's statistics of a trained model on *unlabeled* images of the
target domain, keep every learned weight. ``simgen seg adapt-bn --run RUN --images SPEC --out NEW``.

Labels are never read: :func:`image_paths` lists image files only (it never opens a
:class:`~segmentation.data.Source`, whose samples pair an image with its label), and
:func:`load_images` decodes exactly those files. ``SPEC`` is one of

* a text file: one image path per line (relative to the file's folder; ``#`` comments);
* a simgen dataset folder (``dataset.json``): every frame's camera ``rgb.png``;
* a folder with an ``images/`` subfolder (the ``folder`` source layout): the files in ``images/``;
* any other folder: the image files directly in it.

The statistics (:func:`adapt_bn_stats`) are exact: layer by layer in execution order, the mean
and unbiased variance per channel of the layer's input over every pixel of every image (batch x
height x width), with all earlier layers already adapted and the network in inference mode
(no dropout, no flips). Images are resized (bilinear) to the run's ``data.size`` and normalised
as in training. The new run folder (written atomically: temp folder, then rename) holds the
source run's config and selection, the adapted ``checkpoint.pt`` (``seg eval --run`` works on it),
``adapt_bn.json`` (the source checkpoint's sha256, every image's path and sha256, the layers)
and ``metrics.json`` with the validation (and test) scores of the adapted model.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from sim.errors import ConfigError
from sim.io.dataset_index import sha256_file

from .data import IMAGE_EXTS, MEAN, STD, _read_rgb

__all__ = ["image_paths", "load_images", "adapt_bn_stats", "adapt_run", "ADAPT_FILE"]

ADAPT_FILE = "adapt_bn.json"
_SAME = ("source_checkpoint_sha256", "images", "size", "layers_scope")  # what makes two adaptations the same
FLAG = "--images"


def image_paths(spec: str | os.PathLike, *, flag: str = FLAG) -> list[Path]:
    """The image files named by ``spec`` (see the module docstring), in a fixed order. Only image
    paths are listed: no label file is opened, looked up or required."""
    p = Path(spec)
    if p.is_file():
        base = p.parent
        out = []
        for n, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            q = Path(s) if Path(s).is_absolute() else base / s
            if not q.is_file():
                raise ConfigError(str(p), f"line {n}", f"expected an existing image file, got {s!r}")
            out.append(q)
    elif p.is_dir() and (p / "dataset.json").is_file():
        import sim.dataset

        ds = sim.dataset.open(p)
        try:
            cam = ds._first("camera")
        except KeyError:
            raise ConfigError(None, flag, f"expected a dataset with a camera, got {p} (no camera)") from None
        out = [f.camera(cam).path("rgb.png") for f in ds if cam in f.sensors and "rgb.png" in f.camera(cam)]
    elif p.is_dir():
        d = p / "images" if (p / "images").is_dir() else p
        out = sorted(q for q in d.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_EXTS)
    else:
        raise ConfigError(None, flag, f"expected an image list file or a folder of images, got {str(spec)!r} "
                          "(does not exist)")
    if len(out) < 2:
        raise ConfigError(None, flag, f"expected at least 2 images (batch-norm variance over the pooled 1x1 "
                          f"features needs 2), got {len(out)} in {str(spec)!r}")
    return out


def load_images(paths, size) -> np.ndarray:
    """(N, 3, H, W) float32: each image read as RGB, resized bilinearly to ``size`` = (height,
    width) and normalised exactly as the training loader does (:class:`~segmentation.data.SegDataset`)."""
    from PIL import Image

    h, w = int(size[0]), int(size[1])
    out = np.empty((len(paths), 3, h, w), np.float32)
    for i, path in enumerate(paths):
        rgb = _read_rgb(Path(path))
        if rgb.shape[:2] != (h, w):
            rgb = np.asarray(Image.fromarray(rgb).resize((w, h), Image.BILINEAR))
        out[i] = ((rgb.astype(np.float32) / 255.0 - MEAN) / STD).transpose(2, 0, 1)
    return out


class _Stop(Exception):
    pass


def _combine(acc, x64):
    """Chan et al.'s pairwise update of (count, mean, M2) per channel with a (N, C, ...) float64 batch."""
    dims = [0] + list(range(2, x64.dim()))
    n = x64.numel() // x64.shape[1]
    mean = x64.mean(dim=dims)
    m2 = ((x64 - mean.view(1, -1, *([1] * (x64.dim() - 2)))) ** 2).sum(dim=dims)
    if acc is None:
        return n, mean, m2
    na, ma, m2a = acc
    tot = na + n
    delta = mean - ma
    return tot, ma + delta * (n / tot), m2a + m2 + delta ** 2 * (na * n / tot)


def _set_stats(bn, acc) -> None:
    import torch

    n, mean, m2 = acc
    with torch.no_grad():
        bn.running_mean.copy_(mean.to(bn.running_mean.dtype))
        bn.running_var.copy_((m2 / max(n - 1, 1)).to(bn.running_var.dtype))
        if bn.num_batches_tracked is not None:
            bn.num_batches_tracked.fill_(1)


SCOPES = ("all", "encoder")  # which batch-norm layers are re-estimated (--layers)


def _bn_layers(model, scope: str) -> list:
    import torch

    root = model.encoder if scope == "encoder" else model
    return [m for m in root.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


def adapt_bn_stats(model, images: np.ndarray, *, chunk: int = 64, device="cpu", scope: str = "all") -> int:
    """Replace the running mean / variance of every batch-norm layer of ``model`` by AdaBN's:
    the per-channel mean and unbiased variance of the layer's input over all ``images`` ((N, 3,
    H, W), normalised), layer by layer in execution order, earlier layers already adapted, the
    model in eval mode. One pass when all images fit in one ``chunk``; otherwise one (truncated)
    pass per layer. ``scope``: ``all`` layers (AdaBN) or only the ``encoder``'s (the decoder and
    head keep the statistics they were trained with). Returns the number of layers adapted;
    weights are not touched."""
    import torch

    if scope not in SCOPES:
        raise ConfigError(None, "--layers", f"expected one of {', '.join(SCOPES)}, got {scope!r}")
    bns = _bn_layers(model, scope)
    if not bns:
        return 0
    model.eval()
    x_all = torch.from_numpy(np.ascontiguousarray(images))
    chunks = [x_all[i:i + chunk] for i in range(0, len(x_all), max(1, int(chunk)))]
    hooks = []
    try:
        if len(chunks) == 1:  # the whole set in one batch: each layer is adapted when the pass reaches it
            seen: list = []

            def pre(mod, args):
                if mod in seen:
                    raise RuntimeError("a batch-norm layer ran twice in one forward pass: AdaBN needs one visit")
                seen.append(mod)
                _set_stats(mod, _combine(None, args[0].detach().double()))

            hooks = [b.register_forward_pre_hook(pre) for b in bns]
            with torch.no_grad():
                model(chunks[0].to(device))
            done = len(seen)
        else:
            order: list = []
            hooks = [b.register_forward_pre_hook(lambda mod, args: order.append(mod) if mod not in order else None)
                     for b in bns]
            with torch.no_grad():
                model(chunks[0][:2].to(device))  # the execution order
            for h in hooks:
                h.remove()
            hooks = []
            for bn in order:
                acc = [None]

                def pre(mod, args, acc=acc):
                    acc[0] = _combine(acc[0], args[0].detach().double())
                    raise _Stop

                h = bn.register_forward_pre_hook(pre)
                try:
                    with torch.no_grad():
                        for c in chunks:
                            try:
                                model(c.to(device))
                            except _Stop:
                                pass
                finally:
                    h.remove()
                _set_stats(bn, acc[0])
            done = len(order)
    finally:
        for h in hooks:
            h.remove()
    return done


def own_adapt_folder(p: Path) -> bool:
    """An ``adapt-bn`` output (its ``adapt_bn.json`` is there)."""
    return (p / ADAPT_FILE).is_file()


def adapt_run(run: str | os.PathLike, images: str | os.PathLike, out: str | os.PathLike, *, chunk: int = 64,
              scope: str = "all", eval_test: bool = True, device: str | None = None, overwrite: bool = False,
              progress: bool = False, log=print) -> dict:
    """AdaBN on a finished segmentation run: a new run folder ``out`` with the adapted model and
    its metrics (see the module docstring). Returns the new ``metrics.json`` content. An ``out``
    already holding this very adaptation (same source checkpoint and images) is left as it is."""
    import torch

    from sim.io.atomic import atomic_dir, atomic_write_bytes, atomic_write_csv, atomic_write_json
    from sim.io.mixing import Selection
    from sim.io.outdir import WriterLock, check_out
    from sim.torch_io import torch_bytes

    from .metrics import evaluate
    from .model import build_model
    from .run_files import eval_row, load_run_checkpoint, plain
    from .train import RunConfig, _device
    from .data import ClassMap, SegDataset, open_source

    run, out = Path(run), Path(out)
    cj, ck, mj = run / "config.json", run / "checkpoint.pt", run / "metrics.json"
    if not cj.is_file() or not ck.is_file() or not mj.is_file():
        raise ConfigError(None, "--run", f"expected a finished seg train run folder (config.json, checkpoint.pt, "
                          f"metrics.json), got {str(run)!r}")
    if own_adapt_folder(run):
        raise ConfigError(None, "--run", f"expected a trained run, got {str(run)!r} (already batch-norm adapted)")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 2:
        raise ConfigError(None, "--chunk", f"expected an integer >= 2, got {chunk!r}")
    if scope not in SCOPES:
        raise ConfigError(None, "--layers", f"expected one of {', '.join(SCOPES)}, got {scope!r}")
    cfg = RunConfig.from_dict(json.loads(cj.read_text(encoding="utf-8")), str(cj))
    paths = image_paths(images)
    from sim.budget import check_memory  # load_images holds them all as float32: estimated before
    h, w = (int(v) for v in cfg.data.size)
    check_memory(4.0 * len(paths) * 3 * h * w, None, FLAG, "images (float32 at the run's data.size)",
                 f"{len(paths)} images of {h} x {w} px")
    which = "every batch-norm layer" if scope == "all" else "the encoder's batch-norm layers"
    record = {"method": f"AdaBN (Li et al. 2016): the statistics of {which} from the images below, "
                        "no labels read, all weights kept",
              "source_run": str(run), "source_checkpoint_sha256": sha256_file(ck),
              "images_spec": str(images), "count": len(paths), "size": list(cfg.data.size), "layers_scope": scope,
              "images": [{"path": str(p), "sha256": sha256_file(p)} for p in paths]}
    state = check_out(out, command="seg adapt-bn", own=own_adapt_folder, overwrite=overwrite)
    if state == "own":
        old = json.loads((out / ADAPT_FILE).read_text(encoding="utf-8"))
        same = {k: old.get(k) for k in _SAME} == {k: record[k] for k in _SAME}
        if same and (out / "metrics.json").is_file():
            return json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        if not overwrite:
            raise ConfigError(None, "--out", f"expected a new folder or this same adaptation, got {str(out)!r} "
                              "(another adaptation; use another --out folder, or --overwrite)")
    # the evaluation splits: their sources opened (not scanned: no label outside val/test is read)
    sel = Selection.load(run)
    test_dom = "test" if cfg.data.test is not None else "real"
    evald = {"val": [(it.domain, it.key) for it in sel.val], "test": [(test_dom, it.key) for it in sel.test]}
    specs = {"real": cfg.data.real, "sim": cfg.data.sim, "test": cfg.data.test}
    sources, cmaps = {}, {}
    for dom in sorted({d for items in evald.values() for d, _ in items}):
        sources[dom] = open_source(specs[dom], source=str(cj), field_name=f"data.{dom}")
        cmaps[dom] = ClassMap.for_source(sources[dom], cfg.data.target)
    leak = {p.resolve() for p in paths} & {sources[d].sample(k).image.resolve()
                                           for split in evald.values() for d, k in split}
    if leak:
        raise ConfigError(None, FLAG, f"expected images outside the run's validation and test splits, got "
                          f"{len(leak)} of them (first: {sorted(leak)[0]})")
    dev = _device(device or cfg.train.device)
    names = ClassMap(cfg.data.target, [[0]] * len(cfg.data.target)).names
    model = build_model(cfg.model.encoder, len(names), seed=cfg.seed, log=lambda s: None)
    src_state = load_run_checkpoint(ck)
    model.load_state_dict(src_state["model"])
    model = model.to(dev)
    layers = adapt_bn_stats(model, load_images(paths, cfg.data.size), chunk=chunk, device=dev, scope=scope)
    record.update(layers=layers, chunk=chunk)
    log(f"AdaBN: statistics of {layers} batch-norm layers ({scope}) from {len(paths)} unlabeled images ({images})")
    src_metrics = json.loads(mj.read_text(encoding="utf-8"))
    metrics = {k: v for k, v in src_metrics.items() if k not in ("val", "test")}
    metrics["adapt_bn"] = {k: v for k, v in record.items() if k != "images"}
    metrics["source_metrics"] = {s: {"miou": src_metrics[s]["miou"], "iou": src_metrics[s]["iou"]}
                                 for s in ("val", "test") if isinstance(src_metrics.get(s), dict)}
    rows = []
    for split in ("val", "test"):
        if not evald[split] or (split == "test" and not eval_test):
            continue
        ds = SegDataset(evald[split], sources, cmaps, cfg.data.size)
        m = evaluate(model, ds, len(names), batch=cfg.train.batch, device=dev, progress=progress, desc=split)
        metrics[split] = m
        rows.append(eval_row(src_state.get("step", 0), split, m, names))
        log(f"{split}: mIoU {m['miou']:.4f}, " + ", ".join(f"{n} IoU {v if v is None else round(v, 4)}"
                                                           for n, v in zip(names, m["iou"])))
    new_state = dict(src_state)
    new_state["model"] = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    new_state["eval_rows"] = rows
    new_state["adapt_bn"] = record
    data = torch_bytes(new_state)  # contents-only bytes, as segmentation.train writes its checkpoints
    with WriterLock(out, "seg adapt-bn"), atomic_dir(out, overwrite=True) as tmp:
        for name in ("config.json", "selection.json", "train.txt", "val.txt", "test.txt", "train_log.csv"):
            if (run / name).is_file():
                shutil.copyfile(run / name, tmp / name)
        src_log = (run / "train.log").read_text(encoding="utf-8") if (run / "train.log").is_file() else ""
        atomic_write_bytes(tmp / "train.log", (src_log + f"AdaBN (seg adapt-bn) from {run}: {layers} batch-norm "
                           f"layers re-estimated on {len(paths)} unlabeled images; labels not read\n").encode())
        atomic_write_bytes(tmp / "checkpoint.pt", data)
        atomic_write_csv(tmp / "eval.csv", rows, ["step", "split", "images", "miou"] + [f"iou_{n}" for n in names])
        atomic_write_json(tmp / ADAPT_FILE, record)
        atomic_write_json(tmp / "metrics.json", plain(metrics))
    return plain(metrics)
