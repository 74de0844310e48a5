"""The output-folder policy, writer lock and fault behaviour of issue 14 (sim.io.outdir).

Refusals are in the table-driven suite (tests/bad_inputs/cases_output.py); here: what --overwrite
and resume do, faults injected at the write call (ENOSPC, EROFS) mid generation and mid training
followed by a resume to the same bytes, two writers on one --out, and a writer killed with
SIGKILL whose stale lock the next run takes over.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sim.errors import SimgenError

HERE = Path(__file__).resolve().parent


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file (hidden, temp and stale files included)."""
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run(argv, capsys):
    from sim.cli import main

    capsys.readouterr()
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, [l for l in cap.err.splitlines() if l.strip()]


def leftovers(parent: Path) -> list[str]:
    """Temp, staging, old and lock files an interrupted or finished write left in ``parent``."""
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(".") or ".tmp-" in p.name
                  or ".old-" in p.name)


def failing_write_bytes(after: int, err: int):
    """A ``Path.write_bytes`` that fails with ``err`` on call ``after + 1`` (writing half the
    data first, as a full disk does), then works again once ``state["armed"]`` is cleared."""
    real = pathlib.Path.write_bytes
    state = {"calls": 0, "armed": True}

    def write_bytes(self, data):
        state["calls"] += 1
        if state["armed"] and state["calls"] > after:
            with open(self, "wb") as f:
                f.write(bytes(data)[: len(data) // 2])
            raise OSError(err, os.strerror(err), str(self))
        return real(self, data)

    return write_bytes, state


# -- generation -----------------------------------------------------------------------------
def gen(out, **kw):
    sys.path.insert(0, str(HERE))
    from test_dataset import RIG, make_town

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    rig = {**RIG, "sensors": [RIG["sensors"][0]]}  # the 16 x 256 LiDAR only: fast
    args = dict(frames=4, seed=5, capture={"mode": "distance", "interval": 4.0}, progress=False, backend="embree",
                batch=2)
    args.update(kw)
    return generate(make_town(), "drive", rig_from_dict(rig), out=out, **args)


@pytest.fixture(scope="module")
def ref_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("ref") / "ds"
    gen(root)
    return root


def test_enospc_during_overwrite_keeps_old_then_resume_is_byte_identical(tmp_path, ref_ds, monkeypatch):
    out = tmp_path / "ds"
    gen(out, seed=9)  # a dataset of another config that --overwrite will replace
    old = tree(out)
    per_frame = sum(len(f) for _, _, f in os.walk(ref_ds / "frames" / "000000"))  # write calls per frame
    write_bytes, state = failing_write_bytes(after=2 * per_frame + 3, err=errno.ENOSPC)  # dies in frame 2 of 4
    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    with pytest.raises(OSError) as e:
        gen(out, overwrite=True)
    assert e.value.errno == errno.ENOSPC
    assert tree(out) == old, "the old dataset is untouched until the new one is complete"
    staged = tmp_path / ".ds.simgen-new"
    assert [p.name for p in (staged / "frames").iterdir()] and not [
        p for p in (staged / "frames").iterdir() if ".tmp-" in p.name], "no half-written frame stays behind"
    assert not (tmp_path / ".ds.lock").exists(), "the lock is released on the error"
    state["armed"] = False  # space freed: the same command resumes the staged dataset, then swaps it in
    gen(out, overwrite=True)
    assert tree(out) == tree(ref_ds)
    assert leftovers(tmp_path) == []


def test_enospc_is_one_line_and_the_same_command_resumes(tmp_path, capsys, monkeypatch):
    argv = ["lidar", "--scene", "yard", "--sensor", "os1-64", "--columns", "512", "--out", tmp_path / "scan"]
    write_bytes, state = failing_write_bytes(after=3, err=errno.ENOSPC)
    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    code, _, err = run(argv, capsys)
    assert code == 2 and len(err) == 1 and "no space left on the device" in err[0] and "re-run" in err[0], err
    assert sorted(os.listdir(tmp_path)) == [], "no half-written scan, temp folder or lock"
    write_bytes, state = failing_write_bytes(after=0, err=errno.EROFS)
    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    code, _, err = run(argv, capsys)
    assert code == 2 and len(err) == 1 and "read-only" in err[0], err
    assert sorted(os.listdir(tmp_path)) == []
    monkeypatch.undo()
    code, _, err = run(argv, capsys)
    assert code == 0, err
    assert (tmp_path / "scan" / "range.npy").is_file()


def test_unwritable_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import sim.io.outdir as od

    monkeypatch.setattr(od.os, "access", lambda p, mode: False)
    code, _, err = run(["generate", "--scene", "yard", "--frames", "1", "--out", tmp_path / "x" / "ds"], capsys)
    assert code == 2 and len(err) == 1 and f"cannot write in {tmp_path}" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_fewer_frames_is_refused_not_shrunk(tmp_path, ref_ds, capsys):
    import shutil

    out = tmp_path / "ds"
    shutil.copytree(ref_ds, out)
    before = tree(tmp_path)
    with pytest.raises(SimgenError, match=r"holds a dataset of 4 frames and this run asks for 2; re-run with "
                                          r"--frames 4 or more"):
        gen(out, frames=2)
    assert tree(tmp_path) == before
    gen(out, frames=2, overwrite=True)  # asked for explicitly: replaced (atomically) by the smaller one
    from sim.io.dataset import open as open_ds, verify
    assert len(open_ds(out)) == 2 and verify(out).ok and not verify(out).notes
    assert leftovers(tmp_path) == []


def test_generate_overwrite_replaces_an_unrelated_folder(tmp_path, ref_ds, capsys):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(SimgenError, match="notes.txt"):
        gen(out)
    assert tree(out) == {"notes.txt": hashlib.sha256(b"mine").hexdigest()}
    gen(out, overwrite=True)
    assert tree(out) == tree(ref_ds) and leftovers(tmp_path) == []


# -- the writer lock ------------------------------------------------------------------------
HOLDER = textwrap.dedent("""
    import sys, time
    from sim.io.outdir import WriterLock
    lock = WriterLock(sys.argv[1], "generate").acquire()
    print("locked", flush=True)
    time.sleep(120)
""")

KILLER = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {here!r})
    import sim.io.dataset as D
    from test_outdir import gen
    real = D.DatasetWriter.write_frame
    calls = [0]
    def write_frame(self, index, record, files):
        calls[0] += 1
        if calls[0] > 2:
            os.kill(os.getpid(), signal.SIGKILL)  # kill -9 in the middle of the run
        return real(self, index, record, files)
    D.DatasetWriter.write_frame = write_frame
    gen({out!r})
""")


def test_second_writer_is_refused_naming_the_holder_and_a_killed_holder_is_taken_over(tmp_path, capsys):
    import socket

    from sim.io.outdir import WriterLock, lock_path

    out = tmp_path / "ds"
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        code, _, err = run(["generate", "--scene", "yard", "--frames", "1", "--quiet", "--out", out], capsys)
        assert code == 2 and len(err) == 1, err
        assert f"is being written by pid {p.pid} on host {socket.gethostname()} (simgen generate" in err[0]
        assert not out.exists()
        with pytest.raises(SimgenError, match=f"pid {p.pid}"):
            WriterLock(out, "generate").acquire()
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    holder = json.loads(lock_path(out).read_text())
    assert holder["pid"] == p.pid, "kill -9 leaves the lock file behind"
    lock = WriterLock(out, "generate").acquire()  # ... and it is stale: taken over
    assert lock.stale["pid"] == p.pid
    assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()
    lock.release()
    assert not lock_path(out).exists()


def test_kill9_mid_generation_leaves_a_stale_lock_and_the_rerun_resumes(tmp_path, ref_ds, capfd):
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "-c", KILLER.format(here=str(HERE), out=str(out))], capture_output=True,
                       text=True, timeout=300, env={**os.environ, "SIMGEN_ENCODE_WORKERS": "1"})
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    lock = tmp_path / ".ds.lock"
    assert lock.is_file() and json.loads(lock.read_text())["command"] == "generate"
    assert json.loads((out / "dataset.json").read_text())["complete"] is False
    capfd.readouterr()
    gen(out)
    assert "taking over the lock left by pid" in capfd.readouterr().err
    assert tree(out) == tree(ref_ds) and leftovers(tmp_path) == []


# -- atomic replacement ---------------------------------------------------------------------
def test_atomic_dir_swap_leaves_old_or_new(tmp_path, monkeypatch):
    import sim.io.atomic as A
    import sim.io.outdir as od
    from sim.io.atomic import atomic_dir

    target = tmp_path / "scan"
    with atomic_dir(target) as t:
        (t / "a").write_text("old")

    def broken_exchange(a, b):
        raise OSError(errno.EIO, "simulated crash before the swap")

    monkeypatch.setattr(od, "exchange", broken_exchange)
    with pytest.raises(OSError):
        with atomic_dir(target) as t:
            (t / "a").write_text("new")
    assert (target / "a").read_text() == "old" and sorted(os.listdir(tmp_path)) == ["scan"]
    monkeypatch.undo()

    def crash_after_swap(path, *a, **k):
        raise KeyboardInterrupt  # killed right after the swap, before the old folder is deleted

    monkeypatch.setattr(A.shutil, "rmtree", crash_after_swap)
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(target) as t:
            (t / "a").write_text("new")
    assert (target / "a").read_text() == "new"
    monkeypatch.undo()
    with atomic_dir(target) as t:  # the next write to it cleans the leftover old folder
        (t / "a").write_text("newer")
    assert sorted(os.listdir(tmp_path)) == ["scan"]


def test_exchange_swaps_files_and_folders(tmp_path):
    from sim.io.outdir import exchange

    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x").write_text("in d")
    (tmp_path / "f").write_text("a file")
    exchange(tmp_path / "d", tmp_path / "f")
    assert (tmp_path / "d").read_text() == "a file" and (tmp_path / "f" / "x").read_text() == "in d"


# -- the policy of each command (success paths; refusals: tests/bad_inputs) ------------------
LIDAR = ["lidar", "--scene", "yard", "--sensor", "os1-64", "--columns", "512"]


def test_lidar_replaces_its_own_scan_and_overwrite_swaps_anything_else(tmp_path, capsys):
    scan = tmp_path / "scan"
    assert run([*LIDAR, "--out", scan], capsys)[0] == 0
    first = tree(scan)
    assert run([*LIDAR, "--seed", "1", "--out", scan], capsys)[0] == 0  # its own output: re-run replaces
    assert tree(scan) != first and set(tree(scan)) == set(first)
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    code, _, err = run([*LIDAR, "--out", user], capsys)
    assert code == 2 and (user / "notes.txt").read_text() == "mine"
    assert run([*LIDAR, "--overwrite", "--out", user], capsys)[0] == 0
    assert set(tree(user)) == set(first)  # replaced, not merged
    f = tmp_path / "file.bin"
    f.write_bytes(b"x")
    assert run([*LIDAR, "--overwrite", "--out", f], capsys)[0] == 0 and (f / "meta.json").is_file()
    assert leftovers(tmp_path) == []


def test_scene_export_file_policy(tmp_path, capsys):
    out = tmp_path / "yard.ply"
    assert run(["scene", "export", "yard", "--out", out], capsys)[0] == 0
    data = out.read_bytes()
    code, _, err = run(["scene", "export", "yard", "--out", out], capsys)
    assert code == 2 and "--overwrite" in err[0] and out.read_bytes() == data
    assert run(["scene", "export", "yard", "--overwrite", "--out", out], capsys)[0] == 0
    assert out.read_bytes() == data and leftovers(tmp_path) == []


def test_export_kitti_replaces_its_own_export_only(tmp_path, ref_ds, capsys):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(ref_ds, ds)
    assert run(["dataset", "export-kitti", ds], capsys)[0] == 0
    first = tree(ds / "kitti")
    assert run(["dataset", "export-kitti", ds], capsys)[0] == 0  # its own export: replaced (same bytes)
    assert tree(ds / "kitti") == first
    (ds / "kitti" / "mine.txt").write_text("a user's file inside the export")
    code, _, err = run(["dataset", "export-kitti", ds], capsys)
    assert code == 2 and "mine.txt" not in err[0] or "--overwrite" in err[0]
    assert (ds / "kitti" / "mine.txt").is_file()
    assert run(["dataset", "export-kitti", ds, "--overwrite"], capsys)[0] == 0
    assert tree(ds / "kitti") == first
    from sim.io.dataset import verify
    assert verify(ds).ok and leftovers(ds) == []


# -- damaged inputs: verify reports, readers name the file ----------------------------------
def test_verify_reports_damaged_index_instead_of_crashing(tmp_path, ref_ds):
    import shutil

    from sim.io.dataset import verify

    ds = tmp_path / "ds"
    shutil.copytree(ref_ds, ds)
    lines = (ds / "frames.jsonl").read_text().splitlines()
    (ds / "frames.jsonl").write_text("\n".join([lines[0], "[1, 2]", lines[2], lines[3][:30]]) + "\n")
    rep = verify(ds)
    text = "\n".join(rep.problems)
    assert "line 2: expected a JSON object (a frame record), got list" in text
    assert "line 4 is not valid JSON (truncated or damaged)" in text
    assert "2 frames listed, dataset.json says 4" in text
    (ds / "dataset.json").write_text("[1, 2]")
    rep = verify(ds)
    assert rep.problems == [f"{ds / 'dataset.json'}: expected a JSON object, got list"]


def test_truncated_npy_names_the_file_and_frame(tmp_path, ref_ds):
    import shutil

    from sim.dataset import open as open_ds

    ds = tmp_path / "ds"
    shutil.copytree(ref_ds, ds)
    f = ds / "frames" / "000002" / "lidar" / "range.npy"
    f.write_bytes(f.read_bytes()[:100])
    d = open_ds(ds)
    with pytest.raises(SimgenError, match=r"frames/000002/lidar/range.npy: truncated or damaged file"):
        d[2]["lidar"].range


def _seg_cfg(root, steps):
    from segmentation.train import RunConfig

    return RunConfig.from_dict({"data": {"real": str(root), "size": [32, 32]}, "mix": {"real": 4, "val_fraction": 0.25},
                                "model": {"encoder": "mobilenet_v2"},
                                "train": {"steps": steps, "batch": 2, "lr": 0.003, "checkpoint_every": 1,
                                          "eval_every": 0, "log_every": 1, "precise_bn": 0},
                                "seed": 0})


def test_erofs_mid_training_then_resume_equals_uninterrupted(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    pytest.importorskip("segmentation_models_pytorch")
    sys.path.insert(0, str(HERE))
    import sim.io.atomic as A
    from test_segmentation import make_folder

    from segmentation.train import train_run

    root = make_folder(tmp_path / "real", 7, seed=3)
    cfg = _seg_cfg(root, 2)
    train_run(cfg, tmp_path / "a", progress=False, echo=False)
    real_open = open
    calls = {"n": 0}

    def failing_open(path, mode="r", *a, **k):  # the atomic writers' open(): fail on the 2nd checkpoint
        if "w" in mode and Path(path).name.startswith(".checkpoint.pt.tmp-"):
            calls["n"] += 1
            if calls["n"] == 2:
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, mode, *a, **k)

    monkeypatch.setattr(A, "open", failing_open, raising=False)
    with pytest.raises(OSError) as e:
        train_run(cfg, tmp_path / "b", progress=False, echo=False)
    assert e.value.errno == errno.EROFS
    assert not [p for p in (tmp_path / "b").iterdir() if ".tmp-" in p.name], "no half-written file"
    monkeypatch.undo()
    train_run(cfg, tmp_path / "b", progress=False, echo=False)  # the same command resumes (from step 1)
    assert "at step 1" in (tmp_path / "b" / "train.log").read_text().split("resumed from")[1]
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert a["step"] == b["step"] == 2
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [r["loss"] for r in a["rows"]] == [r["loss"] for r in b["rows"]]  # (images_per_s is a timing)
    for name in ("selection.json", "config.json", "metrics.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    # a truncated checkpoint is one line naming it
    ck = tmp_path / "b" / "checkpoint.pt"
    ck.write_bytes(ck.read_bytes()[:1000])
    (tmp_path / "b" / "metrics.json").unlink()
    with pytest.raises(SimgenError, match=r"checkpoint.pt: damaged or truncated checkpoint"):
        train_run(cfg, tmp_path / "b", progress=False, echo=False)


def test_seg_train_unknown_encoder_writes_nothing(tmp_path, capsys):
    pytest.importorskip("segmentation_models_pytorch")
    (tmp_path / "real").mkdir()
    cfg = tmp_path / "seg.yaml"
    cfg.write_text(f"data: {{real: {tmp_path / 'real'}}}\nmix: {{real: 2}}\n")
    before = tree(tmp_path)
    code, _, err = run(["seg", "train", "--config", cfg, "--encoder", "resnet5000", "--quiet", "--out",
                        tmp_path / "runs" / "a"], capsys)
    assert code == 2 and len(err) == 1 and "resnet5000" in err[0], err
    assert tree(tmp_path) == before and not (tmp_path / "runs").exists()


def test_run_folder_overwrite_trains_beside_and_swaps_at_the_end(tmp_path):
    """What seg/placerec train, eval and sweeps do with --overwrite (sim.io.outdir.run_folder)."""
    from sim.io.outdir import run_folder

    own = lambda p: (p / "config.json").is_file()  # noqa: E731
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(SimgenError, match="notes.txt"):
        with run_folder(out, "seg train", own=own):
            pass
    with pytest.raises(KeyboardInterrupt):  # interrupted: the old folder is untouched, the new one kept
        with run_folder(out, "seg train", own=own, overwrite=True) as where:
            assert where == tmp_path / ".run.simgen-new"
            where.mkdir()
            (where / "config.json").write_text("{}")
            raise KeyboardInterrupt
    assert tree(out) == {"notes.txt": hashlib.sha256(b"mine").hexdigest()}
    with run_folder(out, "seg train", own=own, overwrite=True) as where:  # resumes the staged run
        assert (where / "config.json").is_file()
        (where / "model.pt").write_bytes(b"weights")
    assert sorted(tree(out)) == ["config.json", "model.pt"] and leftovers(tmp_path) == []
    with run_folder(out, "seg train", own=own) as where:  # its own run now: resumed in place
        assert where == out
