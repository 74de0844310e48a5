"""Real frames into simgen formats: a ScanBatch and a dataset folder."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ...errors import ConfigError
from ...sensors.spec import LidarSpec
from .frames import RealFrame, RealSequence
from .projection import project_points
from .revisit import RevisitSplit


def to_scan_batch(frames: Sequence[RealFrame], spec: LidarSpec | None = None):
    """Project frames into one :class:`~sim.scan.ScanBatch` (poses: the frames' or identity;
    normals 0; instance 0 unless the frames carry instances)."""
    from ...scan import ScanBatch

    frames = list(frames)
    if not frames:
        raise ConfigError(None, "frames", "no frames")
    spec = spec or frames[0].spec
    H, W = spec.shape
    N = len(frames)
    rng = np.zeros((N, H, W), np.float32)
    pts = np.zeros((N, H, W, 3), np.float32)
    inten = np.zeros((N, H, W), np.float32)
    lab = np.zeros((N, H, W), np.uint16)
    inst = np.zeros((N, H, W), np.uint32)
    poses = np.tile(np.eye(4), (N, 1, 1))
    for k, f in enumerate(frames):
        pan = project_points(spec, f.points, intensity=f.intensity, label=f.label)
        rng[k], pts[k] = pan.range, pan.xyz
        if pan.intensity is not None:
            inten[k] = np.clip(pan.intensity, 0, 1)
        if pan.label is not None:
            lab[k] = pan.label.astype(np.uint16)
        if f.instance is not None:
            ii = np.zeros(H * W, np.uint32)
            v = pan.index.ravel() >= 0
            ii[v] = np.asarray(f.instance).reshape(-1)[pan.index.ravel()[v]]
            inst[k] = ii.reshape(H, W)
        if f.pose is not None:
            poses[k] = f.pose
    return ScanBatch(spec=spec, poses=poses, range=rng, points=pts, normal=np.zeros_like(pts), intensity=inten,
                     label=lab, instance=inst, hit=rng > 0, seed=0)


def import_real(seq: RealSequence, out: str | os.PathLike, *, sensor: str = "lidar", overwrite: bool = False,
                progress: bool = True, split: RevisitSplit | Mapping[str, Sequence[int]] | None = None) -> Path:
    """Write a real sequence as a simgen dataset folder (one LiDAR ``sensor``), so
    ``sim.dataset.open`` and the trainers read it like simulated data. Frames without a pose get
    the identity; the dataset's ``config.real`` records the source. Resumable like generation.

    ``split``: a :class:`RevisitSplit` (sequences ``gallery`` and ``query``) or a mapping of
    sequence name -> frame indices of ``seq`` (disjoint) writes those sequences, in that order,
    each frame recording its ``source_index``; default: all frames as one sequence ``seq.name``.
    """
    from ...rigtypes import Rig, RigSensor
    from ...layers import LayerTable
    from ..dataset import DatasetWriter
    from ..lidar_export import scan_files

    if split is None:
        plan = [(seq.name, k, k) for k in range(len(seq))]
    else:
        groups = split.sequences() if isinstance(split, RevisitSplit) else split
        plan, seen = [], set()
        for sname, idx in groups.items():
            for j, k in enumerate(np.asarray(idx, np.int64).reshape(-1).tolist()):
                if not 0 <= k < len(seq):
                    raise ConfigError(None, f"split.{sname}", f"frame {k} is not in the sequence ({len(seq)} frames)")
                if k in seen:
                    raise ConfigError(None, f"split.{sname}", f"frame {k} is in more than one sequence")
                seen.add(k)
                plan.append((str(sname), j, k))
        if not plan:
            raise ConfigError(None, "split", "no frames selected")
    spec = seq.spec
    rig = Rig([RigSensor(sensor, "lidar", spec, np.eye(4), ())], name="real")
    config = {"mode": "real", "source": seq.source, "frames": len(plan)}
    if split is not None:
        config["split"] = split.to_json() if isinstance(split, RevisitSplit) else \
            {"method": "given", "sequences": {str(n): len(v) for n, v in groups.items()}}
    header = {"scene": {"name": f"real:{seq.name}", "seed": 0, "source": seq.source},
              "seed": 0, "mode": "real", "config": config,
              "rig": rig.to_json(), "layers": LayerTable.builtin().to_json()}
    cfg = dict(header["config"])
    cfg.pop("frames")
    w = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite,
                      command="dataset import-real", frames=len(plan))  # the writer lock (sim.io.outdir)
    try:
        _import_frames(w, seq, spec, plan, split, sensor, progress)
    finally:
        w.close()
    return Path(out)


def _import_frames(w, seq, spec, plan, split, sensor: str, progress: bool) -> None:
    from ..lidar_export import scan_files

    it = range(len(plan))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="importing", unit="frame")
    for n in it:
        sname, j, k = plan[n]
        key = {"sequence": sname, "sequence_index": j}
        if split is not None:
            key["source_index"] = k
        if w.existing(n, key) is not None:
            continue
        f = seq[k]
        sb = to_scan_batch([f], spec)
        files = {f"{sensor}/{m}": b for m, b in scan_files(sb, 0, seed=0, extra_meta={"real": {
            "source": f.meta.get("file", seq.source), "points_in": int(len(f.points))}}).items()}
        pose = sb.poses[0]
        w.write_frame(n, {**key, "timestamp_s": float(f.timestamp if f.timestamp is not None else k),
                          "pose": pose.tolist(), "pose_noisy": None,
                          "sensors": {sensor: {"kind": "lidar", "dir": f"frames/{n:06d}/{sensor}",
                                               "world_from_sensor": pose.tolist(), "returns": int(sb.hit[0].sum())}},
                          "state": {}}, files)
    stats = {"frames": len(plan)}
    if split is not None:
        names = [q[0] for q in plan]
        stats["sequences"] = {sname: names.count(sname) for sname in dict.fromkeys(names)}
    w.finish(len(plan), stats=stats)
