"""Tests of Dataset-2's realism (issue 14): occlusion from the annotation, the exposure model,
the domain-gap statistics."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lab.synth import dataset2
from lab.masks import segmentation_to_mask
from lab.params import load_config
from lab.schema import PLUCKABLE, UNPLUCKABLE

ROOT = Path(__file__).resolve().parents[1]
REAL_ZIP = ROOT / "data" / "raw" / "sdi_keypoints" / "test.zip"
CFG = load_config(dataset2.Synth2Config, None, section="synth2")
BACKGROUND, LEAF, PEDUNCLE, CALYX, FLESH = (dataset2.PARTS.index(p) for p in ("background", "leaf", "peduncle", "calyx", "flesh"))


def _rect(x0, y0, x1, y1):
    return [x0, y0, x1, y0, x1, y1, x0, y1]


def _cut_berry():
    """A berry 60 px wide whose upper half (y 60-100) is hidden: the polygon is the lower half;
    the top key-point (occluded) sits at the hidden upper edge, the picking point (occluded)
    above it, the bottom and grasping points visible on the lower half."""
    kp = [130, 40, 1, 130, 60, 1, 130, 140, 2, 100, 120, 2, 160, 120, 2]
    return {"bbox": [100, 40, 160, 140], "bbox_mode": 0, "segmentation": [_rect(100, 100, 160, 140)],
            "category_id": PLUCKABLE, "keypoints": kp}


def _whole_berry():
    """A fully visible unpluckable berry, its top occluded behind its own flesh (inside the polygon)."""
    kp = [240, 70, 2, 240, 95, 1, 240, 150, 2, 215, 120, 2, 265, 120, 2]
    return {"bbox": [215, 70, 265, 150], "bbox_mode": 0, "segmentation": [_rect(215, 90, 265, 150)],
            "category_id": UNPLUCKABLE, "keypoints": kp}


def _rec(anns, h=200, w=320):
    return {"file_name": "/x/img/1.png", "image_id": 1, "height": h, "width": w, "annotations": anns}


def test_occluded_keypoints_lie_under_an_occluder():
    anns = [_cut_berry(), _whole_berry()]
    scene = dataset2.render_scene(_rec(anns), rng=np.random.default_rng(4), render=CFG.render, camera=CFG.camera)
    part, inst = scene.part, scene.inst
    assert dataset2.keypoints_drawn_visible(part, inst, anns) == []
    # the hidden upper part of the cut berry (a triangle up to its top) is under a leaf
    assert (part[66:98, 125:135] == LEAF).all() and (part[96:99, 105:155] == LEAF).all()
    assert (part[40, 130], part[60, 130]) == (LEAF, LEAF)           # picking point and top, hidden
    # the whole berry's top lies behind its own flesh: no calyx drawn over it
    assert (part[95, 240], inst[95, 240]) == (FLESH, 1)
    # the visible parts are the polygons: the flesh fills them, and nothing else is flesh
    for i, a in enumerate(anns):
        poly = segmentation_to_mask(a["segmentation"], 200, 320).astype(bool)
        own = (part == FLESH) & (inst == i)
        assert (own & ~poly).sum() == 0 and own[poly].mean() > 0.9
    cover = dataset2.occluder_coverage(part, inst, anns)
    assert [c["berry"] for c in cover] == [0] and cover[0]["covered"] == 1.0
    assert cover[0]["hidden_px"] > 0.9 * 60 * 40 / 2


def test_drawn_visible_detects_exposed_points():
    ann = _cut_berry()
    part = np.zeros((200, 320), np.uint8)
    inst = np.full((200, 320), -1, np.int16)
    # nothing drawn: both occluded points lie on bare mulch
    assert dataset2.keypoints_drawn_visible(part, inst, [ann]) == [(0, 0), (0, 1)]
    part[60, 130], inst[60, 130] = CALYX, 0        # its own calyx shows the top
    part[40, 130], inst[40, 130] = PEDUNCLE, 1     # another berry's stem hides the picking point
    assert dataset2.keypoints_drawn_visible(part, inst, [ann]) == [(0, 1)]
    part[60, 130] = LEAF
    assert dataset2.keypoints_drawn_visible(part, inst, [ann]) == []
    # the coverage of the left-out part: none on bare mulch
    part[:] = BACKGROUND
    assert dataset2.occluder_coverage(part, inst, [ann])[0]["covered"] == 0.0


def test_complete_body_reaches_the_keypoints():
    body = dataset2.complete_body(_cut_berry(), (200, 320))
    assert body[61, 130] and body[120, 105] and not body[50, 130] and not body[120, 95]


@pytest.mark.skipif(not REAL_ZIP.exists(), reason="real annotations not present")
def test_real_layouts_hide_every_occluded_point():
    recs, _ = dataset2.read_sdi_annotations(REAL_ZIP)
    n_hidden = 0
    for rec in recs[:3]:
        scene = dataset2.render_scene(rec, rng=np.random.default_rng(0), render=CFG.render, camera=CFG.camera)
        anns = rec["annotations"]
        n_hidden += sum(a["keypoints"][3 * j + 2] == 1 for a in anns for j in range(5))
        assert dataset2.keypoints_drawn_visible(scene.part, scene.inst, anns) == []
        assert all(c["covered"] == 1.0 for c in dataset2.occluder_coverage(scene.part, scene.inst, anns))
    assert n_hidden > 5


@pytest.mark.parametrize("target", [40.0, 115.0, 180.0])
def test_exposure_hits_the_requested_luma(target):
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(90, 40, (120, 160, 3)), 0, 255).astype(np.float32)
    img[:30, :40] = 250  # highlights that clip
    tint = dataset2.kelvin_to_rgb(4500.0) / dataset2.kelvin_to_rgb(5500.0)
    gain = dataset2.exposure_gain(img, target, tint=tint, saturation=1.2)
    out = dataset2.expose(img, gain, tint=tint, saturation=1.2)
    assert dataset2.mean_brightness(np.clip(out + 0.5, 0, 255).astype(np.uint8)) == pytest.approx(target, rel=0.02)
    # the whole light and camera (noise, JPEG) at a jitter-free target
    light = {"normal": replace(CFG.light["normal"], target_luma=target, jitter=0.0)}
    shot = dataset2.apply_illumination(img, "normal", rng=rng, light=light, camera=CFG.camera)
    assert shot.dtype == np.uint8 and dataset2.mean_brightness(shot) == pytest.approx(target, rel=0.02)
    with pytest.raises(ValueError, match="target luma"):
        dataset2.exposure_gain(img, 300.0)


def test_saturation_matrix_and_warm_light():
    img = np.full((4, 4, 3), [200.0, 100.0, 60.0], np.float32)
    a, b = dataset2.expose(img, 1.0, saturation=1.0), dataset2.expose(img, 1.0, saturation=0.0)
    assert np.allclose(a, img, atol=0.05) and np.ptp(b[0, 0]) < 0.05
    warm = dataset2.expose(np.full((2, 2, 3), 100.0, np.float32), 1.0, tint=dataset2.kelvin_to_rgb(3000) / dataset2.kelvin_to_rgb(5500))
    assert warm[0, 0, 0] > warm[0, 0, 2]


def test_picture_statistics_known_content():
    img = np.zeros((40, 60, 3), np.uint8)
    img[:, :30] = (100, 100, 100)            # grey: saturation 0
    img[:, 30:] = (200, 50, 50)              # red: saturation 255 * 150 / 200
    ripe = {"segmentation": [_rect(35, 5, 55, 25)], "category_id": PLUCKABLE}
    grey = {"segmentation": [_rect(5, 5, 15, 15)], "category_id": UNPLUCKABLE}
    s = dataset2.picture_statistics(img, [ripe, grey], first_id=0)
    coco_ids = [dict(ripe, category_id=PLUCKABLE + 1), dict(grey, category_id=UNPLUCKABLE + 1)]
    assert dataset2.picture_statistics(img, coco_ids, first_id=1) == s  # the COCO files' ids, from 1
    with pytest.raises(ValueError, match="category_id 2 is not a class id under first_id 0"):
        dataset2.picture_statistics(img, coco_ids, first_id=0)  # 1-based ids read as 0-based: named, no IndexError
    red_luma = 0.299 * 200 + 0.587 * 50 + 0.114 * 50
    assert s["luma"] == pytest.approx((100 + red_luma) / 2, abs=1e-3)
    assert s["saturation"] == pytest.approx(191.0 / 2, abs=0.5)
    assert s["n_px"] == {"pluckable": 400, "unpluckable": 100}
    assert np.allclose(np.array(s["rgb_sum"]["pluckable"]) / 400, (200, 50, 50))
    # a checkerboard of +-a around a grey: the 3x3 Laplacian is -+8a everywhere, variance 64 a^2
    board = np.full((32, 32, 3), 120, np.uint8)
    board[(np.add.outer(np.arange(32), np.arange(32)) % 2) == 1] = 130
    assert dataset2.picture_statistics(board, [], first_id=0)["laplacian_var"] == pytest.approx(64 * 25, rel=1e-4)
    pooled = dataset2.pool_statistics([s, dataset2.picture_statistics(board, [], first_id=0)])
    assert pooled["berry_rgb"]["pluckable"] == pytest.approx((200, 50, 50)) and pooled["n_pictures"] == 2
    with pytest.raises(ValueError, match="uint8"):
        dataset2.picture_statistics(img.astype(float), [], first_id=0)


def test_domain_gap_table_flags_the_targets():
    real = dataset2.REAL_STRAWDI_PHOTOS
    assert "30 real StrawDI_Db1 test pictures, issue 14" in real["source"]
    same = {"luma": real["luma"], "saturation": real["saturation"], "laplacian_var": real["laplacian_var"],
            "berry_rgb": dict(real["berry_rgb"]), "n_pictures": 30}
    off = {**same, "luma": real["luma"] * 1.2, "berry_rgb": {**same["berry_rgb"], "pluckable": (136, 49, 39)},
           "laplacian_var": 413.0}
    table = dataset2.domain_gap_table({"normal": same, "low": off})
    assert table["met"].all() and list(table.columns[:3]) == ["real photos", "normal", "low"]
    bad = dataset2.domain_gap_table({"normal": off})["met"]
    assert not bad["mean luma"] and bad["mean saturation (HSV)"]
    assert not bad["mean RGB, pluckable berries"] and bad["mean RGB, unpluckable berries"]
    assert not bad["fine texture (Laplacian variance)"]


def test_ripeness_continuum():
    r = dataset2.ripeness_albedo(np.linspace(0, 1, 11), CFG.render.flesh_stops)
    assert r[0, 1] > r[0, 0] and r[-1, 0] > 2 * r[-1, 1]       # green, then red
    assert np.all(np.diff(r[:, 0]) >= 0)                        # redder all along
    white = dataset2.ripeness_albedo(np.array(0.35), CFG.render.flesh_stops)
    assert white.min() > 150                                    # the white stage is pale


def test_flesh_stops_are_params_and_must_run_0_to_1():
    from lab.config import load_params
    from lab.params import ConfigError

    assert [s.ripeness for s in CFG.render.flesh_stops] == [0.0, 0.35, 0.65, 1.0]
    section = load_params("synth2")
    stops = list(reversed(section["render"]["flesh_stops"]))
    with pytest.raises(ConfigError, match="flesh_stops must run from ripeness 0 to 1"):
        load_config(dataset2.Synth2Config, {**section, "render": {**section["render"], "flesh_stops": stops}}, section="synth2")
