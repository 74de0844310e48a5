"""Bad-input rows of issue 14: the output-folder policy, output paths and damaged inputs.

Every row must be refused before anything is written (the runner hashes the whole case folder
before and after). Refusals of ``--out`` happen before the scene is loaded, so these rows are fast.
"""
from __future__ import annotations

import json
from pathlib import Path

from bad_inputs._case import BadCase

LIDAR = ("lidar", "--scene", "yard", "--sensor", "os1-64", "--columns", "512")
RENDER = ("render", "--scene", "yard", "--camera", "rgb-320x240")
GEN = ("generate", "--scene", "yard", "--frames", "2", "--quiet")
EYE = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
LIDAR_SPEC = {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16}, "columns": 64,
              "min_range": 0.3, "max_range": 80}


# -- setups ---------------------------------------------------------------------------------
def unrelated(name: str):
    """A folder ``name`` holding a user's file."""
    def setup(tmp: Path) -> None:
        (tmp / name).mkdir()
        (tmp / name / "notes.txt").write_text("my notes\n")
    return setup


def plain_file(name: str):
    def setup(tmp: Path) -> None:
        (tmp / name).write_bytes(b"a user's file\n")
    return setup


def _record(k: int) -> dict:
    return {"frame": k, "id": f"{k:06d}", "sequence": "drive", "sequence_index": k, "timestamp_s": float(k),
            "pose": EYE, "pose_noisy": None, "state": {},
            "sensors": {"lidar": {"kind": "lidar", "dir": f"frames/{k:06d}/lidar", "world_from_sensor": EYE}},
            "files": {}}


def fake_dataset(name: str = "ds", *, info=None, lines: list[str] | None = None, frames: int = 2):
    """A complete-looking simgen dataset (index only, no frame files) with ``info`` merged into
    dataset.json (a non-dict replaces it) and ``lines`` as frames.jsonl (default: valid records)."""
    def setup(tmp: Path) -> None:
        d = tmp / name
        d.mkdir()
        body = {"format": "simgen-dataset", "format_version": 1, "complete": True, "frames": frames,
                "scene": {"name": "fake"}, "rig": {"sensors": [{"name": "lidar", "type": "lidar",
                                                                "rig_from_sensor": EYE, "spec": LIDAR_SPEC}]}}
        if isinstance(info, dict):
            body.update(info)
        (d / "dataset.json").write_text(json.dumps(body if info is None or isinstance(info, dict) else info))
        recs = lines if lines is not None else [json.dumps(_record(k)) for k in range(frames)]
        (d / "frames.jsonl").write_text("".join(l + "\n" for l in recs))
    return setup


def both(*setups):
    def setup(tmp: Path) -> None:
        for s in setups:
            s(tmp)
    return setup


def seg_real(tmp: Path) -> None:
    (tmp / "real").mkdir()
    (tmp / "seg.yaml").write_text(f"data: {{real: {tmp / 'real'}}}\nmix: {{real: 2}}\n")


def garbage_checkpoint(tmp: Path) -> None:
    (tmp / "model.pt").write_bytes(b"PK\x03\x04 truncated checkpoint")


TRUNCATED_LINE = json.dumps(_record(1))[:40]

CASES = [
    # -- one output policy: refused, with what is there and --overwrite ----------------------
    BadCase("out-lidar-folder-with-user-file", "output", (*LIDAR, "--out", "{tmp}/D"),
            "already holds a folder with 1 file(s) (e.g. 'notes.txt'), not an output of simgen lidar",
            unrelated("D")),
    BadCase("out-lidar-plain-file", "output", (*LIDAR, "--out", "{tmp}/F"), "already holds a file (14 bytes)",
            plain_file("F")),
    BadCase("out-lidar-over-dataset-even-with-overwrite", "output", (*LIDAR, "--overwrite", "--out", "{tmp}/ds"),
            "never replaces a dataset, even with --overwrite", fake_dataset()),
    BadCase("out-lidar-dot", "output", (*LIDAR, "--out", "."), "is the working folder"),
    BadCase("out-lidar-dotdot", "output", (*LIDAR, "--out", ".."), "is the working folder or above it"),
    BadCase("out-lidar-under-a-file", "output", (*LIDAR, "--out", "{tmp}/F/scan"), "is a file, not a folder",
            plain_file("F")),
    BadCase("out-render-folder-with-user-file", "output", (*RENDER, "--out", "{tmp}/D"),
            "not an output of simgen render", unrelated("D")),
    BadCase("out-render-over-dataset", "output", (*RENDER, "--overwrite", "--out", "{tmp}/ds"),
            "never replaces a dataset", fake_dataset()),
    BadCase("out-scene-export-existing-folder", "output", ("scene", "export", "yard", "--out", "{tmp}/D"),
            "is a folder; name a file inside it", unrelated("D")),
    BadCase("out-scene-export-existing-folder-overwrite", "output",
            ("scene", "export", "yard", "--overwrite", "--out", "{tmp}/m.ply"), "is a folder",
            unrelated("m.ply")),
    BadCase("out-scene-export-existing-file", "output", ("scene", "export", "yard", "--out", "{tmp}/m.ply"),
            "already exists (a file (14 bytes)); use another path, or --overwrite", plain_file("m.ply")),
    BadCase("out-export-kitti-folder-with-user-file", "output",
            ("dataset", "export-kitti", "{tmp}/ds", "--out", "{tmp}/D"),
            "not an output of simgen dataset export-kitti", both(fake_dataset(), unrelated("D"))),
    BadCase("out-export-kitti-onto-its-dataset", "output",
            ("dataset", "export-kitti", "{tmp}/ds", "--overwrite", "--out", "{tmp}/ds"),
            "never replaces a dataset", fake_dataset()),
    BadCase("out-export-kitti-default-kitti-is-user-folder", "output", ("dataset", "export-kitti", "{tmp}/ds"),
            "ds/kitti already holds a folder", both(fake_dataset(), unrelated("ds/kitti"))),
    BadCase("out-generate-folder-with-user-file", "output", (*GEN, "--out", "{tmp}/D"),
            "not an output of simgen generate; use another --out folder, or --overwrite", unrelated("D")),
    BadCase("out-generate-plain-file", "output", (*GEN, "--out", "{tmp}/F"), "already holds a file",
            plain_file("F")),
    BadCase("out-generate-dot", "output", (*GEN, "--out", "."), "is the working folder"),
    BadCase("out-generate-placerec-folder-with-user-file", "output",
            ("generate-placerec", "--scene", "yard", "--frames", "2", "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen generate-placerec", unrelated("D")),
    BadCase("out-import-real-folder-with-user-file", "output",
            ("dataset", "import-real", "--folder", "{tmp}/clouds", "--sensor", "os1-64", "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen dataset import-real", both(unrelated("D"), unrelated("clouds"))),
    BadCase("out-demo-folder-with-user-file", "output", ("demo", "--frames", "1", "--out", "{tmp}/D"),
            "not an output of simgen demo", unrelated("D")),
    BadCase("out-seg-train-folder-with-user-file", "output",
            ("seg", "train", "--config", "{tmp}/seg.yaml", "--steps", "1", "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen seg train", both(seg_real, unrelated("D"))),
    BadCase("out-seg-sweep-folder-with-user-file", "output",
            ("seg", "sweep-mix", "--real", "{tmp}/real", "--real-counts", "2", "--sim-counts", "0", "--out", "{tmp}/D"),
            "not an output of simgen seg sweep-mix", both(seg_real, unrelated("D"))),
    BadCase("out-placerec-train-folder-with-user-file", "output",
            ("placerec", "train", "--data", "{tmp}/ds", "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen placerec train", both(fake_dataset(), unrelated("D"))),
    BadCase("out-placerec-eval-folder-with-user-file", "output",
            ("placerec", "eval", "--checkpoint", "{tmp}/model.pt", "--gallery", "{tmp}/ds:a", "--query", "{tmp}/ds:b",
             "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen placerec eval", both(garbage_checkpoint, unrelated("D"))),
    BadCase("out-placerec-embed-existing-folder", "output",
            ("placerec", "embed", "--checkpoint", "{tmp}/model.pt", "--data", "{tmp}/ds", "--quiet",
             "--out", "{tmp}/e.npy"), "is a folder; name a file inside it", both(garbage_checkpoint, unrelated("e.npy"))),
    BadCase("out-placerec-embed-existing-file", "output",
            ("placerec", "embed", "--checkpoint", "{tmp}/model.pt", "--data", "{tmp}/ds", "--quiet",
             "--out", "{tmp}/e.npy"), "e.npy already exists", both(garbage_checkpoint, plain_file("e.npy"))),
    BadCase("out-placerec-sweep-folder-with-user-file", "output",
            ("placerec", "sweep-mix", "--real", "{tmp}/ds", "--sim", "{tmp}/ds", "--quiet", "--out", "{tmp}/D"),
            "not an output of simgen placerec sweep-mix", both(fake_dataset(), unrelated("D"))),
    # -- damaged inputs: the message names the file (and line / frame) -----------------------
    BadCase("damaged-dataset-json-is-a-list", "damaged", ("dataset", "export-kitti", "{tmp}/ds", "--out", "{tmp}/k"),
            "dataset.json: expected a JSON object, got list", fake_dataset(info=[1, 2])),
    BadCase("damaged-frames-jsonl-line-not-an-object", "damaged",
            ("dataset", "export-kitti", "{tmp}/ds", "--out", "{tmp}/k"),
            "frames.jsonl: line 2: expected a JSON object (a frame record), got list",
            fake_dataset(lines=[json.dumps(_record(0)), "[1, 2, 3]"])),
    BadCase("damaged-frames-jsonl-truncated-line", "damaged",
            ("dataset", "preview", "{tmp}/ds", "--out", "{tmp}/p"),
            "frames.jsonl: line 2: expected a JSON frame record, got a truncated or damaged line",
            fake_dataset(lines=[json.dumps(_record(0)), TRUNCATED_LINE])),
    BadCase("damaged-frames-jsonl-cut-at-a-line-end", "damaged",
            ("dataset", "export-kitti", "{tmp}/ds", "--out", "{tmp}/k"),
            "1 frames listed, dataset.json says 2", fake_dataset(lines=[json.dumps(_record(0))])),
    BadCase("damaged-frame-record-without-pose", "damaged",
            ("dataset", "export-kitti", "{tmp}/ds", "--out", "{tmp}/k"),
            "line 1: frame record field 'pose' is missing",
            fake_dataset(frames=1, lines=[json.dumps({k: v for k, v in _record(0).items() if k != "pose"})])),
    BadCase("damaged-placerec-train-truncated-index", "damaged",
            ("placerec", "train", "--data", "{tmp}/ds", "--quiet", "--out", "{tmp}/run"),
            "frames.jsonl: line 2", fake_dataset(lines=[json.dumps(_record(0)), TRUNCATED_LINE])),
    BadCase("damaged-placerec-embed-truncated-checkpoint", "damaged",
            ("placerec", "embed", "--checkpoint", "{tmp}/model.pt", "--data", "{tmp}/ds", "--quiet",
             "--out", "{tmp}/e.npy"), "model.pt: not a placerec checkpoint", garbage_checkpoint),
]
