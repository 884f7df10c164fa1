"""lab.picking: geometry on synthetic cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from lab import picking as P
from lab.camera import CameraModel
from lab.config import load_params

K = np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]])
CAM = CameraModel(K=K, dist=np.zeros(5), image_size=(100, 100))
#: the thresholds of these tests (the stage's come from params.yaml detection.picking)
OPTS = {"score_thresh": 0.05, "half_window": 2, "offset_ratio": 0.25}


def _geo(kp, **kw):
    return P.picking_geometry(kp, **{**OPTS, **kw})


def _kps(pick=(50, 20, 1.0), top=(50, 30, 1.0), bottom=(50, 70, 1.0), left=(40, 50, 1.0), right=(60, 50, 1.0)):
    return np.array([pick, top, bottom, left, right], dtype=float)


def test_depth_window_ignores_holes_and_uses_half_window():
    d = np.zeros((100, 100), np.uint16)
    d[18:23, 48:53] = [[400, 401, 402, 403, 404]] * 5
    d[20, 50] = 0  # one hole inside the window: ignored
    kp = _kps(pick=(50, 20, 1.0), top=(90, 90, 0.0), bottom=(90, 95, 0.0), left=(5, 5, 0.0), right=(6, 6, 0.0))
    g = _geo(kp, depth=d, camera=CAM)
    assert g["depth_source"] == "picking_point" and g["picking_xyz"][2] == pytest.approx(0.402)
    # half window 0: the hole itself, so no depth of its own and none to fall back on
    g = _geo(kp, depth=d, camera=CAM, half_window=0)
    assert g["picking_xyz"] is None and g["depth_source"] is None


def test_params_hold_the_stage_thresholds():
    p = load_params("detection")["picking"]
    assert set(p) == {"keypoint_visible_thresh", "offset_ratio", "depth_half_window_px", "depth_margin_ratio",
                      "depth_quantiles", "depth_axis_offset_ratio", "top_fallback_thresh", "estimate_unseen"}
    assert 0 <= p["depth_quantiles"][0] <= p["depth_quantiles"][1] <= 1 and p["depth_margin_ratio"] > 0
    with pytest.raises(TypeError, match="half_window"):
        P.picking_geometry(_kps(), score_thresh=0.05, offset_ratio=0.25)  # no default of its own


def test_visible_picking_point_in_3d():
    depth = np.full((100, 100), 400, np.uint16)
    g = _geo(_kps(), depth=depth, camera=CAM)
    assert g["picking_visible"] and not g["picking_estimated"] and g["depth_source"] == "picking_point"
    assert g["picking_xyz"] == pytest.approx([0.0, -30 / 500 * 0.4, 0.4])
    assert g["axis_px"] == pytest.approx([0.0, 1.0]) and g["axis_source"] == "keypoints"
    assert g["axis_xyz"] == pytest.approx([0.0, 1.0, 0.0])
    assert g["grasp_xyz"][0] == pytest.approx([-10 / 500 * 0.4, 0.0, 0.4])


def test_depth_hole_at_picking_point_uses_mask_then_top():
    depth = np.full((100, 100), 400, np.uint16)
    depth[15:26, 45:56] = 0  # peduncle hole
    mask = np.zeros((100, 100), bool)
    mask[30:71, 40:61] = True
    depth[mask] = 300
    g = _geo(_kps(), mask=mask, depth=depth, camera=CAM)
    assert g["depth_source"] == "mask" and g["picking_xyz"][2] == pytest.approx(0.3)
    g = _geo(_kps(), depth=depth, camera=CAM)
    assert g["depth_source"] == "top" and g["picking_xyz"][2] == pytest.approx(0.3)


def test_unseen_picking_point_estimated_from_top_and_axis():
    g = _geo(_kps(pick=(0, 0, 0.0)))
    assert not g["picking_visible"] and g["picking_estimated"]
    assert g["picking_px"] == pytest.approx([50.0, 30 - 0.25 * 40])
    assert g["picking_xyz"] is None
    # estimate_unseen false (params.yaml's, chosen on val): the heat-map's own location, still flagged unseen
    g = _geo(_kps(pick=(47, 12, 0.0)), estimate_unseen=False)
    assert not g["picking_visible"] and not g["picking_estimated"] and g["picking_source"] == "keypoint"
    assert g["picking_px"] == [47.0, 12.0]


def test_tilted_berry_axis_and_pca_fallback():
    # berry tilted 30 deg: top->bottom along (sin 30, cos 30)
    a = np.radians(30)
    top, bottom = np.array([50.0, 30.0]), np.array([50.0, 30.0]) + 40 * np.array([np.sin(a), np.cos(a)])
    kp = _kps(top=(*top, 1), bottom=(*bottom, 1))
    g = _geo(kp)
    assert P.angle_between_deg(np.array(g["axis_px"]), np.array([0.0, 1.0])) == pytest.approx(30.0)
    # without top/bottom: PCA of an elongated tilted mask gives the same axis (sign: downwards)
    yy, xx = np.mgrid[0:100, 0:100]
    c = np.array([50.0, 50.0])
    u = (xx - c[0]) * np.sin(a) + (yy - c[1]) * np.cos(a)
    v = (xx - c[0]) * np.cos(a) - (yy - c[1]) * np.sin(a)
    mask = (u / 30) ** 2 + (v / 12) ** 2 <= 1
    g = _geo(_kps(top=(0, 0, 0), bottom=(0, 0, 0)), mask=mask)
    assert g["axis_source"] == "pca"
    assert P.angle_between_deg(np.array(g["axis_px"]), np.array([np.sin(a), np.cos(a)])) < 1.0


def test_pca_axis_of_the_berry_cloud_when_top_bottom_have_no_depth():
    # a berry elongated along +y in 3-D, at 0.4 m; top/bottom key-points fall in a depth hole
    depth = np.zeros((100, 100), np.uint16)
    mask = np.zeros((100, 100), bool)
    mask[30:71, 45:56] = True
    depth[mask] = 400
    kp = _kps(top=(50, 10, 1.0), bottom=(50, 90, 1.0))
    g = _geo(kp, mask=mask, depth=depth, camera=CAM)
    assert g["axis_source"] == "keypoints"
    assert g["axis_xyz"] == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # cloud PCA, signed along the image axis
    kp = _kps(top=(50, 90, 1.0), bottom=(50, 10, 1.0))  # an upside-down berry: the sign follows
    assert _geo(kp, mask=mask, depth=depth, camera=CAM)["axis_xyz"] == pytest.approx([0.0, -1.0, 0.0], abs=1e-9)


def test_mask_cloud_shape_check():
    with pytest.raises(ValueError, match="differs"):
        _geo(_kps(), mask=np.ones((5, 5), bool), depth=np.ones((6, 6), np.uint16), camera=CAM)


def test_distorted_camera_backprojects_through_the_camera_model():
    cam = CameraModel(K=K, dist=np.array([0.1, 0.0, 0.0, 0.0, 0.0]), image_size=(100, 100))
    depth = np.full((100, 100), 400, np.uint16)
    g = _geo(_kps(pick=(90, 50, 1.0)), depth=depth, camera=cam)
    pinhole = _geo(_kps(pick=(90, 50, 1.0)), depth=depth, camera=CAM)
    assert g["picking_xyz"][2] == pytest.approx(0.4)
    assert abs(g["picking_xyz"][0]) < abs(pinhole["picking_xyz"][0])  # k1 > 0 (pincushion) undone: the ray bends inwards


# --------------------------------------------------------------------------- picking_point_3d
#: the depth rule of these tests (the stage's and the robot's come from params.yaml detection.picking)
RULE = {"half_window": 2, "margin_ratio": 0.5, "quantiles": (0.25, 0.75), "axis_offset_ratio": 0.3}


def _peduncle_over_mulch(peduncle_mm=410):
    """A berry (0.40 m, rows 30..69, cols 40..59) under a 1-px peduncle (col 50, rows 10..29,
    ``peduncle_mm``; 0: a hole) in front of mulch at 1.20 m."""
    depth = np.full((100, 100), 1200, np.uint16)
    mask = np.zeros((100, 100), bool)
    mask[30:70, 40:60] = True
    depth[mask] = 400
    depth[10:30, 50] = peduncle_mm
    return depth, mask


def test_window_on_the_background_is_moved_to_the_berry():
    from lab.camera import depth_at

    depth, mask = _peduncle_over_mulch()
    # the old rule: the window's median is the mulch, 80 cm behind the berry
    assert depth_at(depth, (50, 20), half_window=2) == pytest.approx(1.2)
    r = P.picking_point_3d((50, 20), depth=depth, camera=CAM, mask=mask, **RULE)
    # only the peduncle's pixels of the window lie on the berry's range: their depth is kept
    assert r["depth_source"] == "picking_point" and r["depth_px"] == 5 and r["xyz"][2] == pytest.approx(0.41)
    assert r["window_z"] == pytest.approx(1.2) and not r["rejected"]
    # length 40 px at 0.4 m, f = 500 px: 32 mm; range [0.4 - 0.5 x 0.032, 0.4 + 0.5 x 0.032]
    assert r["range_m"] == pytest.approx([0.384, 0.416])
    # the peduncle lost in a hole: the window sees only mulch, rejected; depth from the berry
    depth, mask = _peduncle_over_mulch(peduncle_mm=0)
    r = P.picking_point_3d((50, 20), depth=depth, camera=CAM, mask=mask, **RULE)
    assert r["rejected"] and r["depth_source"] == "mask"
    assert r["xyz"] == pytest.approx([0.0, -30 / 500 * 0.4096, 0.4 + 0.3 * 0.032])   # near surface + 0.3 lengths
    # a box instead of a mask (a detector without masks): the same berry depth
    rb = P.picking_point_3d((50, 20), depth=depth, camera=CAM, box=[40, 30, 60, 70], **RULE)
    assert rb["depth_source"] == "box" and rb["xyz"] == pytest.approx(r["xyz"])


def test_picking_point_3d_without_a_berry_and_min_valid_px():
    depth, mask = _peduncle_over_mulch()
    # no berry region: the window as it is (the old rule), the top key-point where it is a hole
    assert P.picking_point_3d((50, 20), depth=depth, camera=CAM, **RULE)["xyz"][2] == pytest.approx(1.2)
    holed = depth.copy()
    holed[15:26, 45:56] = 0
    r = P.picking_point_3d((50, 20), depth=holed, camera=CAM, top_px=(50, 40), **RULE)
    assert r["depth_source"] == "top" and r["xyz"][2] == pytest.approx(0.4)
    # the robot's support gate: 5 peduncle pixels are fewer than min_valid_px 8 -> the berry's depth
    r = P.picking_point_3d((50, 20), depth=depth, camera=CAM, mask=mask, min_valid_px=8, **RULE)
    assert r["depth_source"] == "mask" and r["rejected"]
    # nothing anywhere: no point
    r = P.picking_point_3d((50, 20), depth=np.zeros((100, 100), np.uint16), camera=CAM, mask=mask, **RULE)
    assert r["xyz"] is None and r["depth_source"] is None and r["window_px"] == 0


def test_berry_depth_range_is_robust_to_mask_edges_on_the_background():
    depth, mask = _peduncle_over_mulch()
    spill = mask.copy()
    spill[30:70, 38:40] = True     # a coarse mask spilling 2 columns onto the mulch (10 % of its pixels)
    r = P.berry_depth_range(depth, camera=CAM, mask=spill, quantiles=(0.25, 0.75))
    assert r["near"] == pytest.approx(0.4) and r["far"] == pytest.approx(0.4) and r["region"] == "mask"
    assert P.berry_depth_range(depth, camera=CAM, quantiles=(0.25, 0.75)) is None
    wide = mask.copy()
    wide[30:70, 30:40] = True      # a mask a third on the mulch: its 75 % quantile would lie on the mulch
    assert np.quantile(depth[wide], 0.75) > 1.0
    r = P.berry_depth_range(depth, camera=CAM, mask=wide, quantiles=(0.25, 0.75))
    assert r["far"] == pytest.approx(0.4) and r["n"] == np.count_nonzero(mask)


def test_picking_geometry_with_the_depth_rule_moves_a_mulch_window_to_the_berry():
    depth, mask = _peduncle_over_mulch(peduncle_mm=0)
    rule = {k: RULE[k] for k in ("margin_ratio", "quantiles", "axis_offset_ratio")}
    old = _geo(_kps(), mask=mask, depth=depth, camera=CAM)
    assert old["depth_source"] == "picking_point" and old["picking_xyz"][2] == pytest.approx(1.2)   # the mulch
    g = _geo(_kps(), mask=mask, depth=depth, camera=CAM, depth_rule=rule)
    assert g["depth_source"] == "mask" and g["picking_xyz"][2] == pytest.approx(0.4 + 0.3 * 0.032)
    assert g["axis_xyz"] == old["axis_xyz"] and g["grasp_xyz"] == old["grasp_xyz"]   # the rest unchanged


# --------------------------------------------------------------------------- issue 30: no crash, no background
#: the robot's gates (params.yaml robot.min_valid_px, robot.depth_range_m)
GATES = {"min_valid_px": 13, "depth_range_m": (0.10, 2.0)}


def _straddling_mask():
    """A 20 x 40 px mask (rows 30..69, cols 40..59): its left half on a berry at 0.40 m, its right half on a
    leaf at 0.95 m; a 1-px peduncle (col 45, rows 10..29) at 0.41 m; mulch at 1.50 m elsewhere."""
    depth = np.full((100, 100), 1500, np.uint16)
    mask = np.zeros((100, 100), bool)
    mask[30:70, 40:60] = True
    depth[30:70, 40:50] = 400
    depth[30:70, 50:60] = 950
    depth[10:30, 45] = 410
    return depth, mask


def test_a_mask_straddling_two_surfaces_takes_the_near_one():
    depth, mask = _straddling_mask()
    z = depth[mask].astype(float) / 1000
    length_m = 40 * np.median(z) / 500
    assert not np.any(np.abs(z - np.median(z)) <= length_m)     # the old one-length gate kept nothing (IndexError)
    r = P.berry_depth_range(depth, camera=CAM, mask=mask, quantiles=(0.25, 0.75))
    assert (r["near"], r["far"], r["n"], r["region"]) == (0.4, 0.4, 400, "mask")
    assert r["length_m"] == pytest.approx(40 * 0.4 / 500)
    # the picking window: the peduncle's 5 pixels lie on the berry's range [0.384, 0.416] m, the mulch does not
    got = P.picking_point_3d((45, 20), depth=depth, camera=CAM, mask=mask, **RULE)
    assert got["depth_source"] == "picking_point" and got["xyz"][2] == pytest.approx(0.41) and got["reason"] is None
    # the robot's gates: 5 < 13 pixels, the berry's near surface + 0.3 lengths -- the berry, not the leaf or mulch
    got = P.picking_point_3d((45, 20), depth=depth, camera=CAM, mask=mask, **RULE, **GATES)
    assert got["depth_source"] == "mask" and got["xyz"][2] == pytest.approx(0.4 + 0.3 * 0.032)


def test_berry_depth_range_is_none_when_no_surface_is_large_enough():
    depth = np.zeros((100, 100), np.uint16)
    mask = np.zeros((100, 100), bool)
    mask[30:70, 40:60] = True
    depth[30:70, 40:60] = (300 + 100 * (np.arange(800) % 8)).reshape(40, 20)   # 8 surfaces 100 mm apart, 1/8 each
    assert P.berry_depth_range(depth, camera=CAM, mask=mask, quantiles=(0.25, 0.75)) is None


def _berry_of_holes():
    """A 20 x 40 px berry (rows 30..69, cols 40..59) without any valid depth, mulch at 1.50 m around it."""
    depth = np.full((100, 100), 1500, np.uint16)
    mask = np.zeros((100, 100), bool)
    mask[30:70, 40:60] = True
    depth[mask] = 0
    return depth, mask


def test_a_berry_without_depth_of_its_own_is_rejected_not_given_the_mulch():
    depth, mask = _berry_of_holes()
    for berry, region in (({"mask": mask}, "mask"), ({"box": [40, 30, 60, 70]}, "box"),
                          ({"mask": mask, "box": [40, 30, 60, 70]}, "mask")):
        for gates in ({}, GATES):
            r = P.picking_point_3d((50, 20), depth=depth, camera=CAM, top_px=(50, 31), **berry, **RULE, **gates)
            assert r["xyz"] is None and r["depth_source"] is None
            assert r["reason"] == (f"no valid depth on the berry's {region}; the picking window's 1.500 m is the "
                                   "background's around it (1.500 m)")
            assert r["window_z"] == pytest.approx(1.5) and r["window_px"] == 25   # what the old rule served
    # the picking window a hole too: the top key-point's window (2 rows of mulch above the berry) is no better
    holed = depth.copy()
    holed[15:26, 45:56] = 0
    r = P.picking_point_3d((50, 20), depth=holed, camera=CAM, mask=mask, top_px=(50, 31), **RULE)
    assert r["xyz"] is None and r["reason"].startswith("no valid depth on the berry's mask; the top key-point window's")
    # a berry of holes whose surroundings are holes too (no background surface): its window's depth is kept
    alone = np.zeros((100, 100), np.uint16)
    alone[16:25, 46:55] = 410
    r = P.picking_point_3d((50, 20), depth=alone, camera=CAM, mask=mask, **RULE, **GATES)
    assert r["depth_source"] == "picking_point" and r["xyz"][2] == pytest.approx(0.41) and r["reason"] is None
    # the robot's detector (picking_geometry with the rule): no point, the reason, no mask-median / top fallback
    rule = {k: RULE[k] for k in ("margin_ratio", "quantiles", "axis_offset_ratio")}
    g = _geo(_kps(top=(50, 31, 1.0)), mask=mask, depth=depth, camera=CAM, depth_rule={**rule, **GATES})
    assert g["picking_xyz"] is None and g["depth_source"] is None and g["depth_reason"].startswith("no valid depth on the berry's mask;")
    # without a berry region the window is still used as is (the old rule)
    assert P.picking_point_3d((50, 20), depth=depth, camera=CAM, **RULE)["xyz"][2] == pytest.approx(1.5)


def test_top_fallback_replaces_a_low_score_picking_key_point_by_the_berry_top():
    depth, mask = _peduncle_over_mulch()
    kp = _kps(pick=(90, 20, 0.3))      # a picking key-point 40 px off, scored 0.3 (seen by the 0.05 gate)
    off = _geo(kp, mask=mask)
    assert off["picking_px"] == [90.0, 20.0] and off["picking_source"] == "keypoint"   # the option off: as before
    g = _geo(kp, mask=mask, top_fallback_thresh=0.5)
    assert g["picking_px"] == [49.5, 30.0] and g["picking_source"] == "mask_top" and g["picking_estimated"]
    g = _geo(kp, box=[40, 30, 60, 70], top_fallback_thresh=0.5)
    assert g["picking_px"] == [50.0, 30.0] and g["picking_source"] == "box_top"
    assert _geo(kp, mask=mask, top_fallback_thresh=0.2)["picking_px"] == [90.0, 20.0]   # 0.3 passes a 0.2 gate
    # in 3-D: the berry's top with the rule, the peduncle's foot on the berry
    rule = {k: RULE[k] for k in ("margin_ratio", "quantiles", "axis_offset_ratio")}
    g = _geo(kp, mask=mask, depth=depth, camera=CAM, depth_rule=rule, top_fallback_thresh=0.5)
    assert g["depth_source"] == "estimated" and g["picking_xyz"][2] == pytest.approx(0.4)
