"""Calibrate and check the OS1 LiDAR noise model against the real OS1-128 frames (issue 18, A9).

    python tests/benchmarks/noise_calibration.py [--fit] [--out tests/benchmarks/results]

Real data: the three OS1-128 frames (fw 2.3.0, 1024x10, a street crossing) in
``../shared/realdata/ouster`` read with :func:`sim.io.real.read_ouster`. Sim: the ``os1-128``
preset cast (Embree, CPU) in a *comparable scene* built here -- flat ground and four building
blocks around a crossing, the sensor at the real frames' height above the ground, from the real
frames' poses -- whose two reflectivities (ground, walls) are fitted to the real frames under
the sim's own intensity model ``I = reflectivity * cos(incidence)``. Compared, on the same masks
and with the same estimators (so an estimator's bias is in both):

* return rate per beam over the front 270 degrees (the rear 90 degrees see the recording car);
  the headline number is the near-ground rate, beams at or below -6 deg (ground within 19 m);
* range noise: the along-beam residual of local plane fits (:mod:`sim.sensors.noise_stats`),
  robust sigma per range bin for surfaces seen near normal (walls, incidence < 45 deg) and at
  grazing incidence (the ground, > 70 deg);
* the intensity histogram. Real intensity is Ouster's calibrated REFLECTIVITY byte / 100
  (fw >= 2.1: 0-100 = Lambertian 0-100 %, above = retro-reflectors, clipped to 1) [ASSUMED: the
  Ouster manual is not in shared/]; the reader's ``intensity`` is byte / 255.

``--fit`` re-derives the calibrated parameters (printed; the preset table in
``sim/sensors/presets.py`` holds them): range noise by least squares on the real per-bin sigmas
divided by the estimator's gain (measured on a sim cast with a known sigma per range); dropout (base,
detection range, steepness) by least squares on the near-ground return rate per beam, the
expected rate computed from the noise-free cast with the model's formula. Prints a table and
writes ``noise_calibration.png`` (real vs sim before vs sim after) and ``noise_calibration.json``.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sim.sensors.noise_stats import binned, panorama_from_real, plane_residuals, return_rate_by_row  # noqa: E402
from sim.sensors.spec import NoiseModel  # noqa: E402

REAL = ROOT.parent / "shared" / "realdata" / "ouster"
PCAP = REAL / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = REAL / "OS-1-128_v2.3.0_1024x10.json"
POSES = REAL / "OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt"
# the os1-128 / os1-64 preset noise before this calibration ([ASSUMED], "3 cm accuracy class")
BEFORE = NoiseModel(range_sigma_m=0.03, dropout_base=0.002, dropout_range=0.08, dropout_low_intensity=0.4)
NEAR_GROUND_DEG = -6.0   # beams at or below: the ground within ~19 m of a 2 m high sensor
FIT_ROWS_DEG = -4.0      # beams at or below take part in the dropout fit (ground within ~28 m)
FRONT_DEG = 135.0        # |azimuth| kept (the rear sees the recording vehicle)
RANGE_EDGES = [2.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0, 50.0]
INC_CLASSES = {"walls (<45 deg)": (0.0, 45.0), "ground (>70 deg)": (70.0, 90.0)}
# intensity bins on whole reflectivity bytes (the real values are byte / 100), log-spaced
I_EDGES = (np.unique(np.round(np.geomspace(1, 100, 20))) - 0.5) / 100.0  # the last bin takes all >= 0.95
SEED = 18
GROUND_FIT_MAX_M = 12.0  # ground bins up to this range take part in the range-noise fit
# the frames' ranges are whole multiples of 8 mm (profile RNG15_RFL8_NIR8): a uniform quantisation
# error of 8 / sqrt(12) = 2.3 mm is the least constant sigma the fit may give
RANGE_STEP_M = 0.008
FLOOR_WEIGHT = 0.1       # weight of a log-ratio of the detection floor against a return-rate point


def real_frames():
    """[(valid, points, intensity_lambertian, pose)] of the three real frames (panorama layout)."""
    import warnings

    from sim.io.real import read_ouster

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = read_ouster(PCAP, META, poses=POSES)
    out = []
    for f in seq:
        v, p, inten = panorama_from_real(f)
        out.append((v, p, np.clip(inten * 255.0 / 100.0, 0.0, 1.0).astype(np.float32), f.pose))
    return seq.spec, out


def comparable_scene(ground_refl: float, wall_refl: float):
    """A street crossing: a 240 m ground square, four 15 m high blocks whose walls stand at
    x = -12 and +22 m and y = -10 and +14 m from the sensor (as in the real frames), parked cars."""
    from sim.procedural import primitives as prim
    from sim.scene import Instance, Material, Part, Prefab, Scene

    s = Scene("noise-calibration")
    s.add_material(Material("ground", reflectivity=float(ground_refl)))
    s.add_material(Material("wall", reflectivity=float(wall_refl)))
    s.add_prefab(Prefab("ground", [Part("main", prim.plane(np.random.default_rng(0), size=(240.0, 240.0))["main"])],
                        layer="road", material="ground"))
    s.add_instance(Instance("ground"))
    blocks = []
    for x0, x1 in ((-110.0, -12.0), (22.0, 110.0)):
        for y0, y1 in ((-110.0, -10.0), (14.0, 110.0)):
            blocks.append(prim.box_between((x0, y0, 0.0), (x1, y1, 15.0)))
    s.add_prefab(Prefab("blocks", [Part("main", prim.merge(blocks))], layer="building", material="wall"))
    s.add_instance(Instance("blocks"))
    # parked cars (4.5 x 1.8 x 1.5 m boxes) along both kerbs and across the side street: faces
    # seen near normal incidence at 4-40 m, like the real frames' cars, kiosks and facades
    cars = [prim.box_between((x, y, 0.0), (x + 4.5, y + 1.8, 1.5))
            for x in (-40.0, -30.0, -20.0, -9.0, 5.0, 30.0, 40.0) for y in (-8.5, 11.2)]
    cars += [prim.box_between((x, y, 0.0), (x + 1.8, y + 4.5, 1.5)) for x in (-10.5, 19.0) for y in (-30.0, -20.0, 20.0, 30.0)]
    cars += [prim.box_between((5.0, -6.5, 0.0), (6.5, -5.0, 2.5)), prim.box_between((-7.0, 7.0, 0.0), (-5.5, 8.5, 2.5))]  # kiosks
    s.add_prefab(Prefab("cars", [Part("main", prim.merge(cars))], layer="car", material="wall"))
    s.add_instance(Instance("cars"))
    return s


def front_mask(spec) -> np.ndarray:
    az = spec.column_azimuth_deg()
    return np.broadcast_to(np.abs(az)[None, :] <= FRONT_DEG, spec.shape)


def expected_return_rate(nm: NoiseModel, spec, clean) -> np.ndarray:
    """(N, H, W) probability that each ray of a noise-free cast returns under ``nm`` (the
    kernel's dropout formula; range-limit losses of the range noise neglected)."""
    r = clean.range.astype(np.float64)
    inten = clean.intensity.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        p = nm.dropout_base + nm.dropout_range * (r / spec.max_range) ** 2 + nm.dropout_low_intensity * (1 - inten) ** 4
        if nm.detection_range_m > 0:
            s = inten * nm.detection_range_m ** 2 / np.maximum(r, 1e-9) ** 2
            p = p + 1.0 / (1.0 + s ** nm.detection_steepness)
    return np.where(clean.hit, 1.0 - np.clip(p, 0.0, 1.0), 0.0)


def sigma_model(theta, r, tan_inc):
    s0, a, b = theta
    return np.sqrt(s0 ** 2 + (a * r) ** 2 + (b * r * np.minimum(tan_inc, 10.0)) ** 2)


def residual_stats(frames, o, d):
    """Per incidence class: robust sigma per range bin, counts, median range and tan(incidence)."""
    prs = [plane_residuals(p, v, o, d) for v, p in frames]
    res = np.concatenate([q.residual[q.ok] for q in prs])
    rng = np.concatenate([q.range_m[q.ok] for q in prs])
    inc = np.concatenate([q.incidence_deg[q.ok] for q in prs])
    out = {}
    for name, (lo, hi) in INC_CLASSES.items():
        m = (inc >= lo) & (inc < hi)
        sig, cnt = binned(res[m], rng[m], RANGE_EDGES)
        med_r, _ = binned(rng[m], rng[m], RANGE_EDGES, stat=np.median)
        med_t, _ = binned(np.tan(np.radians(inc[m])), rng[m], RANGE_EDGES, stat=np.median)
        out[name] = {"sigma": sig, "count": cnt, "range": med_r, "tan": med_t}
    return out, prs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fit", action="store_true", help="re-derive the calibrated parameters")
    ap.add_argument("--out", default=str(ROOT / "tests" / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    if not PCAP.is_file():
        print(f"noise_calibration: {REAL} is absent (the real OS1-128 frames); nothing to compare")
        return 2
    import sim
    from sim.backends import get_raycaster
    from sim.sensors.presets import LIDAR_PRESETS

    t0 = time.time()
    real_spec, real = real_frames()
    spec = sim.lidar_preset("os1-128")
    H, W = spec.shape
    el = spec.row_elevation_deg()
    o, d = spec.ray_pattern()
    front = front_mask(spec)

    # -- real statistics ----------------------------------------------------------------------
    rv = np.stack([f[0] for f in real])
    real_rate = np.mean([return_rate_by_row(v, front) for v in rv], axis=0)
    real_res, real_prs = residual_stats([(f[0], f[1]) for f in real], o, d)
    real_int = np.concatenate([f[2][f[0]] for f in real])
    # ground height and the scene's reflectivities (sim intensity model: refl * cos(incidence))
    g = [(q.ok & (q.incidence_deg > 70) & (el[:, None] <= NEAR_GROUND_DEG), f) for q, f in zip(real_prs, real)]
    height = -float(np.median(np.concatenate([f[1][m][:, 2] for m, f in g])))
    cos_g = np.concatenate([np.cos(np.radians(q.incidence_deg[m])) for q, (m, _) in zip(real_prs, g)])
    i_g = np.concatenate([f[2][m] for m, f in g])
    ground_refl = float(np.clip(np.median(i_g / cos_g), 0.01, 1.0))
    wm = [(q.ok & (q.incidence_deg < 45) & (q.range_m > 3), f) for q, f in zip(real_prs, real)]
    i_w = np.concatenate([f[2][m] for m, f in wm])
    cos_w = np.concatenate([np.cos(np.radians(q.incidence_deg[m])) for q, (m, _) in zip(real_prs, wm)])
    wall_refl = float(np.clip(np.median(i_w / cos_w), 0.01, 1.0))
    # the detection floor: the 0.1 % lowest intensity returned per range bin
    floor_edges = [20.0, 30.0, 45.0, 70.0, 100.0, 150.0]
    real_r = np.concatenate([np.linalg.norm(f[1], axis=-1)[f[0]] for f in real])
    floor, floor_n = binned(real_int, real_r, floor_edges, stat=lambda x: float(np.percentile(x, 0.1)), min_count=20)

    # -- sim casts ----------------------------------------------------------------------------
    scene = comparable_scene(ground_refl, wall_refl)
    rc = get_raycaster(scene, "embree")
    base = np.eye(4)
    base[2, 3] = height
    poses = np.stack([base @ (f[3] if f[3] is not None else np.eye(4)) for f in real])
    clean = rc.cast(spec, poses, seed=SEED)
    after_nm = LIDAR_PRESETS["os1-128"].realistic_noise
    known = after_nm

    def cast(nm):
        return rc.cast(spec.with_(noise=nm), poses, seed=SEED)

    def sim_res(sc):
        return residual_stats([(sc.hit[k], sc.points[k].astype(np.float64)) for k in range(len(sc))], o, d)[0]

    # the estimator's gain per bin: its sigma on a sim cast with a known sigma per ray (the
    # calibrated model itself: the estimator is not linear -- edges and fit errors add, the range
    # gate cuts -- so the gain is taken at the real magnitude; --fit then is a fixed-point step,
    # run until the preset stops changing)
    ks = cast(known)
    kprs = [plane_residuals(ks.points[k].astype(np.float64), ks.hit[k], o, d) for k in range(len(ks))]
    gain = {}
    for name, (lo, hi) in INC_CLASSES.items():
        est, true = [], []
        sel = [q.ok & (q.incidence_deg >= lo) & (q.incidence_deg < hi) for q in kprs]
        res_k = np.concatenate([q.residual[m] for q, m in zip(kprs, sel)])
        rng_k = np.concatenate([q.range_m[m] for q, m in zip(kprs, sel)])
        tan_k = np.tan(np.radians(np.concatenate([q.incidence_deg[m] for q, m in zip(kprs, sel)])))
        est, _ = binned(res_k, rng_k, RANGE_EDGES)
        theta = (known.range_sigma_m, known.range_sigma_per_m, known.range_sigma_footprint_rad)
        true, _ = binned(sigma_model(theta, rng_k, tan_k), rng_k, RANGE_EDGES, stat=np.median)
        gain[name] = est / true

    fitted = None
    if args.fit:
        from scipy.optimize import least_squares

        rows, sig, rr, tt, ww = [], [], [], [], []
        for k, v in real_res.items():
            ok = np.isfinite(v["sigma"]) & np.isfinite(gain[k]) & (v["count"] >= 100)
            if k.startswith("ground"):  # farther, the road's own shape (crown, kerbs) dominates
                ok &= np.asarray(RANGE_EDGES[1:]) <= GROUND_FIT_MAX_M
            sig.append(v["sigma"][ok] / gain[k][ok])
            rr.append(v["range"][ok])
            tt.append(v["tan"][ok] if k.startswith("ground") else np.zeros(ok.sum()))
            ww.append(np.sqrt(v["count"][ok]))
        sig, rr, tt, ww = map(np.concatenate, (sig, rr, tt, ww))
        fr = least_squares(lambda th: ww * (np.log(sigma_model(th, rr, tt)) - np.log(sig)), [0.01, 1e-3, 1e-3],
                           bounds=([RANGE_STEP_M / np.sqrt(12), 0, 0], [0.2, 0.01, 0.01]))
        fit_rows = (el <= FIT_ROWS_DEG)
        tgt = real_rate[fit_rows]

        def rate_of(th):
            nm = NoiseModel(dropout_base=th[0], detection_range_m=th[1], detection_steepness=th[2])
            p = expected_return_rate(nm, spec, clean)
            return (p * front).sum(axis=(0, 2))[fit_rows] / (front.sum(axis=1)[fit_rows] * len(poses))

        # the detection floor: the model's intensity detected with 10 % probability at the bin's
        # middle range should be the real floor (in sim units: times the sim's two-way attenuation)
        fl_ok = np.isfinite(floor) & (floor >= 0.02)  # lower floors are the byte's quantisation (1/100)
        r_mid = 0.5 * (np.asarray(floor_edges[:-1]) + np.asarray(floor_edges[1:]))[fl_ok]
        fl_sim = floor[fl_ok] * np.exp(-2 * spec.attenuation_per_m * r_mid)

        def resid(th):
            i10 = (r_mid / th[1]) ** 2 * 9.0 ** (-1.0 / th[2])
            return np.concatenate([rate_of(th) - tgt, FLOOR_WEIGHT * np.log(i10 / fl_sim)])

        fd = least_squares(resid, [0.005, 150.0, 4.0], bounds=([0, 10.0, 0.5], [0.2, 2000.0, 30.0]))
        fitted = {"range_sigma_m": fr.x[0], "range_sigma_per_m": fr.x[1], "range_sigma_footprint_rad": fr.x[2],
                  "dropout_base": fd.x[0], "detection_range_m": fd.x[1], "detection_steepness": fd.x[2]}
        print("fitted:", json.dumps({k: float(f"{v:.4g}") for k, v in fitted.items()}))

    before, after = cast(BEFORE), cast(after_nm)
    sims = {"sim before": before, "sim after": after}

    # -- table --------------------------------------------------------------------------------
    ng = el <= NEAR_GROUND_DEG

    def near_ground(v):
        return float((v & front)[:, ng].sum() / (front[ng].sum() * len(v)))

    rate = {"real": near_ground(rv), **{k: near_ground(s.hit) for k, s in sims.items()},
            "sim clean": near_ground(clean.hit)}
    overall = {"real": float((rv & front).mean() / front.mean()),
               **{k: float((s.hit & front).mean() / front.mean()) for k, s in sims.items()}}
    res = {"real": real_res, **{k: sim_res(s) for k, s in sims.items()}}
    ints = {"real": real_int, **{k: s.intensity[s.hit] for k, s in sims.items()}}
    lines = [f"noise_calibration: OS1-128 real ({len(real)} frames) vs sim (os1-128 preset, comparable scene: "
             f"sensor {height:.2f} m above ground, reflectivity ground {ground_refl:.3f} walls {wall_refl:.3f}, "
             f"embree, seed {SEED})",
             f"machine: {platform.machine()} {platform.processor() or ''} {platform.system()}, numpy {np.__version__}",
             "",
             f"{'statistic':44s} {'real':>9s} {'sim before':>11s} {'sim after':>10s}",
             f"{'return rate, beams <= %g deg (front 270 deg)' % NEAR_GROUND_DEG:44s} {rate['real']:9.3f} "
             f"{rate['sim before']:11.3f} {rate['sim after']:10.3f}",
             f"{'return rate, all beams (scene-dependent)':44s} {overall['real']:9.3f} {overall['sim before']:11.3f} "
             f"{overall['sim after']:10.3f}"]
    for k in INC_CLASSES:
        for b in range(len(RANGE_EDGES) - 1):
            vals = [res[n][k]["sigma"][b] for n in ("real", "sim before", "sim after")]
            cnt = res["real"][k]["count"][b]
            if not np.isfinite(vals[0]) or cnt < 100:
                continue
            lab = f"range noise cm, {k.split(' ')[0]} {RANGE_EDGES[b]:g}-{RANGE_EDGES[b + 1]:g} m (n={cnt})"
            lines.append(f"{lab:44s} " + " ".join(f"{100 * x:{w}.2f}" for x, w in zip(vals, (9, 11, 10))))
    for q in (10, 50, 90):
        lab = f"intensity p{q} (real: reflectivity/100)"
        lines.append(f"{lab:44s} " + " ".join(f"{np.percentile(ints[n], q):{w}.3f}" for n, w in
                                               zip(("real", "sim before", "sim after"), (9, 11, 10))))
    nm = after_nm
    for b in range(len(floor_edges) - 1):
        if not np.isfinite(floor[b]):
            continue
        rmid = 0.5 * (floor_edges[b] + floor_edges[b + 1])
        i90 = (rmid / nm.detection_range_m) ** 2 * 9.0 ** (-1.0 / nm.detection_steepness) if nm.detection_range_m else 0
        lines.append(f"{'detect floor %g-%g m: real p0.1 I / model I(p=10%%)' % (floor_edges[b], floor_edges[b + 1]):44s} "
                     f"{floor[b]:9.4f} {'':>11s} {i90:10.4f}")
    lines.append(f"\ntime {time.time() - t0:.1f} s")
    print("\n".join(lines))

    # -- plot ---------------------------------------------------------------------------------
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 4, figsize=(20, 4.8))
    colors = {"real": "k", "sim before": "tab:red", "sim after": "tab:blue"}
    ax[0].plot(real_rate, el, color="k", label="real")
    for k, s in sims.items():
        ax[0].plot(np.mean([return_rate_by_row(s.hit[i], front) for i in range(len(s))], axis=0), el,
                   color=colors[k], label=k)
    ax[0].axhline(NEAR_GROUND_DEG, color="0.6", ls=":")
    ax[0].set(xlabel="return rate (front 270 deg)", ylabel="beam elevation (deg)", title="return rate by beam")
    ax[0].legend()
    mids = 0.5 * (np.asarray(RANGE_EDGES[:-1]) + np.asarray(RANGE_EDGES[1:]))
    ax[2].set_yscale("log")
    for a, k in zip(ax[1:3], INC_CLASSES):
        for n in ("real", "sim before", "sim after"):
            a.plot(mids, 100 * res[n][k]["sigma"], "o-", color=colors[n], label=n)
        a.set(xlabel="range (m)", ylabel="plane-fit residual sigma (cm)", title=f"range noise, {k}")
        a.legend()
    for n in ("real", "sim before", "sim after"):
        h, _ = np.histogram(np.clip(ints[n], 0.0, I_EDGES[-1] - 1e-6), I_EDGES)
        ax[3].stairs(h / h.sum() / np.diff(np.log10(I_EDGES)), I_EDGES, color=colors[n], label=n)
    ax[3].set(xscale="log", xlim=(I_EDGES[0], I_EDGES[-1]), xlabel="intensity (real: reflectivity byte / 100)", ylabel="density per decade",
              title="intensity histogram")
    ax[3].legend()
    fig.tight_layout()
    png = out / "noise_calibration.png"
    from sim.io.atomic import atomic_save_figure, atomic_write_json

    fig.set_dpi(80)
    atomic_save_figure(png, fig)

    summary = {"near_ground_rate": rate, "overall_rate": overall, "height_m": height, "ground_refl": ground_refl,
               "wall_refl": wall_refl, "real_rate_by_beam": real_rate.round(4).tolist(), "elevation_deg": el.round(3).tolist(),
               "range_edges_m": RANGE_EDGES,
               "range_sigma_m": {n: {k: [None if not np.isfinite(x) else round(float(x), 5) for x in v[k]["sigma"]]
                                     for k in INC_CLASSES} for n, v in res.items()},
               "fitted": fitted}
    atomic_write_json(out / "noise_calibration.json", summary)
    print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
