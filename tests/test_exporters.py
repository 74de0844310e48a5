"""Exports to the field's formats (sim.io.exporters), read back with the field's tools or an
independent parser: COCO (pycocotools self-evaluation AP = 1, < 1 after a known perturbation),
KITTI objects (a parser written here), ROS 2 bags (rosbags), PCD (pypcd4), LAS (laspy); the
one-line refusals; label statistics and previews."""
import json
import shutil
import sys

import numpy as np
import pytest

from test_dataset import make_town
from test_labelers import RIG, _town  # noqa: F401


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec
    from sim.io.dataset import open as open_dataset

    root = tmp_path_factory.mktemp("exports") / "ds"
    generate_placerec(_town(), "train,q1", root, rig=rig_from_dict(RIG), frames=2, seed=4, progress=False,
                      backend="embree", capture={"mode": "distance", "interval": 8.0},
                      pose_error={"sigma_xy_m": 0.5, "sigma_z_m": 0.1, "sigma_yaw_deg": 1.0, "tau_s": 10.0})
    return open_dataset(root)


@pytest.fixture(scope="module")
def lidar_only(tmp_path_factory):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    root = tmp_path_factory.mktemp("lidaronly") / "ds"
    rig = {**RIG, "sensors": [RIG["sensors"][0]]}
    generate(make_town(), "drive", rig_from_dict(rig), frames=1, out=root, seed=1, progress=False, backend="embree")
    return root


def _labels(f):
    from sim.labelers import read_labels
    return read_labels(f)


def test_coco_self_evaluation_is_perfect_and_a_shift_is_not(ds, tmp_path):
    pytest.importorskip("pycocotools")
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from sim.io.exporters import export

    out, _ = export("coco", ds.root, tmp_path / "coco")
    ann = out / "annotations" / "instances_cam.json"
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(ann))
    d = json.loads(ann.read_text())
    assert {c["id"] for c in d["categories"]} == {l.id for l in ds.layers if l.id}
    assert len(d["images"]) == len(ds) and all((out / "images" / im["file_name"]).is_file() for im in d["images"])
    # areas and masks: the instance.png pixels of each instance
    from pycocotools import mask as mask_util
    from sim.io.atomic import read_png
    for a in d["annotations"][:20]:
        im = gt.imgs[a["image_id"]]
        f = ds[[fr.index for fr in ds].index(im["frame"])]
        m = read_png(f["cam"].path("instance.png")) == a["instance_id"]
        assert a["area"] == m.sum() and a["iscrowd"] == 0
        np.testing.assert_array_equal(mask_util.decode(a["segmentation"]).astype(bool), m)
        rows, cols = np.nonzero(m)
        assert a["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]

    def ap(results, iou):
        with contextlib.redirect_stdout(io.StringIO()):
            dt = gt.loadRes(results)
            ev = COCOeval(gt, dt, iou)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        return ev.stats[0]

    res = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
            "segmentation": a["segmentation"], "score": 1.0} for a in d["annotations"]]
    assert len(res) >= 10
    assert ap(res, "bbox") == pytest.approx(1.0)
    assert ap([{k: v for k, v in r.items() if k != "bbox"} for r in res], "segm") == pytest.approx(1.0)
    # shift every second box right by its own width: IoU 0 for those, AP well below 1
    moved = [dict(r, bbox=[r["bbox"][0] + r["bbox"][2], *r["bbox"][1:]]) if k % 2 else r
             for k, r in enumerate(res)]
    assert ap([{k: v for k, v in r.items() if k != "segmentation"} for r in moved], "bbox") < 0.8


def _parse_kitti_label(line: str) -> dict:
    """The KITTI devkit's label format, parsed here independently of simgen."""
    t = line.split()
    assert len(t) == 15, line
    v = [float(x) for x in t[1:]]
    return {"type": t[0], "truncated": v[0], "occluded": int(v[1]), "alpha": v[2], "bbox": v[3:7],
            "dimensions": v[7:10], "location": v[10:13], "rotation_y": v[13]}


def test_kitti_objects_layout_reads_back(ds, tmp_path):
    from sim.cli import main

    out = tmp_path / "kobj"
    assert main(["dataset", "export-kitti", str(ds.root), "--objects", "--out", str(out)]) == 0
    tr = out / "training"
    index = json.loads((out / "frames.json").read_text())["frames"]
    n_obj = 0
    for k, f in enumerate(ds):
        name = f"{k:06d}"
        assert index[name]["frame"] == f.id
        lab = _labels(f)
        b2 = {r["instance"]: r for r in lab["boxes_2d"]["cam"]}
        objs = [_parse_kitti_label(l) for l in (tr / "label_2" / f"{name}.txt").read_text().splitlines()]
        want = [b for b in lab["boxes_3d"] if b["instance"] in b2 and b["kitti"]["center"][2] > 0]
        assert len(objs) == len(want)  # things only (stuff gets no boxes): a frame may have none
        for o, b in zip(objs, want):
            k3, r = b["kitti"], b2[b["instance"]]
            layer = lab["instances"][str(b["instance"])]["layer_name"]
            assert o["type"] == {"car": "Car", "person": "Pedestrian"}.get(layer, layer.capitalize())
            np.testing.assert_allclose(o["dimensions"], k3["dimensions"], atol=0.006)
            np.testing.assert_allclose(o["location"], k3["location"], atol=0.006)
            assert abs(o["rotation_y"] - k3["rotation_y"]) < 0.006 and abs(o["alpha"] - k3["alpha"]) < 0.006
            x0, y0, x1, y1 = r["visible_box"]
            assert o["bbox"] == [x0, y0, x1 - 1, y1 - 1] and o["occluded"] == r["occlusion_level"]
            assert abs(o["truncated"] - r["truncation"]) < 0.006
            n_obj += 1
        calib = {}
        for line in (tr / "calib" / f"{name}.txt").read_text().splitlines():
            key, vals = line.split(":", 1)
            calib[key] = np.array(vals.split(), float)
        np.testing.assert_allclose(calib["P2"].reshape(3, 4)[:, :3], ds.spec("cam").K, atol=1e-6)
        assert set(calib) >= {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_cam"}
        velo = np.fromfile(tr / "velodyne" / f"{name}.bin", np.float32).reshape(-1, 4)
        np.testing.assert_array_equal(velo, f["lidar"].points)
        assert (tr / "image_2" / f"{name}.png").read_bytes() == f["cam"].path("rgb.png").read_bytes()
    assert n_obj >= 5
    types = {o.split()[0] for p in (tr / "label_2").iterdir() for o in p.read_text().splitlines()}
    assert "Car" in types and "Pedestrian" in types


def test_rosbag_round_trip(ds, tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from sim.io.atomic import read_png
    from sim.io.exporters import export

    ts = get_typestore(Stores.ROS2_HUMBLE)
    out, _ = export("rosbag", ds.root, tmp_path / "bags")
    for seq in ds.sequences:
        sub = ds.sequence(seq)
        msgs: dict[str, list] = {}
        with Reader(out / seq) as r:
            for conn, t, raw in r.messages():
                msgs.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
        for topic in ("/tf", "/odom", "/lidar/points", "/cam/image_raw", "/cam/depth", "/cam/labels", "/cam/camera_info"):
            assert len(msgs[topic]) == len(sub), topic
        assert len(msgs["/tf_static"]) == 1
        names = {t.child_frame_id for t in msgs["/tf_static"][0][1].transforms}
        assert names == {"lidar", "cam", "cam_optical"}
        assert ("/odom_noisy" in msgs) == any(f.pose_noisy is not None for f in sub)
        for k, f in enumerate(sub):
            stamp = int(round(f.timestamp * 1e9))
            t, pc = msgs["/lidar/points"][k]
            assert t == stamp and pc.header.stamp.sec * 10**9 + pc.header.stamp.nanosec == stamp
            assert [fl.name for fl in pc.fields] == ["x", "y", "z", "intensity", "time", "ring", "label", "instance"]
            dt = np.dtype({"names": [fl.name for fl in pc.fields],
                           "formats": [{4: "<u2", 6: "<u4", 7: "<f4"}[fl.datatype] for fl in pc.fields],
                           "offsets": [fl.offset for fl in pc.fields], "itemsize": pc.point_step})
            a = np.frombuffer(pc.data.tobytes(), dt)
            P = f["lidar"].points
            np.testing.assert_array_equal(np.c_[a["x"], a["y"], a["z"], a["intensity"]], P)
            lay, ins = f["lidar"].load("points.label")
            np.testing.assert_array_equal(a["label"], lay)
            np.testing.assert_array_equal(a["instance"], ins)
            _, im = msgs["/cam/image_raw"][k]
            assert im.encoding == "rgb8"
            np.testing.assert_array_equal(im.data.reshape(im.height, im.width, 3), read_png(f["cam"].path("rgb.png")))
            _, dm = msgs["/cam/depth"][k]
            depth = dm.data.view("<u2").reshape(dm.height, dm.width) / 1000.0
            np.testing.assert_allclose(depth, np.clip(f["cam"].depth, 0, 65.535), atol=5.1e-4)
            _, od = msgs["/odom"][k]
            np.testing.assert_allclose([od.pose.pose.position.x, od.pose.pose.position.y], f.pose[:2, 3], atol=1e-9)
            _, ci = msgs["/cam/camera_info"][k]
            np.testing.assert_allclose(ci.k.reshape(3, 3), ds.spec("cam").K)
            assert ci.header.frame_id == "cam_optical" and ci.distortion_model == "plumb_bob"


def test_pcd_and_las_round_trip(ds, tmp_path):
    pypcd4 = pytest.importorskip("pypcd4")
    laspy = pytest.importorskip("laspy")
    from sim.io.exporters import export

    pcd, _ = export("pcd", ds.root, tmp_path / "pcd")
    las, _ = export("las", ds.root, tmp_path / "las")
    for f in ds:
        P = f["lidar"].points
        lay, ins = f["lidar"].load("points.label")
        pc = pypcd4.PointCloud.from_path(pcd / "lidar" / f"{f.id}.pcd")
        assert pc.fields == ("x", "y", "z", "intensity", "ring", "time", "label", "instance")
        a = pc.numpy()
        np.testing.assert_array_equal(a[:, :4].astype(np.float32), P)
        np.testing.assert_array_equal(a[:, 6], lay)
        np.testing.assert_array_equal(a[:, 7], ins)
        assert b"DATA binary" in (pcd / "lidar" / f"{f.id}.pcd").read_bytes()[:400]
        L = laspy.read(las / "lidar" / f"{f.id}.las")
        assert L.header.version.major == 1 and L.header.version.minor == 4 and L.header.point_format.id == 6
        T = f.sensor_pose("lidar")
        w = P[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(np.c_[L.x, L.y, L.z], w, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(L.classification), lay)
        np.testing.assert_array_equal(np.asarray(L.instance), ins)


def test_refusals_are_one_line_and_write_nothing(ds, lidar_only, tmp_path, capsys, monkeypatch):
    from sim.cli import main

    out = tmp_path / "x"
    assert main(["dataset", "export-coco", str(lidar_only), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "needs a camera" in err and not out.exists()
    # a dataset without labels (written before the labelers): KITTI objects refuses
    old = tmp_path / "old"
    shutil.copytree(ds.root, old)
    lines = [json.loads(l) for l in (old / "frames.jsonl").read_text().splitlines()]
    for r in lines:
        r["files"] = {k: v for k, v in r["files"].items() if not k.endswith(("labels.json", "calib.txt"))}
    (old / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert main(["dataset", "export-kitti", str(old), "--objects", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no 3D boxes" in err and not out.exists()
    # a missing extra names it
    monkeypatch.setitem(sys.modules, "pycocotools", None)
    assert main(["dataset", "export-coco", str(ds.root), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "'exports' extra" in err and "pycocotools" in err and not out.exists()
    monkeypatch.undo()
    # --out policy: an unrelated non-empty folder is refused; re-exporting over its own output is fine
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main(["dataset", "export-las", str(ds.root), "--out", str(other)]) == 2
    assert (other / "keep.txt").read_text() == "mine" and len(list(other.iterdir())) == 1
    capsys.readouterr()
    las = tmp_path / "las"
    assert main(["dataset", "export-las", str(ds.root), "--out", str(las)]) == 0
    first = (las / "manifest.json").read_bytes()
    assert main(["dataset", "export-las", str(ds.root), "--out", str(las)]) == 0
    assert (las / "manifest.json").read_bytes() == first  # same dataset, same bytes


def test_stats_and_label_previews(ds, tmp_path, capsys):
    from sim.cli import main
    from sim.io.atomic import read_png

    assert main(["dataset", "stats", str(ds.root), "--out", str(tmp_path / "st")]) == 0
    text = capsys.readouterr().out
    st = json.loads((tmp_path / "st" / "stats.json").read_text())
    n3 = sum(len(_labels(f)["boxes_3d"]) for f in ds)
    assert sum(c["boxes_3d"] for c in st["classes"].values()) == n3
    assert "car" in st["classes"] and "car" in text
    assert read_png(tmp_path / "st" / "stats.png").shape[0] > 300
    assert main(["dataset", "preview", str(ds.root), "--out", str(tmp_path / "pv"), "--max-frames", "1"]) == 0
    pngs = sorted((tmp_path / "pv").glob("labels_*.png"))
    assert len(pngs) == 1 and read_png(pngs[0]).shape[1] > 600


def test_rerun_recording_reads_back_with_the_dataframe_api(ds, tmp_path):
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")  # rerun's catalog (dataframe) API
    from sim.io.exporters import export

    out, _ = export("rerun", ds.root, tmp_path / "rr")
    server = rr.server.Server(datasets={"d": [str(out / "recording.rrd")]})
    client = rr.catalog.CatalogClient(server.url())
    d = client.get_dataset("d")
    for seq in ds.sequences:
        sub = ds.sequence(seq)
        ent = f"/world/{seq}/rig/lidar/points"
        t = d.filter_contents(ent).reader(index="frame").to_arrow_table()
        assert t.column("frame").to_pylist() == [f.index for f in sub]
        ns = [v.value for v in t.column("capture_time")]
        assert ns == [int(round(f.timestamp * 1e9)) for f in sub]
        for k, f in enumerate(sub):
            pos = np.asarray(t.column(f"{ent}:Points3D:positions")[k].as_py(), np.float32)
            np.testing.assert_array_equal(pos, f["lidar"].points[:, :3])
            ids = np.asarray(t.column(f"{ent}:Points3D:class_ids")[k].as_py())
            np.testing.assert_array_equal(ids, f["lidar"].load("points.label")[0])
        b = d.filter_contents(f"/world/{seq}/boxes").reader(index="frame").to_arrow_table()
        n_boxes = [len(v.as_py()) for v in b.column(f"/world/{seq}/boxes:Boxes3D:centers")]
        assert n_boxes == [len(_labels(f)["boxes_3d"]) for f in sub]


def test_coco_panoptic_segments_are_the_instance_and_layer_masks(ds, tmp_path):
    """Decode the panoptic PNGs here (id = R + 256 G + 256^2 B) and check every segment against
    the dataset's own images: a thing segment is its instance's mask in instance.png, a stuff
    segment its layer's mask in semantic.png less the thing instances' pixels (things = every
    instance but make_town's ground, roads and buildings); areas and bboxes from the masks and
    from pycocotools' RLE utilities."""
    pytest.importorskip("pycocotools")
    from pycocotools import mask as mask_util

    from sim.cli import main
    from sim.io.atomic import read_png
    from test_labelers import _things

    out = tmp_path / "pan"
    assert main(["dataset", "export-coco", str(ds.root), "--panoptic", "--out", str(out)]) == 0
    doc = json.loads((out / "annotations" / "panoptic_cam.json").read_text())
    cats = {c["id"]: c for c in doc["categories"]}
    assert {c["id"] for c in cats.values()} == {l.id for l in ds.layers if l.id}
    assert {i for i, c in cats.items() if c["isthing"] == 0} == {ds.layers[n].id for n in (
        "ground", "road", "sidewalk", "building", "window", "roof", "vegetation", "wall", "fence", "floor", "ceiling")}
    things = _things(_town())
    frames = {f.index: f for f in ds}
    n_thing = n_stuff = 0
    for im, ann in zip(doc["images"], doc["annotations"]):
        assert ann["image_id"] == im["id"]
        f = frames[im["frame"]]
        rgb = read_png(out / "annotations" / "panoptic_cam" / ann["file_name"]).astype(np.int64)
        pid = rgb[..., 0] + 256 * rgb[..., 1] + 256 ** 2 * rgb[..., 2]
        inst, sem = f["cam"].instance.astype(np.int64), f["cam"].semantic.astype(np.int64)
        on_thing = np.isin(inst, sorted(things))
        segs = ann["segments_info"]
        assert len({s["id"] for s in segs}) == len(segs) and 0 not in {s["id"] for s in segs}
        covered = np.zeros(pid.shape, bool)
        for s in segs:
            m = pid == s["id"]
            if cats[s["category_id"]]["isthing"]:
                want = inst == s["id"]  # a thing segment's id is its instance id
                assert s["id"] in things
                n_thing += 1
            else:
                want = (sem == s["category_id"]) & ~on_thing
                n_stuff += 1
            np.testing.assert_array_equal(m, want)
            rows, cols = np.nonzero(m)
            assert s["area"] == m.sum() and s["iscrowd"] == 0
            assert s["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
            rle = mask_util.encode(np.asfortranarray(m.astype(np.uint8)))
            assert mask_util.area(rle) == s["area"]
            np.testing.assert_allclose(mask_util.toBbox(rle), s["bbox"])
            covered |= m
        assert np.all(pid[~covered] == 0)  # the rest is void: sky / background (layer 0)
        assert np.all(sem[~covered & ~on_thing] == 0)
    assert n_thing >= 5 and n_stuff >= 3


def test_rerun_recording_contents_are_deterministic(ds, tmp_path):
    """Two exports of the same dataset hold the same data, compared through rerun's dataframe API
    (every entity, on both timelines). Their bytes differ: rerun stamps row, chunk and store-info
    ids from the clock and orders the footer's manifest columns by a hash map (rerun-sdk 0.46)."""
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    from sim.io.exporters import export

    a, _ = export("rerun", ds.root, tmp_path / "a")
    b, _ = export("rerun", ds.root, tmp_path / "b")
    server = rr.server.Server(datasets={"a": [str(a / "recording.rrd")], "b": [str(b / "recording.rrd")]})
    client = rr.catalog.CatalogClient(server.url())
    for index in ("frame", "capture_time"):
        ta = client.get_dataset("a").reader(index=index).to_arrow_table()
        tb = client.get_dataset("b").reader(index=index).to_arrow_table()
        want = {"frame": {f.index for f in ds}, "capture_time": {f.timestamp for f in ds}}[index]
        assert ta.num_rows == len(want) and ta.num_columns > 10  # a row per index value (sequences share them)
        assert ta.schema.names == tb.schema.names and ta.equals(tb)


def test_labelers_flag_is_recorded_and_exports_refuse_what_is_missing(tmp_path, capsys):
    """--labelers picks the labelers (recorded in dataset.json and labels.json); COCO without
    2D boxes and KITTI objects without 3D boxes refuse in one line (exit 2), writing nothing."""
    from sim.capture.rig import rig_from_dict
    from sim.cli import main
    from sim.generate import generate
    from sim.io.dataset import open as open_dataset

    assert main(["generate", "--labelers", "boxes2d,nope", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--labelers" in err and "'nope'" in err and not (tmp_path / "bad").exists()
    counts = generate(make_town(), "drive", rig_from_dict(RIG), frames=1, out=tmp_path / "counts", seed=1,
                      progress=False, backend="embree", labelers="counts")
    none = generate(make_town(), "drive", rig_from_dict(RIG), frames=1, out=tmp_path / "none", seed=1,
                    progress=False, backend="embree", labelers="none")
    d = open_dataset(counts)
    assert d.info["labelers"] == ["counts"] and open_dataset(none).info["labelers"] == []
    lab = _labels(d[0])
    assert lab["labelers"] == ["counts"] and "counts" in lab and "boxes_2d" not in lab and "boxes_3d" not in lab
    assert not any(k.endswith("calib.txt") for k in d[0].record["files"])
    assert not any(k.endswith("labels.json") for f in open_dataset(none) for k in f.record["files"])
    out = tmp_path / "x"
    for argv, what in ((["export-coco", str(counts)], "no 2D boxes"), (["export-kitti", str(counts), "--objects"], "no 3D boxes"),
                       (["export-coco", str(none)], "--labelers none")):
        assert main(["dataset", *argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and what in err, err
        assert not out.exists()
