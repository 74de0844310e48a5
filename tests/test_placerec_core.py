"""placerec building blocks against independent references (direct loops, brute force, numpy)."""
import math

import numpy as np
import pytest
import torch

from sim.errors import ConfigError


def _rand_emb(n=14, d=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    e = torch.nn.functional.normalize(torch.randn(n, d, generator=g, dtype=torch.float64), dim=1)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * 20.0
    return e, pos


# --------------------------------------------------------------------------------------------- pooling
def test_gem_between_avg_and_max():
    from placerec.pooling import GeM, avg, gem, mac

    x = torch.rand(3, 5, 4, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64) + 0.01
    torch.testing.assert_close(gem(x, 1.0), avg(x))
    torch.testing.assert_close(gem(x, 1.0), x.mean((-2, -1)))
    g200 = gem(x, 200.0)
    assert torch.all(g200 <= mac(x) + 1e-12)
    assert torch.allclose(g200, x.amax((-2, -1)), rtol=0.02)
    assert torch.all(gem(x, 3.0) >= avg(x)) and torch.all(gem(x, 3.0) <= mac(x))
    # per-channel p: each channel its own generalised mean
    m = GeM(5, p=2.0, per_channel=True)
    with torch.no_grad():
        m.p.copy_(torch.tensor([1.0, 2.0, 3.0, 50.0, 1.0]))
    y = m(x.float())
    for c, p in enumerate([1.0, 2.0, 3.0, 50.0, 1.0]):
        ref = (x[:, c].float() ** p).mean((-2, -1)) ** (1 / p)
        torch.testing.assert_close(y[:, c], ref, rtol=1e-4, atol=1e-5)
    assert m.p.requires_grad


def test_netvlad_matches_formula_and_kmeans_init():
    from placerec.pooling import NetVLAD

    g = torch.Generator().manual_seed(0)
    nv = NetVLAD(4, clusters=3, generator=g)
    local = np.random.default_rng(0).normal(size=(300, 4)).astype(np.float32)
    nv.init_from_features(local, seed=0)
    x = torch.randn(2, 4, 3, 5, generator=g)
    y = nv(x)
    assert y.shape == (2, 12)
    # direct eq. 3.3 loop
    xn = torch.nn.functional.normalize(x, dim=1)
    for b in range(2):
        V = torch.zeros(3, 4)
        feats = xn[b].reshape(4, -1).T
        for xi in feats:
            logits = nv.conv.weight[:, :, 0, 0] @ xi + nv.conv.bias
            a = torch.softmax(logits, 0)
            V += a[:, None] * (xi[None] - nv.centroids)
        V = torch.nn.functional.normalize(V, dim=1).reshape(-1)
        V = V / V.norm()
        torch.testing.assert_close(y[b] / y[b].norm(), V, rtol=1e-4, atol=1e-5)


# --------------------------------------------------------------------------------------------- losses
def _masks(pos, thr):
    d = torch.cdist(pos, pos)
    n = len(pos)
    P = [(i, j) for i in range(n) for j in range(n) if i != j and d[i, j] <= thr]
    N = [(i, j) for i in range(n) for j in range(n) if d[i, j] > thr]
    return P, N


def _D(e, i, j):
    return torch.linalg.norm(e[i] - e[j])


@pytest.mark.parametrize("name", ["contrastive", "triplet", "hermans", "hermans_lg", "lifted"])
def test_losses_equal_per_tuple_loops(name):
    from placerec.losses import PlaceRecLoss

    e, pos = _rand_emb()
    thr, m = 6.0, 0.7
    fn = PlaceRecLoss(name, m, thr)
    got = fn(e, pos)
    P, N = _masks(pos, thr)
    n = len(e)
    assert P and N
    if name == "contrastive":
        lp = [0.5 * _D(e, i, j) ** 2 for i, j in P]
        ln = [0.5 * max(0.0, m - _D(e, i, j)) ** 2 for i, j in N]
        ref = sum(lp) / len(lp) + sum(ln) / len(ln)
    elif name == "triplet":
        t = [max(0.0, _D(e, a, p) ** 2 - _D(e, a, q) ** 2 + m) for a, p in P for (a2, q) in N if a2 == a]
        ref = sum(t) / len(t)
    elif name == "hermans":
        t = []
        for a in range(n):
            ps = [j for i, j in P if i == a]
            ns = [j for i, j in N if i == a]
            if ps and ns:
                dp = max(_D(e, a, j) for j in ps)
                dn = min(_D(e, a, j) for j in ns)
                t.append(math.log1p(math.exp(dp - dn)))
        ref = sum(t) / len(t)
    elif name == "hermans_lg":
        t = []
        for a in range(n):
            ps = [j for i, j in P if i == a]
            ns = [j for i, j in N if i == a]
            if ps and ns:
                v = math.log(sum(math.exp(_D(e, a, j)) for j in ps)) + math.log(sum(math.exp(m - _D(e, a, j)) for j in ns))
                t.append(max(0.0, v))
            else:
                t.append(0.0)
        ref = sum(t) / n
    else:  # lifted structured (eq. 3.7) over unordered positive pairs
        up = [(i, j) for i, j in P if i < j]
        J = []
        for i, j in up:
            s = sum(math.exp(m - _D(e, a, k)) for a, k in N if a in (i, j))
            J.append(max(0.0, math.log(s) + _D(e, i, j)) ** 2)
        ref = sum(J) / (2 * len(up))
    assert float(got) == pytest.approx(float(ref), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("name", ["contrastive", "triplet", "hermans", "hermans_lg", "lifted"])
def test_losses_use_the_distance_of_l2_normalised_embeddings(name):
    """D is the Euclidean distance of the L2-normalised embeddings (losses docstring): scaling each
    embedding by its own factor changes no loss, batch-hard mining included (a raw Euclidean miner
    picks other triplets for these scales)."""
    from placerec.losses import PlaceRecLoss
    from placerec.mining import batch_hard_triplets, pose_masks

    e, pos = _rand_emb()  # unit vectors
    scale = torch.from_numpy(np.random.default_rng(4).uniform(0.2, 5.0, (len(e), 1)))
    fn = PlaceRecLoss(name, 0.7, 6.0)
    assert float(fn(e * scale, pos)) == pytest.approx(float(fn(e, pos)), rel=1e-6, abs=1e-9)
    if name == "hermans":
        pm, nm = pose_masks(pos, 6.0)
        raw = batch_hard_triplets(e * scale, pm, nm)
        unit = batch_hard_triplets(e, pm, nm)
        assert any(not torch.equal(x, y) for x, y in zip(raw, unit))  # the raw distance would mine others
        assert all(torch.equal(x, y) for x, y in zip(batch_hard_triplets(e * scale, pm, nm, fn.distance), unit))


def test_loss_gradients_flow_and_pose_tuples():
    from placerec.losses import PlaceRecLoss
    from placerec.mining import all_triplets, pose_masks

    e, pos = _rand_emb(10, 4, seed=3)
    e = e.clone().requires_grad_(True)
    PlaceRecLoss("triplet", 0.3, 6.0)(e, pos).backward()
    assert torch.isfinite(e.grad).all() and e.grad.abs().sum() > 0
    pm, nm = pose_masks(pos, 6.0, 9.0)   # a gap: pairs between 6 and 9 m are neither
    a, p, n = all_triplets(pm, nm)
    d = torch.cdist(pos, pos)
    assert torch.all(d[a, p] <= 6.0) and torch.all(d[a, n] > 9.0) and torch.all(a != p)


def test_hard_negative_cache():
    from placerec.mining import HardNegativeCache

    rng = np.random.default_rng(0)
    pos = np.c_[np.arange(30.0) * 2, np.zeros(30)]
    c = HardNegativeCache(pos, 5.0, every=10)
    desc = rng.normal(size=(30, 8)).astype(np.float32)
    c.refresh(desc, 0)
    hn = c.hard_negatives([3, 20], 4)
    for r, a in enumerate([3, 20]):
        cand = [k for k in range(30) if abs(pos[k, 0] - pos[a, 0]) > 5.0]
        dd = np.linalg.norm(desc[cand] - desc[a], axis=1)
        assert list(hn[r]) == [cand[k] for k in np.argsort(dd, kind="stable")[:4]]
    assert c.due(10) and not c.due(5)


# --------------------------------------------------------------------------------------------- recall
def test_recall_at_n_equals_brute_force():
    from placerec.evaluate import recall_at_n, search

    rng = np.random.default_rng(5)
    g, q = rng.normal(size=(60, 8)).astype(np.float32), rng.normal(size=(25, 8)).astype(np.float32)
    gp, qp = rng.uniform(0, 40, (60, 2)), rng.uniform(0, 40, (25, 2))
    ns, taus = [1, 3, 10], [25.0, 10.0, 5.0, 2.0]
    D, I = search(g, q, 10)
    r = recall_at_n(I, qp, gp, ns, taus)
    for a, tau in enumerate(taus):
        for b, n in enumerate(ns):
            hits = 0
            for j in range(len(q)):
                dist = [float(np.sum((q[j] - g[k]) ** 2)) for k in range(len(g))]
                ranked = sorted(range(len(g)), key=lambda k: dist[k])
                hits += int(sum(np.linalg.norm(qp[j] - gp[k]) <= tau for k in ranked[:n]) >= 1)
            assert r[a, b] == pytest.approx(hits / len(q))
    np.testing.assert_allclose(D[:, 0], np.linalg.norm(q - g[I[:, 0]], axis=1), rtol=1e-4)
    Da, Ia = search(g, q, 10, approximate=True)
    assert (Ia[:, 0] == I[:, 0]).mean() > 0.9


def test_loop_closure_metrics_brute_force():
    from placerec.evaluate import loop_closure_metrics, loop_zones, route_split

    rng = np.random.default_rng(2)
    s = rng.uniform(0, 1, 40)
    loop = rng.uniform(size=40) < 0.4
    correct = rng.uniform(size=40) < 0.7
    m = loop_closure_metrics(s, correct, loop)
    ap, best = 0.0, 0.0
    prev_r = 0.0
    for t in np.sort(np.unique(s)):
        det = s <= t
        tp = np.sum(det & loop & correct)
        p, r = tp / det.sum(), tp / loop.sum()
        ap += (r - prev_r) * p
        prev_r = r
        best = max(best, 0 if p + r == 0 else 2 * p * r / (p + r))
    assert m["ap"] == pytest.approx(ap) and m["f1max"] == pytest.approx(best)
    # loop zones: revisits after a time gap
    P = np.array([[0, 0], [10, 0], [20, 0], [10, 0.5], [0, 0.2]], float)
    t = np.arange(5.0) * 10
    z = loop_zones(P, t, P, t, radius=1.0, min_gap_s=15.0)
    assert z.tolist() == [False, False, False, True, True]
    sp = route_split(100)
    assert len(sp["gallery"]) == 70 and sp["buffer"][0] == 70 and sp["query"][0] == 73 and set(sp["train"]) <= set(sp["gallery"])


# --------------------------------------------------------------------------------------------- whitening
def test_learned_whitening_identity_on_training_pairs():
    from placerec.model import learn_pca, learn_whitening

    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 6)) @ rng.normal(size=(6, 6))
    pos = rng.integers(0, 200, (150, 2))
    neg = rng.integers(0, 200, (300, 2))
    mu, P = learn_whitening(X, pos, neg)
    d = (X[pos[:, 0]] - X[pos[:, 1]]) @ P
    np.testing.assert_allclose(d.T @ d / len(d), np.eye(6), atol=1e-9)
    np.testing.assert_allclose(mu, X.mean(0))
    # the rotation diagonalises the whitened non-matching covariance, eigenvalues descending
    dn = (X[neg[:, 0]] - X[neg[:, 1]]) @ P
    CD = dn.T @ dn / len(dn)
    np.testing.assert_allclose(CD, np.diag(np.diag(CD)), atol=1e-8)
    assert np.all(np.diff(np.diag(CD)) <= 1e-9)
    mu2, P2 = learn_pca(X, 3)
    Y = (X - mu2) @ P2
    assert P2.shape == (6, 3) and np.allclose(Y.T @ Y / len(Y), np.diag(np.diag(Y.T @ Y / len(Y))), atol=1e-8)


def test_model_whitening_in_head_and_state_roundtrip():
    from placerec.config import ModelConfig
    from placerec.model import build_model

    m = build_model(ModelConfig(backbone="tiny", tiny_width=4), 1, seed=0)
    x = torch.rand(5, 1, 16, 64, generator=torch.Generator().manual_seed(0))
    v = m(x)
    assert v.shape == (5, 32) and torch.allclose(v.norm(dim=1), torch.ones(5))
    rng = np.random.default_rng(0)
    m.whiten.set(rng.normal(size=32), rng.normal(size=(32, 8)), "learned")
    w = m(x)
    assert w.shape == (5, 8) and torch.allclose(w.norm(dim=1), torch.ones(5))
    m2 = build_model(ModelConfig(backbone="tiny", tiny_width=4), 1, seed=1)
    m2.load_state_dict(m.state_dict())
    assert m2.whiten.kind == "learned" and torch.allclose(m2(x), w)
    # same seed -> same init, and the global RNG is untouched
    s = torch.random.get_rng_state()
    a = build_model(ModelConfig(backbone="tiny"), 1, seed=3)
    assert torch.equal(torch.random.get_rng_state(), s)
    b = build_model(ModelConfig(backbone="tiny"), 1, seed=3)
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values()) if torch.is_tensor(p))


@pytest.mark.parametrize("name,chans", [("vgg16", 512), ("resnet50", 2048), ("mobilenet_v2", 1280),
                                        ("efficientnet_b0", 1280), ("efficientnet_b3", 1536), ("densenet121", 1024)])
def test_backbone_registry(name, chans, tmp_path):
    from placerec.backbones import create_backbone

    with torch.random.fork_rng():
        torch.manual_seed(0)
        bb = create_backbone(name, in_chans=1)
    assert bb.out_channels == chans
    if name in ("resnet50", "mobilenet_v2"):
        with torch.no_grad():
            y = bb.eval()(torch.rand(1, 1, 32, 64))
        assert y.shape[1] == chans
        # local weights: a 3-channel state dict adapted to 1 channel; a foreign file is refused
        with torch.random.fork_rng():
            torch.manual_seed(1)
            sd = create_backbone(name, in_chans=3).net.state_dict()
        p = tmp_path / "w.pth"
        torch.save(sd, p)
        bb1 = create_backbone(name, in_chans=1, weights=p)
        k = next(k for k, v in sd.items() if v.ndim == 4)
        torch.testing.assert_close(bb1.net.state_dict()[k], sd[k].sum(1, keepdim=True))
        torch.save({"foo": torch.zeros(3)}, tmp_path / "bad.pth")
        with pytest.raises(ConfigError, match="no tensor matches"):
            create_backbone(name, in_chans=1, weights=tmp_path / "bad.pth")


# --------------------------------------------------------------------------------------------- config
def test_config_errors_name_file_and_field(tmp_path):
    from placerec.config import load_config

    p = tmp_path / "c.yaml"
    for text, field in [("model: {backbone: resnet5}", "model.backbone"), ("loss: {name: arcface}", "loss.name"),
                        ("train: {lr: -1}", "train.lr"), ("batch: {K: 1}", "batch.K"), ("foo: {}", "foo"),
                        ("data: {bits: 16}", "data.bits"), ("augment: {roll: 3}", "augment.roll"),
                        ("data: {environment: indoor, pos_threshold_m: 1, neg_threshold_m: 0.5}", "data.neg_threshold_m")]:
        p.write_text(text)
        with pytest.raises(ConfigError) as e:
            load_config(p)
        assert str(p) in str(e.value) and f": {field}: " in str(e.value)
    p.write_text("data: {environment: indoor}\n")
    c = load_config(p)
    assert c.data.pos_threshold_m == 1.0 and c.test_thresholds() == [1.0, 0.5, 0.25, 0.1]
    assert load_config(None).test_thresholds() == [25.0, 10.0, 5.0, 2.0]


# --------------------------------------------------------------------------------------------- augmentation
def test_roll_augmentation_equals_yawed_ray_cast():
    """A panorama rolled by yaw * W / 360 columns equals a scan with the sensor yawed by yaw."""
    import trimesh

    import sim
    from placerec.augment import roll_panorama, yaw_to_columns
    from sim.procedural.primitives import box_mesh
    from sim.scene import Instance, MeshData, Part, Prefab, Scene
    from sim.transforms import pose_matrix

    sc = Scene("roll", 0)
    sc.add_prefab(Prefab("ground", [Part("m", box_mesh((60, 60, 0.2), (0, 0, -0.1)))], layer="ground"))
    sc.add_prefab(Prefab("box", [Part("m", box_mesh((2, 3, 4), (0, 0, 2)))], layer="building"))
    cyl = trimesh.creation.cylinder(radius=0.5, height=3, sections=12)
    cyl.apply_translation([0, 0, 1.5])
    sc.add_prefab(Prefab("pole", [Part("m", MeshData(cyl.vertices, cyl.faces))], layer="pole"))
    sc.add_instance(Instance("ground"))
    for x, y, yaw in [(8, 2, 10), (-5, 7, 30), (3, -9, 0), (-12, -4, 60), (15, 12, 0)]:
        sc.add_instance(Instance("box", pose_matrix((x, y, 0), (0, 0, yaw))))
    sc.add_instance(Instance("pole", pose_matrix((4, 5, 0))))
    spec = sim.lidar_preset("os1-64").with_(columns=360, name="small", column_shift=None, azimuth_offset_deg=None,
                                            azimuth_start_deg=180.0, azimuth_step_deg=-1.0, beam_origin_offset_m=0.0,
                                            lidar_to_sensor=tuple(np.eye(4).ravel()))
    spec = spec.with_(elevation_deg=tuple(np.linspace(10, -20, 12)))
    W = spec.columns
    assert yaw_to_columns(90.0, W) == W / 4
    yaws = [0.0, 37.0, 90.0, 180.0, 271.0]
    poses = np.stack([pose_matrix((0.3, -0.2, 1.8), (0, 0, y)) for y in yaws])
    scans = spec.cast(sc, poses, backend="embree")
    base = torch.from_numpy(scans.range[0])
    for k, yaw in enumerate(yaws[1:], 1):
        rolled = roll_panorama(base, yaw).numpy()
        cast = scans.range[k]
        # equal within one column: each pixel matches the cast at the same or a neighbouring column
        err = np.min([np.abs(rolled - np.roll(cast, s, axis=1)) for s in (-1, 0, 1)], axis=0)
        valid = (rolled > 0) & (cast > 0)
        assert valid.mean() > 0.5
        assert np.mean(err[valid] < 0.05) > 0.99, yaw
        # and the opposite direction is clearly wrong (not a symmetric scene)
        if yaw == 180.0:
            continue
        wrong = roll_panorama(base, -yaw).numpy()
        assert np.mean(np.abs(wrong - cast)[valid] < 0.05) < 0.9


def test_augment_flags_and_determinism():
    from placerec.augment import Augment
    from placerec.config import AugmentConfig

    x = torch.rand(4, 1, 8, 32, generator=torch.Generator().manual_seed(0))
    assert Augment(AugmentConfig(roll=False))(x) is x
    cfg = AugmentConfig(roll=True, flip180=True, erase=True, crop=True, hflip=True)
    a = Augment(cfg, torch.Generator().manual_seed(7), p=1.0)(x)
    b = Augment(cfg, torch.Generator().manual_seed(7), p=1.0)(x)
    assert a.shape == x.shape and torch.equal(a, b)
    f = Augment(AugmentConfig(roll=False, flip180=True), torch.Generator().manual_seed(1), p=1.0)(x)
    assert torch.equal(f, torch.roll(x, 16, -1))


def test_roll_augmentation_shifts_by_a_uniform_column_count():
    """Each sample is x rolled by one whole column count (recovered from the pixels), the counts
    cover [0, W) uniformly (chi-square), are not all 0, and equal the drawn parameter."""
    from scipy.special import gammaincc

    from placerec.augment import Augment
    from placerec.config import AugmentConfig

    B, W = 320, 16
    x = torch.rand(1, 2, 4, W, generator=torch.Generator().manual_seed(3)).expand(B, -1, -1, -1).contiguous()
    aug = Augment(AugmentConfig(roll=True), torch.Generator().manual_seed(11))
    r = aug(x)
    rolls = torch.stack([torch.roll(x[0], s, -1) for s in range(W)])          # (W, C, H, W)
    same = (r[:, None] == rolls[None]).flatten(2).all(-1)                     # (B, W): r[i] == roll(x, s)
    assert (same.sum(1) == 1).all()   # each a pure roll by one whole column count, alike in every row/channel
    shifts = same.int().argmax(1).tolist()
    counts = np.bincount(shifts, minlength=W)
    assert (counts > 0).all() and counts[0] < B / 4   # every shift occurs, 0 only as often as the others
    stat = float(np.sum((counts - B / W) ** 2 / (B / W)))
    assert gammaincc((W - 1) / 2, stat / 2) > 1e-3, counts          # chi-square p-value, W - 1 dof
    params = Augment(AugmentConfig(roll=True), torch.Generator().manual_seed(11)).draw(B, 4, W)
    assert [p["roll"] for p in params] == shifts


def test_hflip_erase_and_crop_change_the_pixels_as_documented():
    from scipy.ndimage import map_coordinates

    from placerec.augment import Augment
    from placerec.config import AugmentConfig

    g = torch.Generator().manual_seed(0)
    B, C, H, W = 24, 2, 16, 48
    x = torch.rand(B, C, H, W, generator=g, dtype=torch.float64) * 0.9 + 0.1   # never 0
    # horizontal flip: the mirror image, for every sample at p = 1, for about half at p = 0.5
    hf = Augment(AugmentConfig(roll=False, hflip=True), torch.Generator().manual_seed(1), p=1.0)(x)
    assert torch.equal(hf, torch.flip(x, dims=(-1,))) and not torch.equal(hf, x)
    half = Augment(AugmentConfig(roll=False, hflip=True), torch.Generator().manual_seed(1), p=0.5)(x)
    flipped = [torch.equal(half[i], x[i].flip(-1)) for i in range(B)]
    kept = [torch.equal(half[i], x[i]) for i in range(B)]
    assert all(f != k for f, k in zip(flipped, kept)) and 4 <= sum(flipped) <= B - 4
    # random erasing: one axis-aligned rectangle, the same in every channel, set to 0; the rest untouched
    er = Augment(AugmentConfig(roll=False, erase=True), torch.Generator().manual_seed(2), p=1.0)(x)
    areas = []
    for i in range(B):
        m = (er[i] != x[i]).numpy()
        assert (m == m[0]).all()      # every channel alike
        m = m[0]
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        assert len(rows) and np.array_equal(rows, np.arange(rows[0], rows[-1] + 1))
        assert np.array_equal(cols, np.arange(cols[0], cols[-1] + 1))
        box = np.zeros_like(m)
        box[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1] = True
        assert np.array_equal(m, box) and float(er[i][:, m].abs().max()) == 0.0
        areas.append(m.mean())
    assert 0.01 <= min(areas) and max(areas) <= 0.25 and max(areas) > 2 * min(areas)  # 2-22 % of the image, varied
    # random crop: a window of 80-100 % of each side resized back, bilinear with half-pixel centres
    aug = Augment(AugmentConfig(roll=False, crop=True), torch.Generator().manual_seed(3), p=1.0)
    cr = aug(x)
    params = Augment(AugmentConfig(roll=False, crop=True), torch.Generator().manual_seed(3), p=1.0).draw(B, H, W)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    ramp = torch.from_numpy(0.3 * yy + 0.05 * xx)[None, None]
    for i, p in enumerate(params):
        i0, j0, h, w = p["crop"]
        assert 0.8 * H - 1 <= h <= H and 0.8 * W - 1 <= w <= W and i0 + h <= H and j0 + w <= W
        # source coordinates of each output pixel centre (clamped to the window's edge pixels)
        sy = np.clip((np.arange(H) + 0.5) * h / H - 0.5, 0, h - 1) + i0
        sx = np.clip((np.arange(W) + 0.5) * w / W - 0.5, 0, w - 1) + j0
        gy, gx = np.meshgrid(sy, sx, indexing="ij")
        for c in range(C):
            ref = map_coordinates(x[i, c].numpy(), [gy, gx], order=1, mode="nearest")
            np.testing.assert_allclose(cr[i, c].numpy(), ref, atol=1e-12)
        # bilinear interpolation is exact on a linear image: 0.3 y + 0.05 x at the source coordinates
        out = Augment.apply(ramp, [p])[0, 0].numpy()
        np.testing.assert_allclose(out, 0.3 * gy + 0.05 * gx, atol=1e-12)
    assert len({p["crop"][2:] for p in params}) > 3   # the window size varies


# --------------------------------------------------------------------------------------------- issue 18 D3
def test_netvlad_equals_numpy_residual_aggregation_after_kmeans_init():
    """NetVLAD after its k-means initialisation, against numpy: the soft assignment is
    softmax_k(-alpha ||x - c_k||^2) (w = 2 alpha c, b = -alpha ||c||^2 on unit x), the centres are
    a k-means fixed point, alpha = -log(0.01) / mean(d2 - d1), and the output is the residual sum
    intra-normalised per cluster."""
    from placerec.pooling import NetVLAD

    rng = np.random.default_rng(4)
    C, K = 5, 3
    dirs = np.linalg.qr(rng.normal(size=(C, C)))[0][:K]                      # 3 orthonormal directions
    local = np.concatenate([d + 0.15 * rng.normal(size=(200, C)) for d in dirs]).astype(np.float32)
    nv = NetVLAD(C, clusters=K, generator=torch.Generator().manual_seed(0))
    nv.init_from_features(local, seed=0)
    c = nv.centroids.detach().double().numpy()
    u = local / np.linalg.norm(local, axis=1, keepdims=True)
    d2 = ((u[:, None, :] - c[None]) ** 2).sum(-1)
    lab = d2.argmin(1)
    assert sorted(np.bincount(lab, minlength=K).tolist()) == [200, 200, 200]   # the three clusters found
    for k in range(K):
        np.testing.assert_allclose(c[k], u[lab == k].mean(0), atol=1e-4)     # k-means fixed point
    s = np.sort(d2, axis=1)
    assert nv.alpha == pytest.approx(-math.log(0.01) / np.mean(s[:, 1] - s[:, 0]), rel=1e-4)
    x = torch.randn(2, C, 3, 4, generator=torch.Generator().manual_seed(1))
    y = nv(x).detach().double().numpy()
    for b in range(2):
        X = x[b].double().numpy().reshape(C, -1).T
        X = X / np.linalg.norm(X, axis=1, keepdims=True)
        logit = -nv.alpha * ((X[:, None, :] - c[None]) ** 2).sum(-1)
        A = np.exp(logit - logit.max(1, keepdims=True))
        A /= A.sum(1, keepdims=True)
        V = np.stack([(A[:, k:k + 1] * (X - c[k])).sum(0) for k in range(K)])
        V /= np.linalg.norm(V, axis=1, keepdims=True)
        np.testing.assert_allclose(y[b], V.reshape(-1), rtol=1e-4, atol=1e-5)


def test_contrastive_and_hermans_on_a_hand_computed_case():
    """Four unit embeddings at angles 0, 60, 150, 200 degrees (chord D = 2 sin(dtheta / 2)), two
    places 10 m apart: matching D01 = 1, D23 = 2 sin 25; non-matching D02 = 2 sin 75,
    D03 = 2 sin 80, D12 = 2 sin 45, D13 = 2 sin 70. (The PML distance normalises embeddings: the
    model's are unit vectors anyway.)"""
    from pytorch_metric_learning import losses as pml_losses, miners

    from placerec.losses import PlaceRecLoss

    ang = np.deg2rad([0.0, 60.0, 150.0, 200.0])
    e = torch.from_numpy(np.c_[np.cos(ang), np.sin(ang)])
    pos = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [10.0, 0, 0], [11.0, 0, 0]], dtype=torch.float64)
    sd = lambda deg: 2 * math.sin(math.radians(deg))  # noqa: E731
    m = 2.0
    pos_term = 0.5 * (2 * 1.0 ** 2 + 2 * sd(25) ** 2) / 4                                # 4 ordered pairs
    neg_term = 0.5 * 2 * sum((m - sd(a)) ** 2 for a in (75, 80, 45, 70)) / 8             # 8 ordered pairs
    assert float(PlaceRecLoss("contrastive", m, 5.0)(e, pos)) == pytest.approx(pos_term + neg_term, abs=1e-6)
    # batch-hard soft margin log(1 + exp(dp - dn)): anchors 0..3 hardest (dp, dn) =
    # (1, 2 sin 75), (1, 2 sin 45), (2 sin 25, 2 sin 45), (2 sin 25, 2 sin 70)
    pairs = [(sd(30), sd(75)), (sd(30), sd(45)), (sd(25), sd(45)), (sd(25), sd(70))]
    want = np.mean([math.log1p(math.exp(dp - dn)) for dp, dn in pairs])
    got = float(PlaceRecLoss("hermans", m, 5.0)(e, pos))
    assert got == pytest.approx(want, abs=1e-6)
    # and pytorch-metric-learning's own batch-hard miner on place labels gives the same value
    labels = torch.tensor([0, 0, 1, 1])
    ref = pml_losses.TripletMarginLoss(margin=0.0, smooth_loss=True)
    assert got == pytest.approx(float(ref(e.float(), labels, miners.BatchHardMiner()(e.float(), labels))), abs=1e-6)


class _PositionOracle(torch.nn.Module):
    """A 'model' whose descriptor is the position written in the image (metres / 100), or a
    scrambled function of it (a wrong model)."""

    def __init__(self, scramble: bool = False):
        super().__init__()
        self.scramble = scramble

    def forward(self, x):
        u = x[:, 0, 0, :2].double()
        if self.scramble:
            u = torch.sin(u * 731.0)
        return u.float()


def _coded_set(xy):
    from placerec.data import PanoramaSet

    xy = np.asarray(xy, np.float64)
    img = torch.zeros(len(xy), 1, 2, 4)
    img[:, 0, 0, :2] = torch.from_numpy(xy / 100.0).float()
    pos = np.c_[xy, np.zeros(len(xy))]
    return PanoramaSet(img, pos, np.arange(len(xy), dtype=np.float64), ["s"] * len(xy), [str(k) for k in range(len(xy))])


def test_retrieval_on_disjoint_gallery_and_query_equals_analytic_and_brute_force():
    """Gallery every 2 m along a line, queries between them at known offsets d = 0.2, 0.6, 0.9,
    0.4 m: a correct model's recall@1 is 1 / 0.75 / 0.5 / 0.25 / 0 at 1.0 / 0.7 / 0.5 / 0.3 / 0.1 m
    (its nearest gallery frame is at d; the next at 2 - d >= 1.1 m). evaluate_sets (faiss) equals
    numpy/scipy brute force for it and for a wrong model, which scores below it."""
    from scipy.spatial.distance import cdist

    from placerec.evaluate import evaluate_sets

    gal = _coded_set(np.c_[np.arange(30) * 2.0, np.zeros(30)])
    d = np.tile([0.2, 0.6, 0.9, 0.4], 5)
    qry = _coded_set(np.c_[np.arange(20) * 2.0 + d, np.zeros(20)])
    taus, ns = [1.0, 0.7, 0.5, 0.3, 0.1], [1, 2, 5]
    good = evaluate_sets(_PositionOracle(), gal, {"q": qry}, ns=ns, thresholds=taus)["queries"]["q"]
    np.testing.assert_allclose(good["recall"][:, 0], [1.0, 0.75, 0.5, 0.25, 0.0])
    np.testing.assert_allclose(good["recall"][:, 1], [1.0, 0.75, 0.5, 0.25, 0.0])  # 2nd nearest: 2 - d > 1 m
    assert good["top1_index"].tolist() == list(range(20))
    np.testing.assert_allclose(good["top1_distance"], d / 100.0, atol=1e-6)
    wrong = evaluate_sets(_PositionOracle(scramble=True), gal, {"q": qry}, ns=ns, thresholds=taus)["queries"]["q"]
    for res, model in ((good, _PositionOracle()), (wrong, _PositionOracle(scramble=True))):
        with torch.no_grad():
            G = model(gal.batch(np.arange(len(gal)))).numpy()
            Q = model(qry.batch(np.arange(len(qry)))).numpy()
        rank = np.argsort(cdist(Q, G), axis=1, kind="stable")
        geo = cdist(qry.positions, gal.positions)
        ref = np.array([[np.mean([(geo[j, rank[j, :n]] <= t).any() for j in range(len(qry))]) for n in ns] for t in taus])
        np.testing.assert_allclose(res["recall"], ref)
        assert res["top1_index"].tolist() == rank[:, 0].tolist()
    assert wrong["recall"][0, 0] < 0.5 and np.all(wrong["recall"] <= good["recall"])


def test_fit_whitening_does_not_blow_up_directions_the_training_frames_do_not_span():
    """20 training frames of 32-d descriptors (85 matching pairs, but a 19-d span): a held-out
    descriptor's whitened norm stays within 20x the training ones' (a 1e-6 shrinkage gave ~800x)."""
    from placerec.config import ModelConfig
    from placerec.model import build_model
    from placerec.train import fit_whitening

    rng = np.random.default_rng(0)
    desc = rng.normal(size=(20, 32))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    held = rng.normal(size=(10, 32))
    held /= np.linalg.norm(held, axis=1, keepdims=True)
    m = build_model(ModelConfig(backbone="tiny", tiny_width=4), 1, seed=0)
    fit_whitening(m, desc, np.c_[np.arange(20.0), np.zeros((20, 2))], "learned", pos_thr=5.0, neg_thr=5.0)
    mu, P = m.whiten.mu.double().numpy(), m.whiten.P.double().numpy()
    train_norm = np.linalg.norm((desc - mu) @ P, axis=1).max()
    assert np.linalg.norm((held - mu) @ P, axis=1).max() < 20 * train_norm


def test_recompute_bn_stats_sets_the_running_statistics_of_the_data():
    """Precise BN (placerec.train.recompute_bn_stats) with one batch of the whole set: every
    batch-norm layer's running mean / unbiased variance equal those of its input in a train-mode
    forward pass (hooks; train mode normalises by batch statistics, so the inputs do not depend
    on the running ones); momentum and mode are restored."""
    from placerec.config import ModelConfig
    from placerec.data import from_arrays
    from placerec.model import build_model
    from placerec.train import recompute_bn_stats

    rng = np.random.default_rng(0)
    ps = from_arrays(rng.uniform(1, 60, (12, 16, 64)).astype(np.float32), np.zeros((12, 3)), max_range=80.0)
    m = build_model(ModelConfig(backbone="tiny", tiny_width=4), 1, seed=0).eval()
    bns = [b for b in m.modules() if isinstance(b, torch.nn.BatchNorm2d)]
    assert len(bns) >= 4
    seen = {}
    hooks = [b.register_forward_hook(lambda mod, inp, out, k=k: seen.__setitem__(k, inp[0].detach().double()))
             for k, b in enumerate(bns)]
    with torch.no_grad():
        m.train()(ps.batch(np.arange(12)))
    m.eval()
    for h in hooks:
        h.remove()
    assert recompute_bn_stats(m, ps, 12, "cpu") == 1
    assert not m.training and all(b.momentum == 0.1 for b in bns)
    for k, b in enumerate(bns):
        x = seen[k].transpose(0, 1).reshape(seen[k].shape[1], -1)
        np.testing.assert_allclose(b.running_mean.double().numpy(), x.mean(1).numpy(), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(b.running_var.double().numpy(), x.var(1, unbiased=True).numpy(), rtol=1e-4, atol=1e-6)


def test_bn_chunks_partition_every_frame_in_nearly_equal_batches():
    """``bn_chunks``: ceil(n / batch) chunks (at most ``max_batches``, at most n // min_size), each
    <= batch (raised to min_size) and >= min_size, sizes differing by at most one, together every frame once (a
    permutation of the first frames when ``max_batches`` cuts), independent of ``min_size`` when it
    does not bind (torchrun forwards the same batches as one process)."""
    from placerec.train import bn_chunks

    for n in range(0, 75):
        for batch in (1, 2, 5, 18, 24, 80):
            for mb, ms in ((200, 1), (3, 1), (200, 2), (200, 4)):
                ch = bn_chunks(n, batch, seed=n, max_batches=mb, min_size=ms)
                b = max(batch, ms)  # a batch below the world size is raised to it
                k = min(math.ceil(n / b), mb, n // ms)
                assert len(ch) == k, (n, batch, mb, ms)
                if not k:
                    continue
                sizes = [len(c) for c in ch]
                assert max(sizes) <= b and min(sizes) >= ms and max(sizes) - min(sizes) <= 1
                used = np.concatenate(ch)
                assert len(np.unique(used)) == len(used) == min(n, k * b) and used.max() < n
                if ms > 1 and k == math.ceil(n / batch):
                    assert all(np.array_equal(a, b) for a, b in zip(ch, bn_chunks(n, batch, seed=n)))
    assert [len(c) for c in bn_chunks(60, 24)] == [20, 20, 20]  # the demo's 60 real frames: all of them


def test_recompute_bn_stats_averages_the_statistics_of_chunks_covering_every_frame():
    """Precise BN over 14 frames in batches of at most 4: 4 chunks of 4, 4, 3, 3 frames of the
    seeded permutation (sizes worked out by hand, not with ``bn_chunks``), every frame once; each
    BN layer's running mean / var = the plain average over the 4 chunks of the per-chunk mean /
    unbiased variance of the layer's input (hooks on a train-mode forward of each chunk; train mode
    normalises by batch statistics, so those inputs do not depend on the running ones). The old
    rule (3 full batches, 2 frames dropped) gives other statistics."""
    from _bn import assert_bn_stats, bn_input_stats

    from placerec.config import ModelConfig
    from placerec.data import from_arrays
    from placerec.model import build_model
    from placerec.train import recompute_bn_stats

    rng = np.random.default_rng(5)
    ps = from_arrays(rng.uniform(1, 60, (14, 16, 64)).astype(np.float32), np.zeros((14, 3)), max_range=80.0)
    m = build_model(ModelConfig(backbone="tiny", tiny_width=4), 1, seed=0).eval()

    def chunk_stats(idx):
        return bn_input_stats(m, lambda net: net(ps.batch(idx), whiten=False))

    order = np.random.default_rng(7).permutation(14)
    bounds = np.cumsum([0, 4, 4, 3, 3])
    per_chunk = [chunk_stats(order[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
    old_rule = [chunk_stats(order[a:a + 4]) for a in (0, 4, 8)]
    assert recompute_bn_stats(m, ps, 4, "cpu", seed=7) == 4
    got = [b for b in m.modules() if isinstance(b, torch.nn.BatchNorm2d)]
    assert all(int(b.num_batches_tracked) == 4 for b in got)
    assert_bn_stats(m, [(np.mean([c[k][0] for c in per_chunk], 0), np.mean([c[k][1] for c in per_chunk], 0))
                        for k in range(len(per_chunk[0]))])
    old_mean = np.mean([c[0][0] for c in old_rule], 0)
    assert not np.allclose(got[0].running_mean.double().numpy(), old_mean, rtol=1e-3, atol=1e-5)
