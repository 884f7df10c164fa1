"""Tests of lab.weight: geometry, features, metric, splits, skips, punnets, ablation, config.

A private fixture renders ellipsoid "berries" into a depth map in the Dataset-1
layout (so these tests do not depend on lab.synth).
"""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pandas as pd
import pytest

from lab import weight as W
from lab.camera import CameraModel
from lab.config import load_params
from lab.masks import segmentation_to_mask
from lab.papers import P1_PCW_TOLERANCES
from lab.params import ConfigError, load_config

INTR = CameraModel.from_params({"fx": 612.41, "fy": 610.65, "cx": 314.25, "cy": 237.78, "width": 640, "height": 480})
#: the weight section of params.yaml (the values the stage runs with)
CFG = load_config(W.WeightConfig, None, section="weight")
FEAT = CFG.features


def _cfg(data_dir, **over) -> W.WeightConfig:
    """The stage's config on a test folder; ``over`` replaces top-level keys, ``rf={...}`` etc.
    replace keys of a nested section."""
    nested = {k: dataclasses.replace(getattr(CFG, k), **over.pop(k)) for k in list(over)
              if isinstance(over[k], dict) and dataclasses.is_dataclass(getattr(CFG, k))}
    return dataclasses.replace(CFG, **{"data_dir": str(data_dir), "n_jobs": 1, "limit_images": 0, **nested, **over})


# --------------------------------------------------------------------------- fixture


def _render_ellipsoids(berries, *, h=480, w=640, intr=INTR, background_m=1.0):
    """Ray-cast axis-aligned ellipsoids (centre (3,), radii (3,), m) -> depth mm, id map."""
    v, u = np.mgrid[0:h, 0:w]
    dx, dy = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    depth = np.full((h, w), background_m)
    ids = np.full((h, w), -1)
    for k, (c, r) in enumerate(berries):
        c, r = np.asarray(c, float), np.asarray(r, float)
        d = np.stack([dx, dy, np.ones_like(dx)], -1) / r
        o = -c / r
        a = (d * d).sum(-1)
        b = 2 * (d * o).sum(-1)
        cc = (o * o).sum() - 1
        disc = b * b - 4 * a * cc
        hit = disc > 0
        t = np.where(hit, (-b - np.sqrt(np.where(hit, disc, 0))) / (2 * a), np.inf)
        nearer = hit & (t < depth)
        depth[nearer] = t[nearer]
        ids[nearer] = k
    return np.round(depth * 1000).astype(np.uint16), ids


def make_dataset(folder, *, n_images=6, seed=0, holes=0.02):
    """Write a tiny Dataset-1 (contract layout) of ellipsoid berries; returns the folder."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n_images):
        stem = f"s{i:03d}"
        berries = []
        for k in range(4):
            z = rng.uniform(0.3, 0.5)
            c = np.array([(-0.12 + 0.08 * k) * z / 0.4, rng.uniform(-0.05, 0.05), z])
            rx = rng.uniform(0.011, 0.018)
            berries.append((c, np.array([rx, rx * rng.uniform(1.1, 1.4), rx])))
        depth, ids = _render_ellipsoids(berries)
        depth[rng.random(depth.shape) < holes] = 0
        rgb = np.zeros(depth.shape + (3,), np.uint8)
        rgb[ids >= 0] = (200, 30, 40)
        cv2.imwrite(str(folder / f"{stem}_rgb.png"), rgb[..., ::-1])
        np.save(folder / f"{stem}_rdepth.npy", depth)
        anns, labels, truth = [], [], []
        for k, (c, r) in enumerate(berries):
            m = (ids == k).astype(np.uint8)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            seg = [cc.reshape(-1).astype(float).tolist() for cc in cs if len(cc) >= 3]
            ys, xs = np.nonzero(m)
            kp = np.zeros((5, 3))
            for row, end in ((1, c - [0, r[1], 0]), (2, c + [0, r[1], 0])):  # top, bottom: the long (y) axis
                kp[row] = [*(INTR.K @ end)[:2] / end[2], 2]
            vol = 4 / 3 * math.pi * np.prod(r) * 1e6
            dens = rng.normal(1.0, 0.03)
            wgt = vol * dens
            bid = 10 * i + k
            anns.append({"bbox": [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())], "bbox_mode": 0,
                         "segmentation": seg, "category_id": 0, "keypoints": kp.ravel().tolist(), "berry_id": bid})
            labels.append([bid, wgt, 0, 0, 0, xs.mean(), ys.mean()])
            truth.append({"berry_id": bid, "volume_cm3": vol, "density_g_cm3": dens, "weight_g": wgt,
                          "distance_m": float(np.linalg.norm(c))})
        (folder / f"{stem}.json").write_text(json.dumps(
            {"file_name": f"{stem}_rgb.png", "image_id": i, "height": 480, "width": 640, "annotations": anns}))
        np.save(folder / f"{stem}_label.npy", np.array(labels))
        (folder / f"{stem}_truth.json").write_text(json.dumps(
            {"berries": truth, "intrinsics": {"fx": INTR.fx, "fy": INTR.fy, "cx": INTR.cx, "cy": INTR.cy}}))
    return folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("d1") / "dataset1")


# --------------------------------------------------------------------------- geometry


def _sphere(n, r, rng):
    p = rng.normal(size=(n, 3))
    return r * p / np.linalg.norm(p, axis=1, keepdims=True)


def test_full_sphere_hull_volume_within_3pct():
    r = 0.015
    pts = _sphere(3000, r, np.random.default_rng(1)) + [0.02, -0.01, 0.4]
    v, t = W.convex_hull(pts)
    vol = W.hull_volume(v, t)
    assert vol == pytest.approx(4 / 3 * math.pi * r**3, rel=0.03)


def test_mirrored_shell_recovers_sphere_volume():
    """The visible front half, mirrored about the rim plane, closes the sphere."""
    r, rng = 0.015, np.random.default_rng(2)
    p = _sphere(4000, r, rng)
    front = p[p[:, 2] <= 0] + [0, 0, 0.4]
    closed = W.closed_shell(front, rim_z=None, rim_quantile=1.0)
    vol = W.hull_volume(*W.convex_hull(closed))
    assert vol == pytest.approx(4 / 3 * math.pi * r**3, rel=0.05)


def test_berry_features_on_rendered_ellipsoid():
    c, r = np.array([0.0, 0.0, 0.4]), np.array([0.015, 0.02, 0.015])
    depth, ids = _render_ellipsoids([(c, r)])
    f = W.berry_features(depth, ids == 0, INTR, cfg=FEAT, rev=CFG.revolution, seed=0)
    assert set(c for g in W.FEATURE_GROUPS.values() for c in g) <= set(f)
    vol_true = 4 / 3 * math.pi * np.prod(r) * 1e6
    # the visible part of a near ellipsoid is a little less than half and the steep
    # rim is under-sampled (1 mm depth steps): the mirrored hull is biased low
    assert 0.7 < f["hull_volume_cm3"] / vol_true < 1.05
    assert abs(f["pc1_y"]) > 0.9  # long axis is image-vertical
    assert 0.6 < f["mask_fill"] <= 0.8  # ellipse in its box: pi/4
    assert sum(f[f"hist_{i:02d}"] for i in range(12)) == ((ids == 0) & (depth > 0)).sum()  # every gated depth
    assert f["revolution_volume_cm3"] / vol_true == pytest.approx(1.0, abs=0.1)  # the mask's own axis (no key-points)


@pytest.mark.parametrize("case", ["empty", "zero_depth"])
def test_bad_berry_raises_skip(case):
    depth = np.full((480, 640), 400, np.uint16)
    mask = np.zeros_like(depth, bool)
    if case == "zero_depth":
        mask[100:150, 100:150] = True
        depth[:] = 0
    with pytest.raises(W.SkipBerry) as e:
        W.berry_features(depth, mask, INTR, cfg=FEAT, rev=CFG.revolution, seed=0)
    assert e.value.reason == ("empty_mask" if case == "empty" else "no_depth")


# --------------------------------------------------------------------------- metric, splits


def test_pcw_hand_made():
    true = np.array([10.0, 20.0, 40.0, 50.0])
    pred = np.array([10.4, 22.0, 48.0, 35.0])  # rel errors 0.04, 0.10, 0.20, 0.30
    r = W.pcw(pred, true)
    assert r[0.05] == 25.0
    assert r[0.10] == 50.0 and r[0.15] == 50.0
    assert r[0.20] == 75.0 and r[0.25] == 75.0
    assert r[0.30] == 100.0
    assert W.mae(pred, true) == pytest.approx((0.4 + 2 + 8 + 15) / 4)


def test_splits_never_share_an_image():
    groups = np.repeat([f"img{i}" for i in range(20)], np.arange(1, 21) % 5 + 1)
    splits = W.image_splits(groups, seeds=range(6), test_size=0.3)
    assert len(splits) == 6
    tests = []
    for tr, te in splits:
        assert not set(groups[tr]) & set(groups[te])
        assert len(tr) + len(te) == len(groups)
        tests.append(tuple(sorted(set(groups[te]))))
    assert len(set(tests)) > 1  # seeds differ


# --------------------------------------------------------------------------- punnets


def test_punnet_sorting_hand_made():
    true = np.full(9, 100.0)
    r = W.sort_punnets(true, true, label_g=250, margin=0.0)
    assert r["n_punnets"] == 3 and r["berries_per_punnet"] == 3
    assert r["underweight_share"] == 0 and r["giveaway_g"] == 50 and r["leftover_berries"] == 0
    over = W.sort_punnets(true * 2, true, label_g=250, margin=0.0)  # estimates twice the truth
    assert over["n_punnets"] == 4 and over["underweight_share"] == 100 and over["leftover_berries"] == 1
    cmp = W.punnet_comparison(true, true, mean_weight_g=125.0, label_g=250, margin=0.0, n_stream=100, seed=0)
    assert cmp["true"]["underweight_share"] == 0
    assert cmp["blind"]["underweight_share"] == 100  # assumes 125 g: 2 berries = 200 g


# --------------------------------------------------------------------------- dataset level


def test_extract_dataset_counts_skips(dataset, tmp_path):
    import shutil

    d = tmp_path / "d1"
    shutil.copytree(dataset, d)
    j = json.loads((d / "s000.json").read_text())
    j["annotations"][0]["segmentation"] = []  # empty mask
    (d / "s000.json").write_text(json.dumps(j))
    depth = np.load(d / "s001_rdepth.npy")
    depth[:] = 0  # all-zero depth: 4 berries without points
    np.save(d / "s001_rdepth.npy", depth)
    data = W.extract_dataset(_cfg(d), progress=False)
    assert data.skipped == {"empty_mask": 1, "no_depth": 4}
    assert len(data.table) == 6 * 4 - 5
    assert data.clouds.shape == (19, 256, 3)
    assert data.crops.shape == (19, 4, 48, 48)


def test_features_track_truth_and_ablation_runs(dataset):
    data = W.extract_dataset(_cfg(dataset, n_jobs=2), progress=False)
    t = data.table
    assert len(t) == 24 and not data.skipped
    # mirrored hull volume follows the true volume
    ratio = t["hull_volume_cm3"] / t["volume_cm3"]
    assert 0.7 < ratio.median() < 1.1
    assert np.corrcoef(t["hull_volume_cm3"], t["volume_cm3"])[0, 1] > 0.9
    assert np.corrcoef(t["distance_m"], t["true_distance_m"])[0, 1] > 0.95
    cfg = _cfg(dataset, seeds=[0, 1], test_size=0.34, deep_seeds=None,
               methods=["revolution", "revolution_rf", "revolution_nokp", "rf_revolution_cues", "rf_p1_pca", "rf_p1", "svr_p1",
                        "rf_p1_pca_volume", "pointnet", "cnn", "oracle"],
               rf={"n_estimators": 20, "n_jobs": 1},
               pointnet={"epochs": 1, "width": 8, "batch_size": 8}, cnn={"epochs": 1, "width": 4, "batch_size": 8})
    res = W.run_ablation(data, cfg, progress=False)
    s = W.summarise(res["predictions"])
    assert set(s) == set(cfg.methods)
    assert s["oracle"]["pcw@0.10"]["mean"] == 100.0  # density spread 3 %
    assert s["revolution"]["pcw@0.10"]["mean"] == 100.0  # exact solids of revolution, key-points on the axis
    assert W.best_camera_only(s) != "oracle"
    assert set(res["importances"]["feature"]) == set(W.feature_columns("p1_pca"))
    for m in s.values():
        assert 0 <= m["pcw@0.05"]["mean"] <= m["pcw@0.30"]["mean"] <= 100
    eff = W.pca_effect(res["predictions"])
    assert eff["n_seeds"] == 2
    assert eff["mean"] == pytest.approx(s["rf_p1_pca"]["pcw@0.20"]["mean"] - s["rf_p1"]["pcw@0.20"]["mean"])
    pun = W.compare_punnets(res["predictions"], cfg.methods, mean_weight_g=float(t["weight_g"].mean()),
                            label_g=250.0, margin=0.0, n_stream=200, seed=0)
    assert set(pun) == set(cfg.methods) | {"true_weight", "weight_blind"}
    assert pun["true_weight"]["underweight_share"] == 0.0


def test_predicted_masks(dataset, tmp_path):
    with pytest.raises(FileNotFoundError, match="predicted-instance file not found"):
        W.extract_dataset(_cfg(dataset, masks="pred", predictions=str(tmp_path / "nope.json"),
                               predictions_images=None), progress=False)
    preds = {}
    for k in range(2):
        j = json.loads((dataset / f"s{k:03d}.json").read_text())
        preds[f"s{k:03d}_rgb.png"] = [{"segmentation": a["segmentation"], "score": 0.9} for a in j["annotations"][:3]]
    p = tmp_path / "pred.json"
    p.write_text(json.dumps(preds))
    pred_cfg = _cfg(dataset, masks="pred", predictions=str(p), predictions_images=None)
    data = W.extract_dataset(pred_cfg, progress=False)
    assert len(data.table) == 6
    assert data.skipped["gt_missed"] == 4 * 6 - 6
    # COCO results layout (one entry per instance, RLE masks, keyed by image_id)
    from pycocotools import mask as mask_utils

    j = json.loads((dataset / "s002.json").read_text())
    m = segmentation_to_mask(j["annotations"][1]["segmentation"], 480, 640)
    rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode()
    p.write_text(json.dumps([{"image_id": 2, "category_id": 1, "score": 0.8, "segmentation": rle}]))
    data = W.extract_dataset(pred_cfg, progress=False)
    assert data.table[["stem", "berry_id"]].values.tolist() == [["s002", 21]]
    # as the detection stage writes them: image ids of the converted COCO split, not of the
    # Dataset-1 JSONs; the COCO images file maps them back to the samples
    coco = tmp_path / "test.json"
    coco.write_text(json.dumps({"images": [{"id": 77, "file_name": "data/synthetic/dataset1/s002_rgb.png"}]}))
    p.write_text(json.dumps([{"image_id": 77, "category_id": 1, "score": 0.8, "segmentation": rle}]))
    coco_cfg = dataclasses.replace(pred_cfg, predictions_images=str(coco))
    data = W.extract_dataset(coco_cfg, progress=False)
    assert data.table[["stem", "berry_id"]].values.tolist() == [["s002", 21]]
    assert data.skipped.get("gt_missed") == 3  # only the predicted image is read: its 4 berries, 1 found
    p.write_text(json.dumps([{"image_id": 5, "category_id": 1, "score": 0.8, "segmentation": rle}]))
    with pytest.raises(ValueError, match="image_id 5 is not an image of"):
        W.extract_dataset(coco_cfg, progress=False)


def test_berry_masks_match_best_score_first(dataset):
    """Two predictions overlap one berry: the higher score takes it, whatever the file order."""
    from lab.datasets import read_dataset1_sample

    smp = read_dataset1_sample(dataset, "s003", rgb=False)
    a0, a1 = smp.annotations[0], smp.annotations[1]
    low = {"segmentation": a0["segmentation"], "score": 0.6}
    high = {"segmentation": a0["segmentation"], "score": 0.95}
    other = {"segmentation": a1["segmentation"], "score": 0.7}
    weak = {"segmentation": a1["segmentation"], "score": 0.1}  # below score_min
    masks, counts = W.berry_masks(smp, instances=[low, other, high, weak], match_iou=0.5, score_min=0.5)
    assert [bid for bid, _ in masks] == [a0["berry_id"], a1["berry_id"]]
    assert counts == {"pred_unmatched": 1, "gt_missed": len(smp.annotations) - 2}
    gt, none = W.berry_masks(smp, instances=None, match_iou=0.5, score_min=0.5)
    assert none == {} and len(gt) == len(smp.annotations)
    assert np.array_equal(gt[0][1], segmentation_to_mask(a0["segmentation"], smp.height, smp.width))


def test_cropped_cloud_equals_full_image_backprojection():
    """The features back-project the mask's box with a shifted principal point: the same
    points as lab.camera.backproject_mask on the whole image."""
    from lab.camera import backproject_mask

    depth, ids = _render_ellipsoids([(np.array([0.03, -0.02, 0.4]), np.array([0.015, 0.02, 0.015]))])
    mask = ids == 0
    ys, xs = np.nonzero(mask)
    y0, x0, y1, x1 = ys.min(), xs.min(), ys.max() + 1, xs.max() + 1
    sub = backproject_mask(INTR.crop(x0, y0, x1 - x0, y1 - y0), depth[y0:y1, x0:x1], mask[y0:y1, x0:x1])
    assert np.allclose(sub, backproject_mask(INTR, depth, mask), atol=1e-12)


# --------------------------------------------------------------------------- reports


def test_pca_effect_is_paired_by_seed():
    rows = []
    for seed, (hit_a, hit_b) in enumerate([(3, 1), (2, 2), (4, 1)]):  # berries within 20 % of 4
        for m, hits in (("rf_p1_pca", hit_a), ("rf_p1", hit_b)):
            pred = [10.0] * hits + [20.0] * (4 - hits)
            rows += [{"seed": seed, "method": m, "pred": p, "true": 10.0} for p in pred]
    eff = W.pca_effect(pd.DataFrame(rows))
    assert eff["per_seed"] == {0: 50.0, 1: 0.0, 2: 75.0}
    assert eff["mean"] == pytest.approx(125 / 3)
    assert eff["std"] == pytest.approx(np.std([50, 0, 75], ddof=1))
    with pytest.raises(ValueError, match="no seed has both"):
        W.pca_effect(pd.DataFrame(rows), without="svr_p1")


def test_pcw_curves_and_p1_table(tmp_path):
    summary = {m: {f"pcw@{t:.2f}": {"mean": 10.0 * i + t, "std": 1.0} for i, t in enumerate(P1_PCW_TOLERANCES)}
               for m in ("rf_p1_pca", "oracle")}
    curves = W.pcw_curves(summary)
    assert list(curves.columns) == ["tolerance", "rf_p1_pca", "oracle"]
    assert curves["oracle"].tolist() == pytest.approx([10.0 * i + t for i, t in enumerate(P1_PCW_TOLERANCES)])
    paths = W.write_pcw_curves(curves, tmp_path / "plots")
    assert sorted(p.name for p in paths) == ["pcw_curves.csv", "pcw_curves.json"]
    assert pd.read_csv(paths[0]).shape == (6, 3)
    assert json.loads(paths[1].read_text())[0]["tolerance"] == 0.05
    table = W.p1_comparison(summary)
    assert table.loc["rf_p1_pca", "P1 pcw@0.20"] == 81.99  # lab.papers, P1 Fig. 3
    assert "(P1 only) pointnet++" in table.index


# --------------------------------------------------------------------------- config


def test_config_matches_params_yaml_and_names_bad_keys():
    assert CFG.features.rim in ("axis", "edge", "all") and CFG.masks in ("gt", "pred")
    from lab.config import load_params
    from lab.params import to_dict

    section = load_params("weight")
    assert to_dict(CFG) == section
    missing = {k: v for k, v in section.items() if k != "test_size"}
    with pytest.raises(ConfigError, match="missing key 'test_size'"):
        load_config(W.WeightConfig, missing, section="weight")
    with pytest.raises(ConfigError, match="unknown key 'typo'"):
        load_config(W.WeightConfig, {**section, "typo": 1}, section="weight")
    with pytest.raises(ConfigError, match="rf.n_trees"):
        load_config(W.WeightConfig, {**section, "rf": {**section["rf"], "n_trees": 3}}, section="weight")


def test_bad_masks_mode_is_an_error(dataset):
    with pytest.raises(ValueError, match="masks must be 'gt' or 'pred'"):
        W.extract_dataset(_cfg(dataset, masks="predicted"), progress=False)
    section = load_params("weight")
    with pytest.raises(ConfigError, match="weight'.*masks must be 'gt' or 'pred', got 'predicted'"):
        load_config(W.WeightConfig, {**section, "masks": "predicted"}, section="weight")


# --------------------------------------------------------------------------- the notebook's report helpers


def test_pcw_plot_series():
    summary = {"rf": {"pcw@0.05": {"mean": 10.0, "std": 1.0}, "pcw@0.20": {"mean": 50.0, "std": 2.0}},
               "oracle": {"pcw@0.05": {"mean": 40.0, "std": 0.0}, "pcw@0.20": {"mean": 90.0, "std": 0.5}}}
    series, p1 = W.pcw_plot_series(summary, tolerances=(0.05, 0.2))
    assert series == {"rf": ([0.05, 0.2], [10.0, 50.0], [1.0, 2.0]), "oracle": ([0.05, 0.2], [40.0, 90.0], [0.0, 0.5])}
    assert p1 == ([0.05, 0.20], [29.63, 81.99])  # P1's RF+PCA (lab.papers)


def test_occlusion_split():
    from types import SimpleNamespace

    tab = pd.DataFrame({"visible_fraction": [0.2, 0.9, 0.5, 1.0]})
    # rows 0 and 2 occluded (visible < 0.6); row 2 is 50 % off in both seeds, every other berry exact
    pred = pd.DataFrame([{"method": "m", "seed": s, "row": r, "true": 10.0, "pred": 15.0 if r == 2 else 10.0}
                         for s in (0, 1) for r in range(4)])
    occ, shown = W.occlusion_split(tab, pred, SimpleNamespace(occluded_below=0.6, methods=["m"]))
    assert occ["n_occluded"] == 2 and set(occ) == {"occluded", "unoccluded", "n_occluded"}
    assert occ["occluded"]["m"]["pcw@0.30"] == {"mean": 50.0, "std": 0.0}
    assert occ["unoccluded"]["m"]["pcw@0.05"] == {"mean": 100.0, "std": 0.0}
    assert occ["occluded"]["m"]["mae_g"]["mean"] == 2.5
    assert shown.loc["m"].tolist() == [50.0, 50.0, 100.0, 100.0, 2]
    assert list(shown.columns) == [("occluded", "pcw@0.05"), ("occluded", "pcw@0.20"), ("unoccluded", "pcw@0.05"),
                                   ("unoccluded", "pcw@0.20"), ("n_occluded", "")]


def test_median_error_by_bin():
    tab = pd.DataFrame({"distance_m": [1.0, 2, 3, 4, 5, 6], "true_distance_m": 0.0, "volume_cm3": 1.0,
                        "visible_fraction": 1.0})
    # relative errors 0.1 .. 0.6 along the depth (revolution), twice that for rf_p1; "other" is not shown
    pred = pd.DataFrame([{"method": m, "row": r, "true": 10.0, "pred": 10.0 + f * (r + 1)}
                         for m, f in (("rf_p1", 2.0), ("revolution", 1.0), ("other", 1.0)) for r in range(6)])
    out = W.median_error_by_bin(pred, tab, {"rf_p1": {}, "revolution": {}, "other": {}}, keys=("distance_m",), n_bins=2)
    assert list(out) == ["distance_m"] and list(out["distance_m"]) == ["revolution", "rf_p1"]  # in ERROR_BIN_METHODS' order
    mids, med = out["distance_m"]["revolution"]
    # bins at the quantiles of all predictions, 1, 3.5, 6 (pandas opens the first to 0.9995 * ...): depths 1-3 and 4-6
    assert mids == pytest.approx([2.2495, 4.75]) and med.tolist() == pytest.approx([0.2, 0.5])
    assert out["distance_m"]["rf_p1"][1].tolist() == pytest.approx([0.4, 1.0])


def test_figure2_examples(dataset):
    stems = sorted(p.name[:-5] for p in dataset.glob("s*.json") if "_" not in p.name)
    ids = {s: [a["berry_id"] for a in json.loads((dataset / f"{s}.json").read_text())["annotations"]] for s in stems}
    tab = pd.DataFrame({"stem": [stems[1], stems[0], stems[0]], "berry_id": [ids[stems[1]][0], ids[stems[0]][1],
                                                                               ids[stems[0]][0]]})
    cfg = _cfg(dataset, fig2_berries=2)
    ex = W.figure2_examples(cfg, tab)
    assert [(e["stem"], e["berry_id"]) for e in ex] == [(stems[0], ids[stems[0]][1]), (stems[1], ids[stems[1]][0])]
    assert len(W.figure2_examples(_cfg(dataset, fig2_berries=1), tab)) == 1
    assert W.figure2_examples(_cfg(dataset, fig2_berries=0), tab) == []
    e = ex[0]
    ann = next(a for a in json.loads((dataset / f"{e['stem']}.json").read_text())["annotations"]
               if a["berry_id"] == e["berry_id"])
    mask = segmentation_to_mask(ann["segmentation"], 480, 640)
    ys, xs = np.nonzero(mask)
    crop = (ys.max() - ys.min() + 11, xs.max() - xs.min() + 11)  # the mask's box plus 5 px each side
    assert e["depth"].shape == crop and e["rgb"].shape == (*crop, 3)
    inside = mask[ys.min() - 5:ys.max() + 6, xs.min() - 5:xs.max() + 6]
    assert np.isnan(e["depth"][~inside]).all() and not e["rgb"][~inside].any()
    assert e["points"].shape[1] == 3 and e["triangles"].shape[1] == 3 and e["hull"].shape[1] == 3
    # the axis segment: centre -/+ 2.5 sd along a unit axis, 5 sd long, about the hull's centre
    seg = e["axis_segment"]
    assert seg.shape == (3, 2) and np.linalg.norm(seg[:, 1] - seg[:, 0]) == pytest.approx(5 * e["sd_mm"])
    assert seg.mean(axis=1) == pytest.approx(e["hull"].mean(axis=0))
    assert e["hull_volume_cm3"] > 0


def test_check_weight_stage(tmp_path):
    from types import SimpleNamespace

    metrics = tmp_path / "m.json"
    metrics.write_text("{}")
    curve = tmp_path / "pcw.csv"
    curve.write_text("x\n")
    pc = {f"pcw@{t:.2f}": {"mean": 60.0, "std": 1.0} for t in P1_PCW_TOLERANCES}
    summary = {"rf": pc, "oracle": {**pc, "pcw@0.30": {"mean": 62.0, "std": 0.0}}}
    tab = pd.DataFrame({"weight_g": [10.0, 12.0], "revolution_volume_cm3": [9.0, 11.0]})
    data = SimpleNamespace(table=tab, clouds=np.zeros((2, 8, 3)))
    cfg = SimpleNamespace(metrics=str(metrics), methods=["rf"])
    kw = dict(best="rf", effect={"mean": 1.5}, e2e={"detection_rate": 50.0, "n_matched": 1, "n_truth": 2},
              curve_files=[curve])
    W.check_weight_stage(cfg, data, summary, **kw)  # passes

    def fails(match, cfg=cfg, data=data, summary=summary, **over):
        with pytest.raises(AssertionError, match=match):
            W.check_weight_stage(cfg, data, summary, **{**kw, **over})

    fails("or a PCW curve file is missing", curve_files=[tmp_path / "none.csv"])
    fails("or a PCW curve file is missing", cfg=SimpleNamespace(metrics=str(tmp_path / "no.json"), methods=["rf"]))
    fails(r"\('rf', 0.05\): 101.0", summary={**summary, "rf": {**pc, "pcw@0.05": {"mean": 101.0, "std": 0.0}}})
    fails("2 berries, 1 clouds", data=SimpleNamespace(table=tab, clouds=np.zeros((1, 8, 3))))
    fails("or a weight missing", data=SimpleNamespace(table=tab.assign(weight_g=[10.0, np.nan]), clouds=data.clouds))
    fails("PCA effect nan", effect={"mean": float("nan")})
    fails("PCA effect 150", effect={"mean": 150.0})
    fails("oracle's PCW@0.30", summary={**summary, "rf": {**pc, "pcw@0.30": {"mean": 70.0, "std": 0.0}}})
    W.check_weight_stage(cfg, data, {"rf": pc}, **kw)  # no oracle run: no ceiling to check
    fails("best camera-only method 'oracle'", best="oracle")
    fails("without a revolution volume", data=SimpleNamespace(table=tab.assign(revolution_volume_cm3=[9.0, np.nan]),
                                                              clouds=data.clouds))
    fails("detection rate 120", e2e={"detection_rate": 120.0, "n_matched": 1, "n_truth": 2})
    fails("3 matched of 2", e2e={"detection_rate": 50.0, "n_matched": 3, "n_truth": 2})
