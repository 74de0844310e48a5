"""Void pixels (id 255, the VOC/Cityscapes/ADE convention) stay void end to end in the folder
adapter: class map, prepared masks, loss and IoU (issue 18 B5)."""
import numpy as np
import pytest
from PIL import Image

from segmentation.data import IGNORE, ClassMap, FolderSource, SegDataset, open_source, write_prepared


def _folder(root, with_yaml="classes: {tree: [3]}\n"):
    rng = np.random.default_rng(1)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    masks = []
    for i in range(3):
        m = rng.choice(np.array([0, 3, 7, 255], np.uint8), size=(12, 16), p=[0.4, 0.3, 0.1, 0.2])
        Image.fromarray(rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)).save(root / "images" / f"a{i}.png")
        Image.fromarray(m).save(root / "masks" / f"a{i}.png")
        masks.append(m)
    if with_yaml is not None:
        (root / "classes.yaml").write_text(with_yaml)
    return masks


def test_void_is_ignored_by_default_and_on_request(tmp_path):
    masks = _folder(tmp_path / "f")
    src = open_source(str(tmp_path / "f"))
    cm = ClassMap.for_source(src, ["tree"])
    lab = cm.apply(masks[0].astype(np.int32))
    assert np.array_equal(lab == IGNORE, masks[0] == 255)
    assert np.array_equal(lab == 1, masks[0] == 3) and np.array_equal(lab == 0, np.isin(masks[0], [0, 7]))
    # classes.yaml "ignore: []" keeps 255 as background; "ignore: [7]" ignores 7 and not 255
    (tmp_path / "f" / "classes.yaml").write_text("classes: {tree: [3]}\nignore: []\n")
    assert not (ClassMap.for_source(open_source(str(tmp_path / "f")), ["tree"]).apply(masks[0]) == IGNORE).any()
    (tmp_path / "f" / "classes.yaml").write_text("classes: {tree: [3]}\nignore: [7]\n")
    lab7 = ClassMap.for_source(open_source(str(tmp_path / "f")), ["tree"]).apply(masks[0])
    assert np.array_equal(lab7 == IGNORE, masks[0] == 7)
    # inline class lists: void by default, and their own ignore list honoured
    _folder(tmp_path / "g", with_yaml=None)
    inl = open_source({"path": str(tmp_path / "g"), "kind": "folder", "classes": {"tree": [3]}})
    assert inl.ignore_ids == [255]
    inl7 = open_source({"path": str(tmp_path / "g"), "kind": "folder", "classes": {"tree": [3]}, "ignore": [7]})
    assert inl7.ignore_ids == [7]
    # a class that *is* 255 (the prepared binary format) is not void
    assert FolderSource(tmp_path / "g", classes={"tree": [255]}).ignore_ids == []


def test_prepared_masks_keep_void(tmp_path):
    masks = _folder(tmp_path / "f")
    src = open_source(str(tmp_path / "f"))
    cm = ClassMap.for_source(src, ["tree"])
    out = write_prepared(src, [s.key for s in src.samples()], cm, tmp_path / "prep")  # tree = 255
    m = np.asarray(Image.open(out / "masks" / "a0.png"))
    assert np.array_equal(m == 127, masks[0] == 255) and np.array_equal(m == 255, masks[0] == 3)
    again = open_source(str(out))
    lab = ClassMap.for_source(again, ["tree"]).apply(m.astype(np.int32))
    assert np.array_equal(lab, cm.apply(masks[0]))  # the round trip keeps void void
    out2 = write_prepared(src, ["a0"], cm, tmp_path / "prep2", mask_value=1)
    assert np.array_equal(np.asarray(Image.open(out2 / "masks" / "a0.png")) == 255, masks[0] == 255)


def test_void_is_left_out_of_loss_and_iou(tmp_path):
    torch = pytest.importorskip("torch")
    from segmentation.train import evaluate, pixel_loss

    masks = _folder(tmp_path / "f")
    src = open_source(str(tmp_path / "f"))
    cm = ClassMap.for_source(src, ["tree"])
    ds = SegDataset([("d", s.key) for s in src.samples()], {"d": src}, {"d": cm}, None)
    _, y = ds.get(0)
    assert np.array_equal(y.numpy() == IGNORE, masks[0] == 255)
    # loss: the mean cross-entropy over non-void pixels only (numpy log-softmax reference)
    logits = torch.randn(1, 2, 12, 16, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    lg = logits[0].numpy()
    logp = lg - np.log(np.exp(lg).sum(0, keepdims=True))
    yy = y.numpy()
    keep = yy != IGNORE
    ref = -np.mean(logp[yy[keep], np.nonzero(keep)[0], np.nonzero(keep)[1]])
    assert float(pixel_loss(logits, y[None])) == pytest.approx(ref, rel=1e-12)

    class Half(torch.nn.Module):  # predicts tree in the left half of every image
        def __init__(self):
            super().__init__()
            self.p = torch.nn.Parameter(torch.zeros(1))

        def forward(self, x):
            out = torch.zeros(x.shape[0], 2, *x.shape[2:])
            out[:, 1, :, : x.shape[3] // 2] = 1.0
            out[:, 0, :, x.shape[3] // 2:] = 1.0
            return out + 0 * self.p

    res = evaluate(Half(), ds, 2, amp=False)
    pred = np.zeros((12, 16), int)
    pred[:, :8] = 1
    truth = [cm.apply(m.astype(np.int32)) for m in masks]
    iou = []
    for k in (0, 1):
        tp = sum(((t == k) & (pred == k)).sum() for t in truth)
        fp = sum(((t != k) & (t != IGNORE) & (pred == k)).sum() for t in truth)
        fn = sum(((t == k) & (pred != k)).sum() for t in truth)
        iou.append(tp / (tp + fp + fn))
    assert res["iou"] == pytest.approx(iou, rel=1e-12)
    assert sum(map(sum, res["confusion"])) == sum(int((t != IGNORE).sum()) for t in truth)
