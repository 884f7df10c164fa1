"""lab.draw: the one annotation drawer."""

from __future__ import annotations

import numpy as np
import pytest

from lab import draw
from lab.masks import to_rle


def _square(x, y, s):
    return [[x, y, x + s, y, x + s, y + s, x, y + s]]


def test_input_is_not_changed_and_box_is_drawn():
    img = np.zeros((40, 40, 3), np.uint8)
    out = draw.draw_instances(img, [{"bbox": [5, 5, 20, 10], "class_id": 1}])
    assert img.sum() == 0 and out.shape == img.shape and out.dtype == np.uint8
    assert out[5, 15].tolist() == list(draw.CLASS_COLOURS[1])  # top edge
    assert out[15, 25].tolist() == list(draw.CLASS_COLOURS[1])  # right edge x = 5 + 20
    assert out[10, 15].tolist() == [0, 0, 0]  # inside: outlines only


def test_polygon_and_rle_outline_alike():
    img = np.zeros((40, 40, 3), np.uint8)
    poly = draw.draw_instances(img, [{"segmentation": _square(10, 10, 16), "class_id": 0}])
    rle = draw.draw_instances(img, [{"segmentation": to_rle(_square(10, 10, 16), 40, 40), "class_id": 0}])
    on_poly, on_rle = poly.any(axis=2), rle.any(axis=2)
    assert on_poly[10, 18] and on_rle[10, 18] and not on_poly[18, 18] and not on_rle[18, 18]
    assert (on_poly != on_rle).sum() < 0.25 * on_poly.sum()  # the same outline within a pixel


def test_keypoints_visible_occluded_absent_and_threshold():
    img = np.zeros((60, 60, 3), np.uint8)
    kp = [10, 10, 2, 30, 10, 1, 50, 10, 0, 10, 50, 2, 50, 50, 2]
    out = draw.draw_instances(img, [{"keypoints": kp, "class_id": 0}])
    assert out[10, 10].tolist() == list(draw.KEYPOINT_COLOURS[0])  # seen: filled
    assert out[10, 30].tolist() != list(draw.KEYPOINT_COLOURS[1])  # occluded: a ring, hollow
    assert out[10, 50].tolist() == [0, 0, 0]  # not annotated
    # a prediction: key-points are scores, drawn filled above the threshold
    pred = {"keypoints": [10, 10, 0.9, 30, 10, 0.2, 50, 10, 0.0, 10, 50, 1.0, 50, 50, 1.0], "class_id": 0,
            "score": 0.8, "bbox": [0, 0, 59, 59]}
    out = draw.draw_instances(img, [pred], kpt_thresh=0.5)
    assert out[10, 10].tolist() == list(draw.KEYPOINT_COLOURS[0]) and out[10, 30].tolist() == [0, 0, 0]


def test_picking_point_marker():
    img = np.zeros((30, 30, 3), np.uint8)
    out = draw.draw_instances(img, [{"picking_px": [15, 15], "picking_estimated": False}])
    assert out[15, 15].any()


def test_coco_and_record_mapping():
    (c,) = draw.coco_instances([{"category_id": 1, "bbox": [1, 2, 3, 4], "segmentation": _square(1, 2, 3)}])
    assert c["class_id"] == 0 and c["bbox"] == [1, 2, 3, 4]
    (r,) = draw.record_instances([{"category_id": 1, "bbox": [1, 2, 4, 6], "bbox_mode": 0, "keypoints": [0] * 15}])
    assert r["class_id"] == 1 and r["bbox"] == [1.0, 2.0, 3.0, 4.0] and r["keypoints"] == [0] * 15


def test_bad_image_shape():
    with pytest.raises(ValueError, match=r"rgb must be \(H, W, 3\)"):
        draw.draw_instances(np.zeros((4, 4)), [])
