"""Segmentation metrics: the confusion matrix over labelled pixels (``IGNORE`` skipped), per-class
IoU from it, and :func:`evaluate` (IoU, mIoU, pixel accuracy of a model on a dataset)."""
from __future__ import annotations

import numpy as np

from .data import IGNORE, SegDataset

__all__ = ["confusion_matrix", "iou_from_confusion", "evaluate"]


def confusion_matrix(pred, target, num_classes: int, ignore_index: int = IGNORE):
    """(C, C) int64 torch confusion matrix, rows = true class, columns = prediction."""
    import torch

    pred = pred.reshape(-1)
    target = target.reshape(-1)
    ok = target != ignore_index
    idx = target[ok].to(torch.int64) * num_classes + pred[ok].to(torch.int64)
    return torch.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def iou_from_confusion(cm) -> np.ndarray:
    """Per-class IoU = TP / (TP + FP + FN); NaN for a class absent from both truth and prediction."""
    cm = np.asarray(cm, np.float64)
    tp = np.diag(cm)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, tp / np.where(denom > 0, denom, 1), np.nan)


def evaluate(model, ds: SegDataset, num_classes: int, *, batch: int = 8, device=None, amp: bool = True,
             progress: bool = False, desc: str = "eval") -> dict:
    """Per-class IoU and mIoU of ``model`` on ``ds`` (one confusion matrix over all pixels)."""
    import torch

    device = device or next(model.parameters()).device
    was = model.training
    model.eval()
    cm = torch.zeros(num_classes, num_classes, dtype=torch.int64)
    idx = range(0, len(ds), batch)
    if progress:
        from tqdm import tqdm
        idx = tqdm(idx, desc=desc, unit="batch", leave=False)
    with torch.no_grad():
        for b in idx:
            xs, ys = zip(*(ds.get(i) for i in range(b, min(b + batch, len(ds)))))
            x = torch.stack(xs).to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp and device.type == "cuda"):
                out = model(x)
            cm += confusion_matrix(out.argmax(1).cpu(), torch.stack(ys), num_classes)
    model.train(was)
    iou = iou_from_confusion(cm.numpy())
    return {"iou": [None if np.isnan(v) else float(v) for v in iou],
            "miou": float(np.nanmean(iou)) if np.any(~np.isnan(iou)) else None,
            "pixel_accuracy": float(np.trace(cm.numpy()) / max(1, cm.sum().item())), "images": len(ds),
            "confusion": cm.tolist()}
