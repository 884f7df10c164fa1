"""Tests of lab.weight.camera_only and the camera-only end-to-end path: the depth-refined mask
of a rendered berry, the occlusion cue, the key-point axis check, and that no truth field
reaches a camera-only method (declared inputs = what the code reads)."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from lab import weight as W
from lab.datasets import read_dataset1_sample
from lab.masks import segmentation_to_mask
from lab.params import load_config
from test_weight import make_dataset
from test_weight_revolution import INTR, _render_solid

CFG = load_config(W.WeightConfig, None, section="weight")
E = CFG.end_to_end


def _iou(a, b):
    return float((a & b).sum() / (a | b).sum())


def _coarse(mask, *, shift=(2, -2), size=28, grow=2):
    """A Mask R-CNN-like mask: the truth resampled through a 28 x 28 grid over its box, shifted and dilated."""
    x0, y0, bw, bh = cv2.boundingRect(mask.astype(np.uint8))
    box = mask[y0 : y0 + bh, x0 : x0 + bw].astype(np.float32)
    small = cv2.resize(box, (size, size), interpolation=cv2.INTER_AREA)
    big = cv2.resize(small, (bw, bh), interpolation=cv2.INTER_LINEAR) > 0.5
    out = np.zeros_like(mask)
    out[y0 : y0 + bh, x0 : x0 + bw] = big
    out = np.roll(out, shift, axis=(0, 1))
    return cv2.dilate(out.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=grow).astype(bool)


@pytest.fixture(scope="module")
def berry():
    """A rendered prolate berry 40 cm away in front of mulch at 60 cm, a leaf 30 cm away over its right side."""
    r, a = 0.016, 0.022
    depth, mask, tuv, buv = _render_solid([0.01, -0.02, 0.40], [0.1, 1.0, 0.0], 2 * a,
                                          lambda s: r * np.sqrt(np.clip(1 - ((s - a) / a) ** 2, 0, None)))
    depth = depth.copy()
    depth[~mask] = 600
    return depth, mask, tuv, buv


def test_depth_refined_mask_beats_the_coarse_one(berry):
    depth, truth, _, _ = berry
    coarse = _coarse(truth)
    refined = W.refine_mask_depth(depth, coarse, focal_px=0.5 * (INTR.fx + INTR.fy), grow_px=E.grow_px,
                                  front=E.depth_front, back=E.depth_back, noise_mm=E.noise_mm, hole_px=E.hole_px)
    assert _iou(coarse, truth) < 0.85
    assert _iou(refined, truth) > _iou(coarse, truth) + 0.05
    assert _iou(refined, truth) > 0.9
    # a leaf in front over part of the berry leaves the refined mask, and the cue sees it
    leafy = depth.copy()
    ys, xs = np.nonzero(truth)
    right = truth & (np.arange(truth.shape[1])[None, :] > np.percentile(xs, 75))
    leafy[right | (np.roll(right, 3, axis=1) & ~truth)] = 300
    refined_leafy = W.refine_mask_depth(leafy, coarse, focal_px=INTR.fx, grow_px=E.grow_px, front=E.depth_front,
                                        back=E.depth_back, noise_mm=E.noise_mm, hole_px=E.hole_px)
    assert not (refined_leafy & right).any()
    assert W.border_occlusion(leafy, refined_leafy, step_mm=CFG.features.occlusion_step_mm) > 0.1
    assert W.border_occlusion(depth, truth, step_mm=CFG.features.occlusion_step_mm) == 0.0


def test_refinement_leaves_a_mask_without_depth_alone():
    m = np.zeros((30, 30), bool)
    m[5:20, 5:20] = True
    out = W.refine_mask_depth(np.zeros((30, 30), np.uint16), m, focal_px=600.0, grow_px=2, front=0.7, back=1.0,
                              noise_mm=4.0, hole_px=1)
    assert (out == m).all()


def test_declared_inputs():
    for m in CFG.methods:
        if m == "oracle":
            assert W.method_inputs(m, source="detector") == ["truth_volume", "truth_density"]
            continue
        det = W.method_inputs(m, source="detector")
        assert set(det) <= set(W.CAMERA_ONLY_INPUTS) | {"rgb"}, m
        assert not any("annotated" in i or "truth" in i for i in det), m
    assert "truth_visibility" in W.method_inputs("revolution_rf", source="annotated")
    assert "detector_keypoints" not in W.method_inputs("revolution_nokp", source="detector")
    with pytest.raises(ValueError, match="source must be"):
        W.method_inputs("revolution", source="truth")


class _Poison:
    """A truth field that fails on any use."""

    def __getattr__(self, name):
        raise AssertionError(f"a camera-only method read a truth field ({name})")

    def __iter__(self):
        raise AssertionError("a camera-only method iterated a truth field")

    def __getitem__(self, k):
        raise AssertionError("a camera-only method indexed a truth field")

    def __len__(self):
        raise AssertionError("a camera-only method sized a truth field")


def test_no_truth_field_reaches_a_camera_only_method(tmp_path):
    d = make_dataset(tmp_path / "d", n_images=1, seed=5)
    smp = read_dataset1_sample(d, "s000", camera=dataclasses.asdict(CFG.camera), rgb=True)
    j = json.loads((d / "s000.json").read_text())
    preds = []
    for k, a in enumerate(j["annotations"]):
        m = _coarse(segmentation_to_mask(a["segmentation"], 480, 640), shift=(1, 1), grow=1)
        kp = np.asarray(a["keypoints"], float).reshape(5, 3)
        kp[:, 2] = 0.02  # a detector's score, not a visibility flag
        preds.append({"score": 0.9 - 0.1 * k, "segmentation": _rle(m),
                      "keypoints": kp.ravel().tolist()})
    clean = W.camera_only_berries(smp, preds, CFG, score_min=0.5, with_crops=True)
    poisoned = dataclasses.replace(smp, annotations=_Poison(), weights=_Poison(), truth=_Poison(), image_id=_Poison(),
                                   paths=_Poison())
    dirty = W.camera_only_berries(poisoned, preds, CFG, score_min=0.5, with_crops=True)
    assert len(clean) == len(dirty) == 4
    for a, b in zip(clean, dirty):
        assert a["index"] == b["index"] and (a["mask"] == b["mask"]).all()
        assert a["features"] == pytest.approx(b["features"], nan_ok=True)
        assert np.array_equal(a["cloud"], b["cloud"]) and np.array_equal(a["crop"], b["crop"])
        assert np.isfinite(a["features"]["revolution_volume_cm3"]) and "occluded_border" in a["features"]
    # the truth is what the poisoned record could not give: with it, the features are the same
    with pytest.raises(AssertionError, match="truth field"):
        list(poisoned.annotations)


def _rle(mask):
    from pycocotools import mask as mask_utils

    r = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    r["counts"] = r["counts"].decode()
    return r


def test_keypoint_axis_falls_back_to_the_mask():
    m = np.zeros((60, 60), bool)
    m[10:50, 22:38] = True
    kp = np.zeros((5, 3))
    kp[1], kp[2] = [30, 20, 0.02], [30, 30, 0.02]  # short of the mask's span
    assert W.keypoint_axis(kp, m, max_angle_deg=20, min_span=0.7, max_out_px=3) is None
    assert W.keypoint_axis(None, m, max_angle_deg=20, min_span=0.7, max_out_px=3) is None
