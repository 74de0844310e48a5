"""The files of a training run folder besides the model itself: ``train.log`` (held back until the
run is accepted), the checkpoint reader, ``eval.csv`` rows and ``metrics.json``'s plain values.
The folder layout is in :mod:`segmentation.train`."""
from __future__ import annotations

import math
from pathlib import Path

__all__ = ["RunLog", "load_run_checkpoint", "eval_row", "plain"]


class RunLog:
    """train.log; lines logged before :meth:`start` (while the run is still being checked) are
    kept in memory, so a refused run writes nothing."""

    def __init__(self, path: Path, echo: bool):
        self.path = path
        self.echo = echo
        self._held: list[str] | None = []

    def start(self) -> None:
        held, self._held = self._held or [], None
        if held:
            with open(self.path, "a", encoding="utf-8") as f:
                f.writelines(held)

    def __call__(self, line: str) -> None:
        text = line.rstrip("\n") + "\n"
        if self._held is not None:
            self._held.append(text)
        else:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(text)
        if self.echo:
            from tqdm import tqdm
            tqdm.write(line)


def load_run_checkpoint(path: Path) -> dict:
    """checkpoint.pt as a dict; a truncated or damaged file is a one-line error naming it."""
    from sim.checkpoint import load_checkpoint

    return load_checkpoint(path, required="model", restart="restart the run from step 0",
                           not_ours="not a simgen segmentation checkpoint (no 'model' state)")


def eval_row(step: int, split: str, m: dict, names: list[str]) -> dict:
    """One ``eval.csv`` row from :func:`segmentation.metrics.evaluate`'s result (``iou_<class>`` columns)."""
    r = {"step": step, "split": split, "images": m["images"], "miou": m["miou"]}
    for n, v in zip(names, m["iou"]):
        r[f"iou_{n}"] = v
    return r


def plain(o: object) -> object:
    """``o`` with tuples as lists and non-finite floats as None (strict JSON for ``metrics.json``)."""
    if isinstance(o, dict):
        return {k: plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
