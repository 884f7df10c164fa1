"""Tests of lab.weight.revolution (the solid of revolution), the honest P1 histogram, the noise
sweep / split summaries and the end-to-end (predicted-mask) path.

Solids of revolution with exact volumes are ray-marched into a depth map here (mm, uint16),
so these tests do not depend on lab.synth.dataset1.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from lab import weight as W
from lab.camera import CameraModel
from lab.params import load_config

INTR = CameraModel.from_params({"fx": 612.41, "fy": 610.65, "cx": 314.25, "cy": 237.78, "width": 640, "height": 480})
CFG = load_config(W.WeightConfig, None, section="weight")
REV = CFG.revolution


def _render_solid(top, axis, length, profile, *, h=480, w=640, cam=INTR, step_m=1e-4):
    """Ray-march a solid of revolution (top (3,) m, unit axis (3,), length m, profile(h) -> radius m)
    -> (depth (H, W) uint16 mm, mask (H, W) bool, top uv, bottom uv)."""
    top, axis = np.asarray(top, float), np.asarray(axis, float) / np.linalg.norm(axis)
    bottom = top + length * axis
    rmax = max(profile(np.linspace(0, length, 200)))
    c = 0.5 * (top + bottom)
    half = 0.5 * length + rmax
    uv = (cam.K @ c)[:2] / c[2]
    pad = cam.fx * half / (c[2] - half) + 3
    u0, u1 = int(max(uv[0] - pad, 0)), int(min(uv[0] + pad, w - 1))
    v0, v1 = int(max(uv[1] - pad, 0)), int(min(uv[1] + pad, h - 1))
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    rays = np.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, np.ones_like(uu, float)], -1).reshape(-1, 3)
    zs = np.arange(c[2] - half, c[2] + half, step_m)
    depth = np.zeros(len(rays))
    alive = np.ones(len(rays), bool)
    for z in zs:  # march in camera z (the depth a camera reports)
        p = rays[alive] * z
        d = p - top
        s = d @ axis
        rad = np.linalg.norm(d - np.outer(s, axis), axis=1)
        inside = (s >= 0) & (s <= length) & (rad <= profile(np.clip(s, 0, length)))
        idx = np.flatnonzero(alive)[inside]
        depth[idx] = z
        alive[idx] = False
    D = np.zeros((h, w), np.uint16)
    D[v0 : v1 + 1, u0 : u1 + 1] = np.round(depth * 1000).reshape(vv.shape).astype(np.uint16)
    tuv = (cam.K @ top)[:2] / top[2]
    buv = (cam.K @ bottom)[:2] / bottom[2]
    return D, D > 0, tuv, buv


def _volume(depth, mask, tuv, buv, **over):
    kw = dict(slice_px=REV.slice_px, axis_refit=REV.axis_refit, end_margin_px=REV.end_margin_px, radius=REV.radius,
              tilt=REV.tilt)
    kw.update(over)
    return W.revolution_volume(depth, mask, INTR, top_uv=tuv, bottom_uv=buv, **kw)["revolution_volume_cm3"]


R_M = 0.018


@pytest.mark.parametrize("shape", ["sphere", "prolate_spheroid", "cone"])
def test_solid_of_revolution_volume_within_2pct(shape):
    if shape == "sphere":
        L, prof, vol = 2 * R_M, (lambda s: np.sqrt(np.clip(R_M**2 - (s - R_M) ** 2, 0, None))), 4 / 3 * math.pi * R_M**3
    elif shape == "prolate_spheroid":
        a = 1.4 * R_M
        L, vol = 2 * a, 4 / 3 * math.pi * R_M**2 * a
        prof = lambda s: R_M * np.sqrt(np.clip(1 - ((s - a) / a) ** 2, 0, None))  # noqa: E731
    else:
        L, vol = 0.045, math.pi * R_M**2 * 0.045 / 3
        prof = lambda s: R_M * (1 - s / L)  # noqa: E731  (base at the top, apex at the bottom)
    top = np.array([0.01, -0.02, 0.38])
    axis = np.array([0.15, 1.0, 0.0])
    if shape == "cone":
        # lean the axis (3 deg) so that the flat base's plane holds the camera centre: seen edge-on;
        # a base seen from below would show its front rim ~1.7 px past the top key-point
        axis[2] = -(top[:2] @ axis[:2]) / top[2]
    depth, mask, tuv, buv = _render_solid(top, axis, L, prof)
    v = _volume(depth, mask, tuv, buv)
    assert v / (vol * 1e6) == pytest.approx(1.0, abs=0.02)


def test_rectification_makes_the_volume_independent_of_the_image_position():
    prof = lambda s: np.sqrt(np.clip(R_M**2 - (s - R_M) ** 2, 0, None))  # noqa: E731
    vols, raw = [], []
    for x, y in [(0.0, 0.0), (0.12, 0.0), (0.0, -0.1), (-0.13, 0.09)]:
        depth, mask, tuv, buv = _render_solid([x, y - R_M, 0.4], [0, 1, 0], 2 * R_M, prof)
        vols.append(_volume(depth, mask, tuv, buv))
        # without rectification (the image itself sliced): the perspective stretches off-axis silhouettes
        raw.append(_volume_unrectified(depth, mask, tuv, buv))
    vols = np.asarray(vols)
    assert np.ptp(vols) / vols.mean() < 0.01
    assert np.ptp(raw) / np.mean(raw) > 2 * np.ptp(vols) / vols.mean()


def _volume_unrectified(depth, mask, tuv, buv):
    """The same estimator with the rectifying rotation replaced by the identity."""
    import lab.weight.revolution as R

    orig = R.rectifying_rotation
    R.rectifying_rotation = lambda ray: np.eye(3)
    try:
        return _volume(depth, mask, tuv, buv)
    finally:
        R.rectifying_rotation = orig


def test_axis_refit_and_mask_axis_recover_a_spheroid():
    a = 1.4 * R_M
    prof = lambda s: R_M * np.sqrt(np.clip(1 - ((s - a) / a) ** 2, 0, None))  # noqa: E731
    depth, mask, tuv, buv = _render_solid([0.0, -0.02, 0.4], [0.3, 1.0, 0.0], 2 * a, prof)
    vol = 4 / 3 * math.pi * R_M**2 * a * 1e6
    bent = (tuv + [6.0, 0.0], buv + [-6.0, 0.0])  # key-points 6 px off the axis, opposite ways
    off = _volume(depth, mask, *bent)
    fixed = _volume(depth, mask, *bent, axis_refit=2)
    assert abs(fixed / vol - 1) < min(0.05, 0.5 * abs(off / vol - 1)), (fixed / vol, off / vol)
    assert _volume(depth, mask, None, None) / vol == pytest.approx(1.0, abs=0.05)


def test_one_side_hidden_keeps_the_volume_and_flags_it():
    prof = lambda s: np.sqrt(np.clip(R_M**2 - (s - R_M) ** 2, 0, None))  # noqa: E731
    depth, mask, tuv, buv = _render_solid([0.0, -R_M, 0.4], [0, 1, 0], 2 * R_M, prof)
    cut = mask.copy()
    cut[:, : int(round((tuv[0] + buv[0]) / 2)) - 10] = False  # a leaf hides most of the left side
    r = W.revolution_volume(depth, cut, INTR, top_uv=tuv, bottom_uv=buv, slice_px=REV.slice_px, axis_refit=0,
                            end_margin_px=REV.end_margin_px, radius="hull", tilt=False)
    assert r["revolution_volume_cm3"] / (4 / 3 * math.pi * R_M**3 * 1e6) == pytest.approx(1.0, abs=0.03)
    assert r["asymmetric"] == 1.0 and r["frame_cut"] == 0.0
    depth, mask, tuv, buv = _render_solid([-0.2, -R_M, 0.4], [0, 1, 0], 2 * R_M, prof)  # cut by the image's left edge
    assert mask[:, 0].any() and _flags(depth, mask, tuv, buv)["frame_cut"] == 1.0


def _flags(depth, mask, tuv, buv):
    return W.revolution_volume(depth, mask, INTR, top_uv=tuv, bottom_uv=buv, slice_px=1.5, axis_refit=0,
                               end_margin_px=3, radius="max", tilt=False)


def test_slice_narrower_than_a_pixel_is_an_error():
    prof = lambda s: np.sqrt(np.clip(R_M**2 - (s - R_M) ** 2, 0, None))  # noqa: E731
    depth, mask, tuv, buv = _render_solid([0.0, -R_M, 0.4], [1, 1, 0], 2 * R_M, prof)
    with pytest.raises(ValueError, match="slice_px 1.0 must be at least"):
        _volume(depth, mask, tuv, buv, slice_px=1.0)


def test_histogram_carries_distance():
    """Two identical berries at 0.3 and 0.6 m: different histograms with the fixed metric range,
    the same with the berry's own range (the old feature)."""
    prof = lambda s: np.sqrt(np.clip(R_M**2 - (s - R_M) ** 2, 0, None))  # noqa: E731
    hists = {}
    for rng_name, hr in (("fixed", [200, 700]), ("berry", "berry")):
        f = dataclasses.replace(CFG.features, hist_range=hr)
        for z in (0.3, 0.6):
            depth, mask, tuv, buv = _render_solid([0.0, -R_M, z], [0, 1, 0], 2 * R_M, prof, step_m=2e-4)
            kp = np.zeros((5, 3))
            kp[1] = [*tuv, 2]
            kp[2] = [*buv, 2]
            feats = W.berry_features(depth, mask, INTR, cfg=f, rev=REV, seed=0, keypoints=kp)
            hists[rng_name, z] = np.array([feats[c] for c in W.feature_columns(("hist",))])
    assert not np.array_equal(hists["fixed", 0.3], hists["fixed", 0.6])
    assert np.argmax(hists["fixed", 0.3]) < np.argmax(hists["fixed", 0.6])  # the far berry's depths sit in later bins
    shape = lambda h: h / h.sum()  # noqa: E731
    assert np.abs(shape(hists["berry", 0.3]) - shape(hists["berry", 0.6])).max() < 0.1


def test_perturb_mask_and_fit_density():
    m = np.zeros((20, 20), bool)
    m[5:15, 5:15] = True
    assert W.perturb_mask(m, 2).sum() > W.perturb_mask(m, 1).sum() > m.sum() > W.perturb_mask(m, -1).sum()
    assert np.array_equal(W.perturb_mask(m, 0), m)
    assert W.fit_density([1.0, 2.0, 9.0], [1.0, 2.0, np.nan]) == 1.0
    with pytest.raises(ValueError, match="no training berry"):
        W.fit_density([1.0], [np.nan])


def test_volume_methods_sweep_and_splits():
    rng = np.random.default_rng(0)
    n = 60
    vol = rng.uniform(10, 30, n)
    t = pd.DataFrame({"stem": np.repeat([f"s{i}" for i in range(12)], 5), "weight_g": vol * 0.95,
                      "revolution_volume_cm3": vol})
    cfg = dataclasses.replace(CFG, seeds=[0, 1], test_size=0.34,
                              sweep=dataclasses.replace(CFG.sweep, keypoint_px=[0, 5], mask_px=[1]))
    t["rev_kp0_volume_cm3"] = vol  # exact: every weight right
    t["rev_kp5_volume_cm3"] = vol * np.where(np.arange(n) % 2, 1.3, 1.0)  # half the berries 30 % off
    t["rev_mask+1_volume_cm3"] = vol * 1.1  # a constant factor: the density absorbs it
    for c in W.feature_columns("revolution_cues"):
        if c not in t:
            t[c] = 0.0
    cfg = dataclasses.replace(cfg, rf=dataclasses.replace(CFG.rf, n_estimators=10))
    sw = W.noise_sweep(t, cfg)
    assert sw["revolution_rf"]["keypoint_px"]["0"]["pcw@0.05"]["mean"] == 100.0  # nothing to correct
    assert set(sw["revolution_rf"]["mask_px"]) == {"+1"}
    assert sw["keypoint_px"]["0"]["pcw@0.05"]["mean"] == 100.0
    assert sw["mask_px"]["+1"]["pcw@0.05"]["mean"] == 100.0
    assert 30 < sw["keypoint_px"]["5"]["pcw@0.20"]["mean"] < 100
    pred = pd.DataFrame({"seed": 0, "method": ["a"] * 4 + ["b"] * 4, "row": [0, 1, 2, 3] * 2,
                         "pred": [1, 1, 2, 2, 1, 2, 1, 2], "true": [1.0] * 8})
    sp = W.split_summary(pred, {"x": np.array([1, 1, 0, 0], bool), "y": np.array([0, 0, 1, 1], bool)}, ["a", "b"])
    assert sp["x"]["a"]["pcw@0.05"]["mean"] == 100.0 and sp["y"]["a"]["pcw@0.05"]["mean"] == 0.0
    assert sp["x"]["b"]["pcw@0.05"]["mean"] == 50.0
    assert W.best_camera_only({"oracle": {"pcw@0.20": {"mean": 100.0}}, "a": {"pcw@0.20": {"mean": 1.0}}}) == "a"


def test_end_to_end_on_a_tiny_fixture(tmp_path):
    """Predicted masks + key-points on a COCO test split: matched by IoU, a low-score fallback,
    the detection rate, the density from the other images."""
    from pycocotools import mask as mask_utils

    from test_weight import make_dataset

    d = make_dataset(tmp_path / "dataset1", n_images=4, seed=3)
    cfg = dataclasses.replace(CFG, data_dir=str(d), n_jobs=1, limit_images=0, methods=["revolution"],
                              sweep=dataclasses.replace(CFG.sweep, keypoint_px=[0], mask_px=[]))
    table = W.extract_dataset(cfg, progress=False).table
    assert table["revolution_volume_cm3"].notna().all()
    ratio = table["revolution_volume_cm3"] / table["volume_cm3"]
    assert ratio.between(0.9, 1.1).all()
    coco = tmp_path / "test.json"
    coco.write_text(json.dumps({"images": [{"id": 7, "file_name": f"{d}/s003_rgb.png"}]}))
    j = json.loads((d / "s003.json").read_text())
    from lab.masks import segmentation_to_mask

    preds = []
    for a, score in zip(j["annotations"][:3], (0.4, 0.35, 0.2)):
        rle = mask_utils.encode(np.asfortranarray(segmentation_to_mask(a["segmentation"], 480, 640).astype(np.uint8)))
        rle["counts"] = rle["counts"].decode()
        preds.append({"image_id": 7, "category_id": 1, "score": score, "segmentation": rle, "keypoints": a["keypoints"]})
    p = tmp_path / "coco_instances_results.json"
    p.write_text(json.dumps(preds))
    e2e = dataclasses.replace(cfg, predictions=str(p), predictions_images=str(coco), score_min=0.5,
                              score_min_fallback=0.3, e2e_min_berries=1)
    r = W.end_to_end(e2e, table)
    assert r["fallback"] and r["threshold"] == 0.3  # nothing reaches 0.5
    assert r["n_images"] == 1 and r["n_truth"] == 4 and r["n_matched"] == 2 and r["detection_rate"] == 50.0
    assert r["methods"] == ["revolution"] and r["best"] == "revolution"
    assert r["revolution"]["pcw@0.20"] == 100.0 and r["truth_masks"]["n"] == 2
    assert r["revolution"]["inputs"] == list(W.CAMERA_ONLY_INPUTS) and r["trained_on"] == W.TRAINED_ON
    assert len(r["berries"]) == 2 and set(r["berries"]["stem"]) == {"s003"}
    rho = W.fit_density(table.loc[table["stem"] != "s003", "weight_g"], table.loc[table["stem"] != "s003", "revolution_volume_cm3"])
    assert r["density_g_cm3"] == pytest.approx(rho)
    p.write_text("[]")   # an untrained detector: no berry found, the same columns for the report's plots
    r = W.end_to_end(e2e, table)
    assert r["n_matched"] == 0 and r["detection_rate"] == 0.0 and np.isnan(r["revolution"]["pcw@0.20"])
    assert len(r["berries"]) == 0 and {"weight_g", "pred_revolution", "truth_mask_g"} <= set(r["berries"].columns)
    with pytest.raises(FileNotFoundError, match="COCO file of the detection test split not found"):
        W.end_to_end(dataclasses.replace(e2e, predictions_images=str(tmp_path / "nope.json")), table)
